"""`doppler ltl-sample`: counts, determinism, splits and the committed task sets."""

from __future__ import annotations

from pathlib import Path

import pytest

from doppler_cli.ltl import formula_depth, maze2d_task_set, parse, read_tasks

TASKS = Path(__file__).resolve().parents[2] / "data" / "tasks"


def formulas(path: Path) -> list:
    return [t.formula for t in read_tasks(path)]


def test_until_all_over_six_props_is_390(run_cli, tmp_path):
    out = tmp_path / "all.txt"
    r = run_cli("ltl-sample", "--template", "until", "--props", "p0..p5", "--all",
                "-o", out)
    assert r.code == 0, r.err
    fs = formulas(out)
    assert len(fs) == len(set(fs)) == 390
    assert sum(formula_depth(f) == 1 for f in fs) == 30


def test_stdout_output_is_the_task_file(run_cli):
    r = run_cli("ltl-sample", "--template", "avoid", "--props", "p0..p3", "--all")
    assert r.code == 0
    lines = [ln for ln in r.out.splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == 10
    assert parse("G (~p0 & ~p1)") in {parse(x) for x in lines}
    assert r.out.startswith("# made by: doppler ltl-sample --template avoid")


def test_sampling_is_deterministic_and_seed_dependent(run_cli, tmp_path):
    paths = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        (tmp_path / name).mkdir()
        p = tmp_path / name / "tasks.txt"
        assert run_cli("ltl-sample", "--n", "20", "--seed", seed, "-o", p).code == 0
        paths.append(p)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert formulas(paths[0]) != formulas(paths[2])


def test_split_matches_the_paper_set(run_cli, tmp_path):
    out = tmp_path / "m.txt"
    r = run_cli("ltl-sample", "--template", "until", "--props", "p0..p5", "--n", "200",
                "--quota", "1:30,2:170", "--split", "0.8", "--test-depth", "2", "--seed", "0",
                "-o", out)
    assert r.code == 0, r.err
    train, test = formulas(tmp_path / "m-train.txt"), formulas(tmp_path / "m-test.txt")
    assert (len(train), len(test)) == (160, 40)
    assert not set(train) & set(test)
    assert all(formula_depth(f) == 2 for f in test)
    ref = maze2d_task_set(0)
    assert train == list(ref.train) and test == list(ref.test)


@pytest.mark.parametrize(
    "name, count",
    [("maze2d-until", 200), ("maze2d-until-train", 160), ("maze2d-until-test", 40),
     ("pusht-until", 36), ("pusht-until-train", 30), ("pusht-until-test", 6),
     ("pusht-avoid", 10), ("quadruped-lab", 36), ("quadruped-office", 36),
     ("maze2d-until-val", 40), ("pusht-until-val", 6), ("quadruped-lab-val", 10),
     ("quadruped-lab-test", 10), ("quadruped-office-val", 10), ("quadruped-office-test", 10)],
)
def test_committed_task_sets(name, count):
    path = TASKS / f"{name}.txt"
    assert path.read_text().startswith("# made by: doppler ltl-sample")
    fs = formulas(path)
    assert len(fs) == len(set(fs)) == count


def test_committed_sets_regenerate_identically(run_cli, tmp_path):
    # The command in each file's header reproduces it (diff ignores comments).
    for name in ("maze2d-until", "pusht-until", "pusht-avoid", "quadruped-lab",
                 "maze2d-until-val", "quadruped-office-test"):
        header = (TASKS / f"{name}.txt").read_text().splitlines()[0]
        argv = header.removeprefix("# made by: doppler ").split()
        # --exclude names a shipped set by its file name; give its path.
        argv = [str(TASKS / a) if a.endswith(".txt") and argv[k - 1] == "--exclude" else a
                for k, a in enumerate(argv)]
        argv[argv.index("-o") + 1] = str(tmp_path / f"{name}.txt")
        assert run_cli(*argv).code == 0
        assert run_cli("diff", TASKS / f"{name}.txt", tmp_path / f"{name}.txt").code == 0


def test_paper_quadruped_formulas_are_in_the_room_sets():
    assert parse("~table U (screen & (~kitchen U door))") in formulas(TASKS / "quadruped-lab.txt")
    assert parse("~door U (corridor & (~table U seat))") in formulas(
        TASKS / "quadruped-office.txt")


@pytest.mark.parametrize(
    "args, message",
    [(["--n", "5", "--all"], "exactly one of --n and --all"),
     (["--n", "5", "--props", "P0"], "invalid proposition"),
     (["--n", "5", "--levels", "x"], "--levels"),
     (["--n", "5", "--quota", "1:3"], "quota"),
     (["--n", "500", "--props", "p0..p3"], "could not draw"),
     (["--n", "5", "--props", "p0..p2"], "needs 4 distinct propositions"),
     (["--n", "5", "--split", "0.8"], "--split needs --output")],
)
def test_bad_options_are_one_line_errors(run_cli, args, message):
    r = run_cli("ltl-sample", *args)
    assert r.code == 2
    assert r.out == ""
    assert message in r.err and len(r.err.strip().splitlines()) == 1


def test_existing_output_is_refused_without_force(run_cli, tmp_path):
    out = tmp_path / "t.txt"
    out.write_text("keep me\n")
    r = run_cli("ltl-sample", "--n", "3", "-o", out)
    assert r.code == 2 and "exists" in r.err
    assert out.read_text() == "keep me\n"
    assert run_cli("ltl-sample", "--n", "3", "-o", out, "--force").code == 0
    assert len(formulas(out)) == 3


def _steps(f, props):
    # One progression step on each of the envs' (disjoint) region letters.
    from doppler_cli.ltl import FALSE, TRUE, progress

    return {progress(f, frozenset(s)) for s in [(), *((p,) for p in props)]} - {TRUE, FALSE}


def _apart(a: list, b: list) -> bool:
    """Disjoint as written and after one progression step, both ways (no formula of one set
    is a formula of the other or one step of one)."""
    from doppler_cli.ltl import propositions_of

    props = sorted(set().union(*(propositions_of(f) for f in a + b)))
    step_a = set().union(*(_steps(f, props) for f in a))
    step_b = set().union(*(_steps(f, props) for f in b))
    return not (set(a) & set(b) or set(a) & step_b or set(b) & step_a)


@pytest.mark.parametrize("val, others", [
    ("maze2d-until-val", ["maze2d-until-train", "maze2d-until-test"]),
    ("pusht-until-val", ["pusht-until-train", "pusht-until-test"]),
    ("quadruped-lab-val", ["quadruped-lab", "quadruped-lab-test"]),
    ("quadruped-lab-test", ["quadruped-lab"]),
    ("quadruped-office-val", ["quadruped-office", "quadruped-office-test"]),
    ("quadruped-office-test", ["quadruped-office"]),
])
def test_held_out_sets_are_disjoint_from_the_rest_after_one_step(val, others):
    from doppler_cli.ltl import propositions_of

    held = formulas(TASKS / f"{val}.txt")
    room = set().union(*(propositions_of(f) for f in formulas(TASKS / f"{others[0]}.txt")))
    assert set().union(*(propositions_of(f) for f in held)) <= room
    for other in others:
        assert _apart(held, formulas(TASKS / f"{other}.txt")), (val, other)


def test_maze2d_val_has_the_test_splits_depth():
    assert all(formula_depth(f) == 2 for f in formulas(TASKS / "maze2d-until-val.txt"))


def test_every_until_formula_over_pushts_regions_is_train_or_test():
    # Why PushT's validation set is not of the until template (its header says so).
    from doppler_cli.ltl import enumerate_all

    used = formulas(TASKS / "pusht-until-train.txt") + formulas(TASKS / "pusht-until-test.txt")
    assert set(enumerate_all("until", ["p0", "p1", "p2", "p3"])) == set(used)
    assert len(used) == 36


def test_exclude_option_keeps_the_excluded_set_out(run_cli, tmp_path):
    base = tmp_path / "base.txt"
    assert run_cli("ltl-sample", "--props", "p0..p3", "--n", "20", "--seed", "0", "-o",
                   base).code == 0
    out = tmp_path / "held.txt"
    r = run_cli("ltl-sample", "--props", "p0..p3", "--all", "--exclude", base, "--note",
                "why", "-o", out)
    assert r.code == 0, r.err
    text = out.read_text().splitlines()
    assert "--exclude base.txt" in text[0] and text[2] == "# why"
    held, rest = formulas(out), formulas(base)
    assert held and _apart(held, rest)
    r = run_cli("ltl-sample", "--props", "p0..p3", "--n", "1", "--exclude",
                tmp_path / "missing.txt")
    assert r.code == 2 and "no such task file" in r.err
