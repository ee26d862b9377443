"""Closure: finiteness, determinism, order, table contents, vectorized lookups, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from doppler_cli.ltl import (
    FALSE,
    MAZE2D_PROPOSITIONS,
    SCHEMA,
    TRUE,
    Closure,
    build_closure,
    maze2d_task_set,
    option_reward,
    parse,
    progress,
    step_reward,
)

P6 = list(MAZE2D_PROPOSITIONS)
TASKS = ["~p0 U (p1 & (~p2 U p3))", "~p4 U p5", "F (p0 & F p1)", "G (~p2 & ~p3)"]


@pytest.fixture(scope="module")
def maze_closure():
    train, _ = maze2d_task_set(0)
    return build_closure(train, P6)


def test_tasks_first_then_bfs_and_constants_present():
    cl = build_closure(TASKS + [TASKS[0]], P6)
    assert cl.n_tasks == 4  # duplicates dropped
    assert [str(f) for f in cl.tasks] == [str(parse(t)) for t in TASKS]
    assert TRUE in cl and FALSE in cl
    assert cl.formulas[cl.true_index] is TRUE and cl.formulas[cl.false_index] is FALSE
    assert len(set(cl.formulas)) == len(cl.formulas)
    # the first new formula is the first task's progression under the first assignment
    # that leaves it (BFS order): {} keeps it, {p0} -> false
    assert cl.formulas[4] is progress(parse(TASKS[0]), {"p0"})


def test_constants_are_added_when_unreached():
    cl = build_closure(["G p0 | G p1"], ["p0", "p1"], assignments="exclusive")
    assert TRUE in cl and FALSE in cl
    assert cl.next[cl.true_index].tolist() == [cl.true_index] * 3
    assert cl.reward[cl.true_index].tolist() == [0, 0, 0]


def test_table_agrees_with_direct_progression(maze_closure):
    cl = maze_closure
    assert cl.next.shape == (len(cl), 7) and cl.next.dtype == np.int32
    assert cl.reward.dtype == np.int8
    for i, f in enumerate(cl.formulas):
        for j, sigma in enumerate(cl.assignments):
            g, r = step_reward(f, sigma)
            assert cl.formulas[cl.next[i, j]] is g
            assert cl.reward[i, j] == r


def test_closure_is_closed_and_small(maze_closure):
    cl = maze_closure
    assert cl.n_tasks == 160
    assert cl.next.min() >= 0 and cl.next.max() < len(cl)
    s = cl.summary()
    assert s["tasks"] == 160 and s["assignments"] == 7 and s["formulas"] == len(cl)
    assert s["max_depth"] == 2


def test_determinism():
    train, _ = maze2d_task_set(0)
    a = build_closure(train, P6).to_json_dict()
    b = build_closure(list(train), P6).to_json_dict()
    assert json.dumps(a) == json.dumps(b)


def test_assignment_modes():
    ex = build_closure(TASKS, P6, assignments="exclusive")
    al = build_closure(TASKS, P6, assignments="all")
    assert len(ex.assignments) == 7 and len(al.assignments) == 64
    assert ex.assignments[0] == frozenset() and ex.assignments[3] == {"p2"}
    assert al.assignments[0b101] == {"p0", "p2"}
    assert al.assignment_index({"p0", "p2"}) == 5
    assert ex.assignment_index([]) == 0 and ex.assignment_index(["p5"]) == 6
    with pytest.raises(ValueError):
        ex.assignment_index({"p0", "p1"})
    with pytest.raises(ValueError):
        ex.assignment_index({"p9"})
    with pytest.raises(ValueError):
        build_closure(TASKS, P6, assignments="some")


def test_labels_to_assignments():
    ex = build_closure(TASKS, P6)
    labels = np.zeros((4, 6), dtype=np.uint8)
    labels[1, 2] = 1
    labels[3, 5] = 1
    assert ex.assignment_indices(labels).tolist() == [0, 3, 0, 6]
    labels[2, [0, 1]] = 1
    with pytest.raises(ValueError, match="row 2"):
        ex.assignment_indices(labels)
    al = build_closure(TASKS, P6, assignments="all")
    assert al.assignment_indices(labels).tolist() == [0, 4, 3, 32]
    with pytest.raises(ValueError):
        ex.assignment_indices(np.zeros((3, 5)))


def test_vectorized_lookup_matches_table(maze_closure):
    cl = maze_closure
    rng = np.random.default_rng(0)
    f = rng.integers(0, len(cl), size=1000)
    a = rng.integers(0, 7, size=1000)
    nxt, rew = cl.lookup(f, a)
    assert (nxt == cl.next[f, a]).all() and (rew == cl.reward[f, a]).all()


def test_progress_labels_and_option_reward_match_scalar_version():
    cl = build_closure(TASKS, P6)
    rng = np.random.default_rng(1)
    B, T = 64, 12
    choice = rng.integers(0, 7, size=(B, T))  # exclusive labels: 0 none, i+1 is p_i
    labels = np.zeros((B, T, 6), dtype=np.uint8)
    for b in range(B):
        for t in range(T):
            if choice[b, t]:
                labels[b, t, choice[b, t] - 1] = 1
    start = rng.integers(0, cl.n_tasks, size=B)
    seq, rew = cl.progress_labels(start, labels)
    assert seq.shape == (B, T + 1) and rew.shape == (B, T)
    ret, done, last = cl.option_reward(start, labels, 0.9)
    for b in range(B):
        trace = [{P6[c - 1]} if c else set() for c in choice[b]]
        r, d, phi = option_reward(cl.formulas[start[b]], trace, 0.9)
        assert ret[b] == pytest.approx(r)
        assert done[b] == d
        assert cl.formulas[last[b]] is phi
    single_seq, single_rew = cl.progress_labels(int(start[0]), labels[0])
    assert (single_seq == seq[0]).all() and (single_rew == rew[0]).all()


def test_json_round_trip(maze_closure):
    d = maze_closure.to_json_dict()
    assert d["schema"] == SCHEMA
    assert set(d) >= {"propositions", "assignments", "formulas", "tasks", "next", "reward"}
    back = Closure.from_json_dict(json.loads(json.dumps(d)))
    assert back.formulas == maze_closure.formulas
    assert (back.next == maze_closure.next).all() and (back.reward == maze_closure.reward).all()
    assert back.to_json_dict() == d


@pytest.mark.parametrize(
    "field, value",
    [
        ("schema", "doppler.closure/0"),
        ("propositions", ["p0", "p0"]),
        ("assignments", [[]]),
        ("formulas", ["p0 &"]),
        ("tasks", -1),
        ("next", [[0]]),
        ("reward", "x"),
    ],
)
def test_from_json_dict_names_the_bad_field(field, value):
    d = build_closure(TASKS, P6).to_json_dict()
    d[field] = value
    with pytest.raises(ValueError, match=field):
        Closure.from_json_dict(d)


def test_from_json_dict_verifies_the_table():
    d = build_closure(TASKS, P6).to_json_dict()
    d["next"][0][1], d["next"][0][2] = d["next"][0][2], d["next"][0][1]
    with pytest.raises(ValueError, match=r"next\[0\]"):
        Closure.from_json_dict(d)


def test_formula_outside_propositions_is_rejected():
    with pytest.raises(ValueError):
        build_closure(["F p7"], P6)


def test_index():
    cl = build_closure(TASKS, P6)
    assert cl.index(TASKS[1]) == 1
    assert cl.index(parse(TASKS[2])) == 2
    with pytest.raises(KeyError):
        cl.index("F p5")


def test_same_closure_bytes_across_processes(tmp_path):
    # Formulas hash by identity and Python salts str hashes per process: nothing in the
    # closure may depend on set or dict-of-hash order.
    import os
    import subprocess
    import sys

    script = (
        "import json, hashlib\n"
        "from doppler_cli.ltl import build_closure, maze2d_task_set, MAZE2D_PROPOSITIONS\n"
        "train, _ = maze2d_task_set(0)\n"
        "tasks = list(train) + ['(F p0 U F p1) U p2', '(p0 & F p1) | G (p2 -> X p3)']\n"
        "d = build_closure(tasks, MAZE2D_PROPOSITIONS, 'all').to_json_dict()\n"
        "print(hashlib.sha256(json.dumps(d).encode()).hexdigest())\n"
    )
    digests = set()
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                             text=True, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1
