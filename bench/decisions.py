"""What the option methods choose, decision by decision, in closed-loop rollouts.

Replays plan records LO..HI-1 of a plan stream in the simulator (the rollout's planner, one
chunk) and records every decision of an option method (doppler, doppler-iid, q-guidance): the
M candidates' values and what each candidate's own imagined labels do to φ over the rows the
planner executes before it decides again (``planning.selection.outcome``: violated,
regressed, unchanged, progressed, satisfied, by φ's distance to satisfaction), which candidate
was executed, and what the executed rows
did to φ over the same steps. It prints one JSON object:

- ``episodes``, ``satisfied``: the replayed episodes and how many were satisfied;
- ``decisions``: all decisions (under φ = ``true``, PushT's push phase, excluded: every
  candidate is "satisfied" there);
- ``could_progress``: decisions at which some candidate's imagined labels progressed or
  satisfied φ, and ``chose`` the outcome of the executed candidate at those; the same for the
  decisions of episodes that were not satisfied (``failed_*``);
- ``agree``: decisions at which the executed rows changed φ the same way (outcome class) as
  the executed candidate's imagined rows, out of ``agree_of`` (windows that ran their full
  length);
- on an env with a task reward R (PushT), ``score`` (mean over episodes of max R) and
  ``push``: the decisions under φ = ``true`` whose window ran its full length, with the mean
  R gain over the window that the executed candidate imagined (``imagined_gain``) and the one
  its executed rows reached (``real_gain``), and their correlation over those decisions.

``--push-rule imagined`` executes, under φ = ``true``, the candidate whose imagined rows end
with the highest R (Q where all are equal) instead of the planner's own choice, to measure
whether the model's imagined block poses can steer the push. ``--push-rule oracle`` executes
the candidate whose rows, tracked in a copy of the episode's simulator state, really end with
the highest R: not a planner (it looks ahead in the simulator), but the bound on what the
critic's choice among the same M options could push, which splits the push's shortfall
between the option model (what its options can deliver) and the critic (which one it picks).

``--select`` overrides the records' ``settings.select`` (the plan's ``--option-select``) so one
plan stream measures both rules; ``--m``, ``--zeta`` and ``--value`` override
``settings.m``, ``settings.zeta`` and ``settings.value`` (the plan's ``--m``, ``--zeta`` and
``--critic-value``) the same way. A chunk's float sums depend on its rows, so a subset's
episodes can differ from the same records in a full rollout; compare rules on one subset.

    .venv/bin/python bench/decisions.py runs/pusht-phts-prog/seed-0/plans-doppler.jsonl \\
        --records 300:360 --select critic
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doppler_cli.artifacts import read_jsonl
from doppler_cli.envs.registry import make
from doppler_cli.envs.registry import task_reward as env_task_reward
from doppler_cli.ltl import TRUE, assignments_for
from doppler_cli.models.critic import SCORE_MODES
from doppler_cli.planning.methods import Decision, Method
from doppler_cli.planning.planner import EpisodeSpec, run_episodes, sampling_seed
from doppler_cli.planning.records import parse_record
from doppler_cli.planning.rollout import setup_from_record
from doppler_cli.planning.selection import (
    OUTCOMES,
    SELECTIONS,
    candidate_outcomes,
    outcome,
    rank_by_outcome,
)


class Recording(Method):
    """The wrapped method's decisions, unchanged, with what each candidate would do to φ."""

    def __init__(self, inner: Method, owner: dict[int, str], steps: int, act_dim: int,
                 label: Any, sigma: Any, alphabet: Any, select: str, reward: Any = None,
                 push_rule: str = "planner", env_of: Any = None) -> None:
        self.inner, self.owner, self.steps, self.act_dim = inner, owner, steps, act_dim
        self.label, self.sigma, self.alphabet, self.select = label, sigma, alphabet, select
        self.reward, self.push_rule = reward, push_rule
        # push_rule oracle: episode key -> its simulator (the planner's env of that episode)
        self.env_of = env_of
        self.name, self.requires = inner.name, inner.requires
        self.open_loop, self.execution = inner.open_loop, inner.execution
        self.log: dict[str, list[dict[str, Any]]] = {}

    def horizon(self, models: Any) -> int:
        return self.inner.horizon(models)

    def decide(self, models: Any, states: np.ndarray, formulas: Any, settings: Any,
               generators: Any) -> Decision:
        d = self.inner.decide(models, states, formulas, settings, generators)
        if d.candidates is None or d.values is None:
            raise SystemExit(f"decisions.py: method {self.name} returns no candidates")
        outs = candidate_outcomes(formulas, d.candidates, act_dim=self.act_dim,
                                  steps=self.steps, label=self.label, sigma=self.sigma,
                                  alphabet=self.alphabet)
        # the planner's own choice: argmax Q (the method's pick) or the progress ranking
        pick = (rank_by_outcome(formulas, outs, d.values) if self.select == "progress"
                else np.argmax(d.values, axis=1))
        imagined = None
        if self.reward is not None:
            n, m, h, _ = d.candidates.shape
            end = d.candidates[:, :, min(self.steps, h - 1), self.act_dim:]
            imagined = np.asarray(self.reward(end.reshape(n * m, -1))).reshape(n, m)
            if self.push_rule == "imagined":
                for j, phi in enumerate(formulas):
                    if phi == TRUE and imagined[j].max() > imagined[j].min():
                        pick[j] = int(np.argmax(imagined[j]))
            if self.push_rule == "oracle":
                for j, (phi, gen) in enumerate(zip(formulas, generators, strict=True)):
                    if phi == TRUE:
                        real = self._tracked_reward(self.env_of(self.owner[gen.initial_seed()]),
                                                    states[j], d.candidates[j])
                        pick[j] = int(np.argmax(real))
        for j, gen in enumerate(generators):
            self.log.setdefault(self.owner[gen.initial_seed()], []).append({
                "phi": formulas[j], "outcomes": [int(o) for o in outs[j]],
                "pick": int(pick[j]), "values": [float(v) for v in d.values[j]],
                "imagined": None if imagined is None else float(imagined[j, pick[j]])})
        # with --push-rule imagined the planner keeps this choice (its select is critic)
        return d if self.push_rule == "planner" else d.choosing(pick)

    def _tracked_reward(self, env: Any, obs: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """R at the end of each candidate's first ``steps`` rows tracked from env's state; the
        env is left exactly as it was (its step counter included)."""
        saved, t_saved = env.get_sim_state(), env._t
        out = []
        for cand in candidates:
            o = env.set_sim_state(saved)
            for row in cand[1:self.steps + 1]:
                o = env.step(env.track(o, row[self.act_dim:]))[0]
            out.append(float(self.reward(o[None])[0]))
        env.set_sim_state(saved)
        env._t = t_saved
        return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("plans", type=Path, help="plan stream (doppler.plan/1 JSONL)")
    ap.add_argument("--records", default="0:64", help="LO:HI, records LO..HI-1 (one chunk)")
    ap.add_argument("--select", choices=SELECTIONS, default=None,
                    help="option selection (default: the records' own)")
    ap.add_argument("--push-rule", choices=("planner", "imagined", "oracle"), default="planner",
                    help="under φ = true: the planner's choice, the candidate whose "
                         "imagined rows end with the highest task reward, or the one whose "
                         "rows tracked in the simulator do (a bound, not a planner)")
    ap.add_argument("--m", type=int, default=None,
                    help="options per decision (default: the records' settings.m)")
    ap.add_argument("--zeta", type=float, default=None,
                    help="diversity guidance scale (default: the records' settings.zeta)")
    ap.add_argument("--value", choices=SCORE_MODES, default=None,
                    help="the critic value that ranks options (default: the records' own)")
    ap.add_argument("--models", default=None, help="models folder (default: the records')")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    lo, hi = (int(x) for x in args.records.split(":"))
    records = [parse_record(raw, where=str(args.plans), line=line)
               for line, raw in read_jsonl(str(args.plans), skip_provenance=True)][lo:hi]
    if not records:
        raise SystemExit(f"decisions.py: no plan records {lo}:{hi} in {args.plans}")
    env = make(records[0].env)
    setup = setup_from_record(records[0], models_dir=args.models, device="cpu",
                              batch=len(records), perturb=None, control_noise=0.0,
                              episode_limit=env.max_episode_steps)
    settings = dict(setup.settings)
    if args.m is not None:
        settings["m"] = args.m
    if args.value is not None:
        settings["value"] = args.value
    if args.zeta is not None:
        settings["zeta"] = args.zeta
    select = args.select or str(settings.get("select", "critic"))
    # with --push-rule imagined the wrapper makes the whole choice (the progress ranking
    # included), so the planner must not re-rank
    settings["select"] = select if args.push_rule == "planner" else "critic"
    specs = [EpisodeSpec(key=r.key, task=r.task, formula=r.formula, start=r.start, seed=r.seed,
                         settings=settings) for r in records]
    owner = {sampling_seed(s): s.key for s in specs}
    props = env.region_spec.propositions
    alphabet = assignments_for(props)  # regions are disjoint (envs/regions.py)

    def sigma(row: np.ndarray) -> frozenset[str]:
        return frozenset(p for p, v in zip(props, row, strict=True) if v)

    steps = int(setup.config.replan_every)
    reward = env_task_reward(records[0].env)
    built: list[Any] = []  # the planner builds one env per episode, in the order of specs

    def make_env() -> Any:
        built.append(make(records[0].env))
        return built[-1]

    index = {s.key: i for i, s in enumerate(specs)}  # built before the first decision
    method = Recording(setup.method, owner, steps, env.act_dim, env.label, sigma, alphabet,
                       select, reward, args.push_rule, lambda key: built[index[key]])
    results = list(run_episodes(specs, method=method, models=setup.models, config=setup.config,
                                mode="rollout", make_env=make_env, act_dim=env.act_dim))
    out: dict[str, Any] = {"plans": str(args.plans), "records": [lo, hi], "select": select,
                           "push_rule": args.push_rule, "m": settings.get("m"),
                           "zeta": settings.get("zeta"), "value": settings.get("value", "q1"),
                           "episodes": len(results),
                           "satisfied": sum(r.verdict == "satisfied" for r in results)}
    rewards = [None if reward is None else np.asarray(reward(r.obs)) for r in results]
    if reward is not None:
        out["score"] = float(np.mean([np.max(rw) for rw in rewards]))
    counts = Counter()
    gains: list[tuple[float, float]] = []
    chose: dict[str, Counter] = {"all": Counter(), "failed": Counter()}
    for r, rw in zip(results, rewards, strict=True):
        failed = r.verdict != "satisfied"
        for t, d in zip(r.decision_steps, method.log.get(r.spec.key, []), strict=True):
            if d["phi"] == TRUE:
                if rw is not None and t + steps < len(rw):
                    gains.append((d["imagined"] - rw[t], rw[t + steps] - rw[t]))
                continue
            counts["decisions"] += 1
            best = max(d["outcomes"])
            if best >= OUTCOMES.index("progressed"):
                got = OUTCOMES[d["outcomes"][d["pick"]]]
                chose["all"][got] += 1
                if failed:
                    chose["failed"][got] += 1
            window = r.labels[t + 1:t + 1 + steps]
            if len(window) == steps:
                counts["agree_of"] += 1
                done = outcome(d["phi"], [sigma(x) for x in window], alphabet)
                counts["agree"] += int(done == d["outcomes"][d["pick"]])
            if failed:
                counts["failed_decisions"] += 1
    out.update(decisions=counts["decisions"],
               could_progress=sum(chose["all"].values()), chose=dict(chose["all"]),
               failed_decisions=counts["failed_decisions"],
               failed_could_progress=sum(chose["failed"].values()),
               failed_chose=dict(chose["failed"]),
               agree=counts["agree"], agree_of=counts["agree_of"])
    if gains:
        g = np.asarray(gains)
        out["push"] = {"decisions": len(g), "imagined_gain": float(g[:, 0].mean()),
                       "real_gain": float(g[:, 1].mean()),
                       "correlation": float(np.corrcoef(g.T)[0, 1])}
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
