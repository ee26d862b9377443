"""Task samplers (LTL2Action's templates), exhaustive enumeration and train/test splits.

Templates (``levels`` and ``conjunctions`` are inclusive ``(min, max)`` ranges; for each
conjunct a level count is drawn uniformly from ``levels``; conjuncts are joined by ``&``):

``until``
    LTL2Action's ``UntilTaskSampler``: one level is ``~a U b``; each further level wraps the
    previous task as ``~c U (d & task)``, so two levels are ``~a U (b & (~c U d))``.  All
    propositions of a formula are distinct (the sampler draws ``2 * max_levels *
    n_conjuncts`` distinct propositions and uses them in order, as LTL2Action does).
    Defaults: levels (1, 2), conjunctions (1, 1).  Over p0..p5 with one conjunct there are
    6*5 = 30 formulas of one level and 6*5*4*3 = 360 of two.
``eventually``
    LTL2Action's ``EventuallySampler`` without its random disjunctions: a sequence of
    ``n`` propositions ``F (a1 & F (a2 & ... F an))`` where consecutive propositions differ
    (a proposition may come back later, and conjuncts may share propositions).
    Defaults: levels (1, 2), conjunctions (1, 1).
``until-revisit``
    The two-level Until of ``until`` with one proposition used twice: the outer avoided
    proposition ``a`` comes back inside, either still avoided (``~a U (b & (~a U d))``: keep
    away from ``a`` until ``d``, passing ``b`` first) or as the last goal
    (``~a U (b & (~c U a))``: reach ``b`` away from ``a``, then reach ``a`` away from ``c``);
    the other propositions are distinct. Same operators and nesting as the ``until`` tasks, and
    never one of them, nor one progression step of one (see the exclusion below). A draw is
    three distinct propositions ``a, b, x`` and a fair coin for the kind. Levels and
    conjunctions are fixed at (2, 2) and (1, 1); over 4 propositions there are 48 formulas.
``avoid``
    ``G ~p`` and ``G (~p1 & ... & ~pn)`` with ``n`` distinct propositions drawn from
    ``levels`` (the number of avoided propositions; order does not matter since ``&`` is
    sorted).  ``conjunctions`` must be (1, 1).  Defaults: levels (1, 2); over 4 propositions
    that is 4 + 6 = 10 formulas.

Held-out sets (a validation split beside a train/test pair): ``exclude`` (of :func:`sample`
and :func:`enumerate_all`) is a collection of formulas that must stay out of the new set *as
written and after one progression step*. A candidate ``f`` is rejected when it is an excluded
formula or one step of one (``f`` in ``E ∪ step(E)``), or when one step of ``f`` is an excluded
formula (``step(f) ∩ E ≠ ∅``), where ``step(g)`` is the set of ``progress(g, σ)`` over every
assignment ``σ`` the envs' disjoint regions can give (:func:`one_step`). So no formula the
planner meets at an episode's first step of the new set is a task of the excluded sets, and
the other way round.

``rng`` everywhere may be a :class:`random.Random`, a :class:`numpy.random.Generator` (a
``random.Random`` is seeded from one draw of it) or an int seed; a given seed always gives
the same formulas in the same order.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, NamedTuple

from .progression import progress
from .syntax import (
    FALSE,
    TRUE,
    Always,
    And,
    Eventually,
    Formula,
    Not,
    Prop,
    Until,
    formula_depth,
    propositions_of,
)

__all__ = [
    "MAZE2D_PROPOSITIONS",
    "TEMPLATES",
    "TaskSplit",
    "enumerate_all",
    "exclusion_filter",
    "formula_depth",
    "maze2d_task_set",
    "one_step",
    "sample",
    "split",
]

TEMPLATES = ("until", "eventually", "avoid", "until-revisit")
MAZE2D_PROPOSITIONS = ("p0", "p1", "p2", "p3", "p4", "p5")

_DEFAULTS: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    # template: (levels, conjunctions)
    "until": ((1, 2), (1, 1)),
    "eventually": ((1, 2), (1, 1)),
    "avoid": ((1, 2), (1, 1)),
    "until-revisit": ((2, 2), (1, 1)),
}

class TaskSplit(NamedTuple):
    """A train/test split of a task set."""

    train: list[Formula]
    test: list[Formula]


def _as_random(rng: Any) -> random.Random:
    if isinstance(rng, random.Random):
        return rng
    if rng is None:
        raise ValueError("pass an rng (random.Random, numpy Generator or int seed)")
    if isinstance(rng, bool):
        raise TypeError("rng must be a random.Random, a numpy Generator or an int seed")
    if isinstance(rng, int):
        return random.Random(rng)
    integers = getattr(rng, "integers", None)
    if integers is not None:  # numpy.random.Generator, without importing numpy here
        return random.Random(int(integers(0, 2**63 - 1)))
    raise TypeError("rng must be a random.Random, a numpy Generator or an int seed")


def _ranges(
    template: str,
    props: Sequence[str],
    levels: tuple[int, int] | None,
    conjunctions: tuple[int, int] | None,
) -> tuple[list[str], tuple[int, int], tuple[int, int]]:
    if template not in _DEFAULTS:
        raise ValueError(f"unknown template {template!r} (choose from {', '.join(TEMPLATES)})")
    d_levels, d_conj = _DEFAULTS[template]
    lv = tuple(levels) if levels is not None else d_levels
    cj = tuple(conjunctions) if conjunctions is not None else d_conj
    for name, rng_ in (("levels", lv), ("conjunctions", cj)):
        if len(rng_) != 2 or not all(isinstance(v, int) for v in rng_):
            raise ValueError(f"{name} must be a (min, max) pair of ints, got {rng_!r}")
        if not 1 <= rng_[0] <= rng_[1]:
            raise ValueError(f"{name} must satisfy 1 <= min <= max, got {rng_!r}")
    plist = list(props)
    if len(set(plist)) != len(plist):
        raise ValueError("propositions must be distinct")
    for p in plist:
        Prop(p)  # validates the name
    if template == "until" and 2 * lv[1] * cj[1] > len(plist):
        raise ValueError(
            f"the until template with {lv[1]} levels and {cj[1]} conjunctions needs "
            f"{2 * lv[1] * cj[1]} distinct propositions, got {len(plist)}"
        )
    if template == "eventually" and len(plist) < (2 if lv[1] > 1 else 1):
        raise ValueError("the eventually template needs at least 2 propositions")
    if template == "until-revisit":
        if (lv, cj) != ((2, 2), (1, 1)):
            raise ValueError("the until-revisit template has 2 levels and one conjunct")
        if len(plist) < 3:
            raise ValueError("the until-revisit template needs 3 distinct propositions")
    if template == "avoid":
        if cj != (1, 1):
            raise ValueError("the avoid template takes no conjunctions (use levels)")
        if lv[1] > len(plist):
            raise ValueError(f"cannot avoid {lv[1]} of {len(plist)} propositions")
    return plist, lv, cj  # type: ignore[return-value]


# ----------------------------------------------------------------------------- exclusion


def one_step(f: Formula, props: Sequence[str]) -> set[Formula]:
    """``progress(f, σ)`` for every assignment ``σ`` an env's labelling can give, ``true`` and
    ``false`` left out: what one progression step can make of ``f``. The envs' regions are
    disjoint (``envs.regions``), so ``σ`` is the empty set or one proposition of ``props`` (or
    of the formula): the closure's ``exclusive`` assignments."""
    names = sorted(set(props) | propositions_of(f))
    out = {progress(f, frozenset(sigma)) for sigma in [(), *((p,) for p in names)]}
    return out - {TRUE, FALSE}


def exclusion_filter(excluded: Iterable[Formula], props: Sequence[str]
                     ) -> Callable[[Formula], bool]:
    """A predicate that is True for the formulas a held-out set may hold (module docstring:
    not in ``E ∪ step(E)``, and ``step(f)`` disjoint from ``E``)."""
    base = set(excluded)
    banned = set(base)
    for g in base:
        banned |= one_step(g, props)

    def allowed(f: Formula) -> bool:
        return f not in banned and not (one_step(f, props) & base)

    return allowed


# ----------------------------------------------------------------------------- builders


def _until_task(p: Sequence[str]) -> Formula:
    """LTL2Action's nesting: p[0],p[1] is the innermost level, later pairs wrap it."""
    task = Until(Not(Prop(p[0])), Prop(p[1]))
    for b in range(2, len(p), 2):
        task = Until(Not(Prop(p[b])), And(Prop(p[b + 1]), task))
    return task


def _sequence_task(seq: Sequence[str]) -> Formula:
    task = Eventually(Prop(seq[-1]))
    for name in reversed(seq[:-1]):
        task = Eventually(And(Prop(name), task))
    return task


def _revisit_task(a: str, b: str, x: str, last: bool) -> Formula:
    """``~a U (b & (~x U a))`` when ``last``, else ``~a U (b & (~a U x))``."""
    inner = Until(Not(Prop(x)), Prop(a)) if last else Until(Not(Prop(a)), Prop(x))
    return Until(Not(Prop(a)), And(Prop(b), inner))


def _avoid_task(names: Sequence[str]) -> Formula:
    return Always(And(*[Not(Prop(n)) for n in names]))


def _draw(
    template: str, props: list[str], rng: random.Random, lv: tuple[int, int], cj: tuple[int, int]
) -> Formula:
    if template == "until":
        n_conj = rng.randint(*cj)
        p = rng.sample(props, 2 * lv[1] * n_conj)
        conjuncts, b = [], 0
        for _ in range(n_conj):
            n = rng.randint(*lv)
            conjuncts.append(_until_task(p[b : b + 2 * n]))
            b += 2 * n
        return And(*conjuncts)
    if template == "eventually":
        conjuncts = []
        for _ in range(rng.randint(*cj)):
            seq: list[str] = []
            for _ in range(rng.randint(*lv)):
                population = [q for q in props if not seq or q != seq[-1]]
                seq.append(rng.choice(population))
            conjuncts.append(_sequence_task(seq))
        return And(*conjuncts)
    if template == "until-revisit":
        a, b, x = rng.sample(props, 3)
        return _revisit_task(a, b, x, rng.random() < 0.5)
    return _avoid_task(rng.sample(props, rng.randint(*lv)))


def _conjunct_space(template: str, props: list[str], lv: tuple[int, int]):
    """Yield (levels, formula) for every single-conjunct formula of the template."""
    for n in range(lv[0], lv[1] + 1):
        if template == "until":
            for p in itertools.permutations(props, 2 * n):
                yield n, p
        elif template == "eventually":
            for seq in itertools.product(props, repeat=n):
                if all(a != b for a, b in itertools.pairwise(seq)):
                    yield n, seq
        else:
            for names in itertools.combinations(props, n):
                yield n, names


def enumerate_all(
    template: str,
    props: Sequence[str],
    levels: tuple[int, int] | None = None,
    conjunctions: tuple[int, int] | None = None,
    exclude: Iterable[Formula] | None = None,
) -> list[Formula]:
    """Every distinct formula the template can produce (the support of :func:`sample`),
    in a fixed order: by number of conjuncts, then levels, then propositions in the order of
    ``props`` (itertools order).  ``until`` over p0..p5, levels (1, 2), one conjunct: 390.
    ``exclude``: leave out what the module docstring's exclusion rejects."""
    plist, lv, cj = _ranges(template, props, levels, conjunctions)
    if exclude is not None:
        allowed = exclusion_filter(exclude, plist)
        return [f for f in enumerate_all(template, plist, levels, conjunctions) if allowed(f)]
    out: dict[Formula, None] = {}
    if template == "until":
        for n_conj in range(cj[0], cj[1] + 1):
            for lvls in itertools.product(range(lv[0], lv[1] + 1), repeat=n_conj):
                for p in itertools.permutations(plist, 2 * sum(lvls)):
                    conj, b = [], 0
                    for n in lvls:
                        conj.append(_until_task(p[b : b + 2 * n]))
                        b += 2 * n
                    out[And(*conj)] = None
        return list(out)
    if template == "until-revisit":
        return [_revisit_task(a, b, x, last) for a, b, x in itertools.permutations(plist, 3)
                for last in (False, True)]
    build = _sequence_task if template == "eventually" else _avoid_task
    singles = [build(x) for _, x in _conjunct_space(template, plist, lv)]
    for n_conj in range(cj[0], cj[1] + 1):
        for combo in itertools.product(singles, repeat=n_conj):
            out[And(*combo)] = None
    return list(out)


def sample(
    template: str,
    props: Sequence[str],
    n: int,
    rng: Any,
    levels: tuple[int, int] | None = None,
    conjunctions: tuple[int, int] | None = None,
    quota: Mapping[int, int] | None = None,
    distinct: bool = True,
    max_tries: int | None = None,
    exclude: Iterable[Formula] | None = None,
) -> list[Formula]:
    """Draw ``n`` formulas of ``template`` over ``props`` with LTL2Action's sampler.

    ``distinct`` (default) rejects repeats; ``quota`` maps a :func:`formula_depth` to how
    many formulas of that depth to keep (it must sum to ``n``; draws of a full or unlisted
    depth are rejected, so each depth gets the sampler's distribution conditioned on that
    depth).  The result is in draw order.  Raises ValueError when ``max_tries`` draws
    (default ``1000 * n + 10000``) cannot fill the request, e.g. asking for more distinct
    formulas than the template has.  ``exclude``: draws the module docstring's exclusion
    rejects are discarded (they use up a try; the draws themselves are the same, so without
    ``exclude`` a seed gives what it always gave)."""
    plist, lv, cj = _ranges(template, props, levels, conjunctions)
    allowed = exclusion_filter(exclude, plist) if exclude is not None else None
    r = _as_random(rng)
    if n < 0:
        raise ValueError("n must be >= 0")
    want = dict(quota) if quota is not None else None
    if want is not None and sum(want.values()) != n:
        raise ValueError(f"quota {want} sums to {sum(want.values())}, not n = {n}")
    have: dict[int, int] = {}
    out: list[Formula] = []
    seen: set[Formula] = set()
    limit = max_tries if max_tries is not None else 1000 * n + 10000
    tries = 0
    while len(out) < n:
        if tries >= limit:
            detail = f" (kept per depth: {dict(sorted(have.items()))})" if want else ""
            raise ValueError(
                f"could not draw {n} {'distinct ' if distinct else ''}{template} formulas "
                f"in {limit} tries{detail}; the template may have fewer"
            )
        tries += 1
        f = _draw(template, plist, r, lv, cj)
        if distinct and f in seen:
            continue
        if allowed is not None and not allowed(f):
            continue
        if want is not None:
            d = formula_depth(f)
            if have.get(d, 0) >= want.get(d, 0):
                continue
            have[d] = have.get(d, 0) + 1
        seen.add(f)
        out.append(f)
    return out


def split(
    formulas: Sequence[Formula],
    fraction: float = 0.8,
    rng: Any = 0,
    test_filter: Callable[[Formula], bool] | None = None,
) -> TaskSplit:
    """Split distinct ``formulas`` into train (``round(fraction * n)``) and test (the rest).

    The test formulas are drawn uniformly among those passing ``test_filter`` (all when
    None), e.g. ``lambda f: formula_depth(f) == 2``; both lists keep the input order and
    never share a formula."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    items = list(formulas)
    if len(set(items)) != len(items):
        raise ValueError("formulas must be distinct to split them")
    n_train = math.floor(fraction * len(items) + 0.5)
    n_test = len(items) - n_train
    eligible = [i for i, f in enumerate(items) if test_filter is None or test_filter(f)]
    if len(eligible) < n_test:
        raise ValueError(
            f"a {fraction:g} split of {len(items)} formulas needs {n_test} test formulas "
            f"but only {len(eligible)} pass the test filter"
        )
    test_idx = set(_as_random(rng).sample(eligible, n_test))
    return TaskSplit(
        train=[f for i, f in enumerate(items) if i not in test_idx],
        test=[f for i, f in enumerate(items) if i in test_idx],
    )


def maze2d_task_set(seed: int = 0) -> TaskSplit:
    """The paper's Maze2d task set: 200 distinct ``until`` formulas over p0..p5 (levels 1-2,
    one conjunct; 30 of depth 1 and 170 of depth 2) drawn with ``random.Random(seed)``,
    split 0.8 with the same generator: 160 train, 40 test, all test formulas of depth 2."""
    rng = random.Random(seed)
    formulas = sample(
        "until", MAZE2D_PROPOSITIONS, 200, rng, levels=(1, 2), conjunctions=(1, 1),
        quota={1: 30, 2: 170},
    )
    return split(formulas, 0.8, rng, test_filter=lambda f: formula_depth(f) == 2)
