"""The critic map of a trained run, after the fact: max_o Q1(s, φ, o) over the scene.

``train-critic --preview`` draws this map when a critic finishes training; this script draws
it for any critic already on disk, so two critics (two seeds, or one critic at two training
budgets) can be put side by side with the same proposals (the same ``--seed``). The map is
:func:`doppler_cli.evaluation.critic_map.write_critic_map`: one panel for the formula and
one for each formula it progresses to in one step.

    .venv/bin/python bench/critic_map.py runs/quadruped-office/seed-1 \\
        --data runs/quadruped-office/data.zarr --closure runs/quadruped-office/closure.json \\
        --formula '~door U (corridor & (~table U seat))' -o runs/cmap-office-s1.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from doppler_cli.artifacts import open_dataset
from doppler_cli.evaluation.critic_map import write_critic_map
from doppler_cli.learn.train_critic import diffusion_proposer, load_closure
from doppler_cli.models.checkpoint import load_diffusion
from doppler_cli.models.critic import load_critic


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="folder holding critic.pt and diffusion.pt")
    ap.add_argument("--data", type=Path, required=True,
                    help="the labelled dataset the critic trained on (its median state is "
                         "the map's state, position set per cell)")
    ap.add_argument("--closure", type=Path, required=True, help="the run's closure JSON")
    ap.add_argument("--formula", default=None,
                    help="the formula of the first panel (default: the deepest task)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the option proposals")
    ap.add_argument("--grid", type=int, default=24, help="cells per side")
    ap.add_argument("-m", "--samples", type=int, default=8, help="options proposed per cell")
    ap.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    diffusion = load_diffusion(args.run / "diffusion.pt")
    critic = load_critic(args.run / "critic.pt", env_id=diffusion.env_id)
    closure, _ = load_closure(args.closure)
    with open_dataset(args.data) as ds:
        obs = np.asarray(ds["data/obs"], dtype=np.float64)
    drawn = write_critic_map(args.output, critic.critic, diffusion_proposer(diffusion.model),
                             diffusion.env_id, closure, obs=obs, formula=args.formula,
                             seed=args.seed, force=True, grid=args.grid, m=args.samples)
    print(f"{args.output}: {', '.join(str(f) for f in drawn)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
