"""Seeded start states per task: the same for every method, every model seed and every run.

DESIGN §7.1: each LTL task is evaluated from N seeded start states, identical across methods so
their satisfaction rates compare the planners and not the luck of the draw. A start's random
stream is keyed by (starts seed, env id, the task's canonical formula, start index) only, never
by the planner's ``--seed``, the method, the batch size or the position of the task in a file:
the same formula gets the same starts in the train file, the test file or a one-line subset.

A start is a collision-free position drawn by the env (``sample_free_position``), at rest, and
outside every region (whatever else the env draws at reset, it draws from a generator seeded
by the start's stream): a start inside a region would decide many formulas at step 0 (``~p U q``
started in ``p`` is violated before the planner acts), which measures the draw, not the planner.
"""

from __future__ import annotations

import zlib

import numpy as np

from doppler_cli.envs.base import Env
from doppler_cli.errors import WorkError
from doppler_cli.ltl import Formula

__all__ = ["STARTS_SEED", "start_rng", "start_state", "start_states"]

STARTS_SEED = 0
_TAG = 0x5747  # distinguishes the starts' streams from every other use of a seed
_TRIES = 1000


def _key(text: str) -> int:
    """A stable 32-bit key of a string (Python's hash() is salted per process)."""
    return zlib.crc32(text.encode("utf-8"))


def start_rng(env_id: str, formula: Formula | str, index: int,
              starts_seed: int = STARTS_SEED) -> np.random.Generator:
    """The random stream of start ``index`` of ``formula`` in ``env_id``."""
    seq = np.random.SeedSequence([_TAG, int(starts_seed), _key(env_id), _key(str(formula)),
                                  int(index)])
    return np.random.default_rng(seq)


def start_state(env: Env, formula: Formula | str, index: int,
                starts_seed: int = STARTS_SEED) -> np.ndarray:
    """The sim state of start ``index`` for ``formula``: a free position at rest outside every
    region. Leaves ``env`` at that state."""
    rng = start_rng(env.env_id, formula, index, starts_seed)
    for _ in range(_TRIES):
        pos = env.sample_free_position(rng)
        # The env draws what the position leaves open (PushT's block pose, the quadruped's yaw)
        # from its own generator: seed it from this start's stream, or those parts would
        # depend on the env's history and differ between processes, methods and reruns.
        obs, _ = env.reset(seed=int(rng.integers(2**63 - 1)), options={"position": pos})
        if not env.label(obs[None])[0].any():
            return env.get_sim_state().astype(np.float64)
    raise WorkError(f"{env.env_id}: no free start outside the regions in {_TRIES} draws")


def start_states(env: Env, formula: Formula | str, n: int,
                 starts_seed: int = STARTS_SEED) -> list[np.ndarray]:
    """Starts 0..n-1 of ``formula`` (start j does not depend on n: asking for more starts
    extends the list, it does not change the first ones)."""
    return [start_state(env, formula, j, starts_seed) for j in range(n)]
