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
- ``missed``: the ``could_progress`` decisions whose executed candidate neither progressed
  nor satisfied φ, with the quartiles of its value minus the best progressing candidate's
  (``gap``) and of that gap over the decision's value spread (``gap_of_spread``);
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

``--by depth,left,verdict`` adds ``by``: the same counts (with ``missed``, the decisions
that could progress where the executed candidate did not, and their value gap to the best
progressing candidate) per group of decisions: the task formula's temporal depth (Until
levels on the until tasks), φ's distance to satisfaction at the decision (``left``: on the
until tasks the regions still to reach), the episode's verdict. ``--log PATH`` writes one JSON
line per decision (φ, the candidates' outcomes and values, the pick, the executed window's
outcome), for reading single decisions. ``--records LO:HI:STEP`` takes every STEP-th record
(``0:400:10`` on a stream of 10 starts per task: each task's first start).

``--select`` overrides the records' ``settings.select`` (the plan's ``--option-select``) so one
plan stream measures both rules; ``--m``, ``--zeta`` and ``--value`` override
``settings.m``, ``settings.zeta`` and ``settings.value`` (the plan's ``--m``, ``--zeta`` and
``--critic-value``) the same way. A chunk's float sums depend on its rows, so a subset's
episodes can differ from the same records in a full rollout; compare rules on one subset.

    .venv/bin/python bench/decisions.py runs/pusht-phts-prog/seed-0/plans-doppler.jsonl \\
        --records 300:360 --select critic
    .venv/bin/python bench/decisions.py runs/maze/seed-0/plans-val.jsonl --records 0:400:10 \\
        --by depth,left,verdict --log runs/maze/decisions.jsonl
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
from doppler_cli.ltl import TRUE, assignments_for, distance, formula_depth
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

PROGRESSED = OUTCOMES.index("progressed")
GROUP_KEYS = ("depth", "left", "verdict")


def tally(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts over decision rows (each with ``outcomes``, ``values``, ``pick`` and
    ``executed``, the executed window's outcome index or ``None`` when it ran short).

    ``could_progress``: rows where some candidate's imagined labels progressed or satisfied φ,
    and ``chose`` the executed candidate's outcome at those; ``missed``: those of them where
    it did neither, with the value gap (the executed candidate's value minus the best value
    among the progressing candidates) and that gap over the decision's value spread (max
    minus min over its M candidates), as quartiles; ``agree`` of ``agree_of``: rows whose
    executed window changed φ as its imagined one did.

    >>> row = {"outcomes": [1, 3, 2], "values": [0.5, 0.4, 0.1], "pick": 0, "executed": 1}
    >>> t = tally([row])
    >>> t["could_progress"], t["chose"], t["missed"], t["agree"], t["agree_of"]
    (1, {'regressed': 1}, 1, 1, 1)
    >>> [round(x, 3) for x in t["gap"]], [round(x, 3) for x in t["gap_of_spread"]]
    ([0.1, 0.1, 0.1], [0.25, 0.25, 0.25])
    """
    chose: Counter = Counter()
    gaps: list[tuple[float, float]] = []
    agree = agree_of = 0
    for row in rows:
        outs, values, pick = row["outcomes"], row["values"], row["pick"]
        if max(outs) >= PROGRESSED:
            chose[OUTCOMES[outs[pick]]] += 1
            if outs[pick] < PROGRESSED:
                best = max(v for v, o in zip(values, outs, strict=True) if o >= PROGRESSED)
                spread = max(values) - min(values)
                gaps.append((values[pick] - best,
                             (values[pick] - best) / spread if spread > 0 else 0.0))
        if row["executed"] is not None:
            agree_of += 1
            agree += int(row["executed"] == outs[pick])
    out: dict[str, Any] = {"decisions": len(rows), "could_progress": sum(chose.values()),
                           "chose": dict(chose), "missed": len(gaps)}
    if gaps:
        q = np.quantile(np.asarray(gaps), [0.25, 0.5, 0.75], axis=0)
        out["gap"] = [float(x) for x in q[:, 0]]
        out["gap_of_spread"] = [float(x) for x in q[:, 1]]
    out.update(agree=agree, agree_of=agree_of)
    return out


def grouped(rows: list[dict[str, Any]], keys: list[str]) -> dict[str, list[dict[str, Any]]]:
    """Rows split by the values of ``keys`` (of :data:`GROUP_KEYS`), each group named
    ``key=value`` joined by spaces, in sorted order.

    >>> rows = [{"depth": 2, "verdict": "satisfied"}, {"depth": 1, "verdict": "violated"}]
    >>> list(grouped(rows, ["depth"]))
    ['depth=1', 'depth=2']
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    return {" ".join(f"{k}={v}" for k, v in zip(keys, g, strict=True)): groups[g]
            for g in sorted(groups)}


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
    ap.add_argument("--records", default="0:64",
                    help="LO:HI[:STEP], records LO..HI-1, every STEP-th (one chunk)")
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
    ap.add_argument("--by", default="",
                    help="also tally the decisions grouped by these comma-separated keys: "
                         + ", ".join(GROUP_KEYS) + " (the task formula's temporal depth, "
                         "φ's distance to satisfaction at the decision, the episode's "
                         "verdict)")
    ap.add_argument("--log", type=Path, default=None,
                    help="write one JSON line per decision (φ, outcomes, values, pick, "
                         "executed outcome) here")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    lo, hi, *rest = (int(x) for x in args.records.split(":"))
    stride = rest[0] if rest else 1
    by = [k.strip() for k in args.by.split(",") if k.strip()]
    if any(k not in GROUP_KEYS for k in by):
        raise SystemExit(f"decisions.py: --by {args.by!r}: keys are {', '.join(GROUP_KEYS)}")
    args.by = by
    records = [parse_record(raw, where=str(args.plans), line=line)
               for line, raw in read_jsonl(str(args.plans), skip_provenance=True)][lo:hi:stride]
    if not records:
        raise SystemExit(f"decisions.py: no plan records {args.records} in {args.plans}")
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

    def left(phi: Any) -> int:
        """φ's distance to satisfaction (-1: too large a progression graph to search); on
        the until tasks, the regions still to reach (progressing on the first goal leaves a
        disjunction whose temporal depth is the task's, so depth alone cannot say)."""
        try:
            far = distance(phi, alphabet)
        except ValueError:
            return -1
        return -1 if far is None else far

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
    out: dict[str, Any] = {"plans": str(args.plans), "records": [lo, hi] + rest, "select": select,
                           "push_rule": args.push_rule, "m": settings.get("m"),
                           "zeta": settings.get("zeta"), "value": settings.get("value", "q1"),
                           "episodes": len(results),
                           "satisfied": sum(r.verdict == "satisfied" for r in results)}
    rewards = [None if reward is None else np.asarray(reward(r.obs)) for r in results]
    if reward is not None:
        out["score"] = float(np.mean([np.max(rw) for rw in rewards]))
    rows: list[dict[str, Any]] = []
    gains: list[tuple[float, float]] = []
    for r, rw in zip(results, rewards, strict=True):
        for t, d in zip(r.decision_steps, method.log.get(r.spec.key, []), strict=True):
            if d["phi"] == TRUE:
                if rw is not None and t + steps < len(rw):
                    gains.append((d["imagined"] - rw[t], rw[t + steps] - rw[t]))
                continue
            window = r.labels[t + 1:t + 1 + steps]
            done = (outcome(d["phi"], [sigma(x) for x in window], alphabet)
                    if len(window) == steps else None)
            rows.append({"key": r.spec.key, "t": int(t), "phi": str(d["phi"]),
                         "depth": formula_depth(r.spec.formula), "left": left(d["phi"]),
                         "verdict": r.verdict,
                         "outcomes": d["outcomes"], "values": d["values"], "pick": d["pick"],
                         "executed": done})
    whole = tally(rows)
    failed = tally([row for row in rows if row["verdict"] != "satisfied"])
    out.update(decisions=whole["decisions"], could_progress=whole["could_progress"],
               chose=whole["chose"], failed_decisions=failed["decisions"],
               failed_could_progress=failed["could_progress"], failed_chose=failed["chose"],
               agree=whole["agree"], agree_of=whole["agree_of"], missed=whole["missed"],
               **{k: whole[k] for k in ("gap", "gap_of_spread") if k in whole})
    if args.by:
        out["by"] = {name: tally(group) for name, group in grouped(rows, args.by).items()}
    if args.log is not None:
        with open(args.log, "w") as fh:
            for row in rows:
                fh.write(json.dumps(row) + "\n")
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
