"""`doppler methods`: its listing checked against what the methods and trainers do -- the roles
`plan` loads for each method, the file `load_models` reads for each role, the options of the
command that trains it -- not against a copy of the registry's tables."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from doppler_cli.cli import cli
from doppler_cli.errors import InputError
from doppler_cli.planning import methods as registry


def listing(run_cli, *args: str) -> dict:
    r = run_cli("methods", "--json", *args)
    assert r.code == 0, r.err
    return json.loads(r.out)


def option_names(command) -> set[str]:
    return {o for p in command.params for o in getattr(p, "opts", ())}


def required_options(command) -> set[str]:
    return {o for p in command.params if p.required for o in getattr(p, "opts", ())}


def test_json_lists_every_registered_method_and_role(run_cli):
    doc = listing(run_cli)
    assert doc["schema"] == "doppler.methods/1"
    assert [m["name"] for m in doc["methods"]] == registry.method_names()
    assert {r["name"] for r in doc["roles"]} == set(registry.MODEL_ROLES)
    for m in doc["methods"]:
        assert set(m) == {"name", "summary", "requires", "trains", "open_loop", "execution"}
        assert m["summary"] and m["execution"] in ("track", "actions")
    for r in doc["roles"]:
        assert set(r) == {"name", "file", "command", "needs", "closure", "ddp"}


def test_a_roles_file_is_the_file_load_models_reads(run_cli, tmp_path):
    """load_models on an empty run folder refuses each role naming the file it looked for."""
    for role in listing(run_cli)["roles"]:
        with pytest.raises(InputError, match=f"no {role['name']} model here") as e:
            registry.load_models(tmp_path, [role["name"]])
        assert e.value.path == str(tmp_path / role["file"])


class _Loaded(Exception):
    """Raised where load_models would hand its models to the planner."""


@pytest.fixture
def loads(monkeypatch, tmp_path):
    """`plan --method M` up to its models: the roles load_models reads, in order (each model
    a stand-in that passes the pairing checks; planning stops once they are loaded)."""
    config = SimpleNamespace(horizon=9, obs_dim=4, act_dim=2)
    stub = SimpleNamespace(env_id="maze2d-medium", content_hash="stub", config=config,
                           model=SimpleNamespace(config=config), training={})
    seen: list[str] = []
    for role, spec in list(registry.MODEL_ROLES.items()):
        def loader(path, device, env_id, role=role):
            seen.append(role)
            return stub
        monkeypatch.setitem(registry.MODEL_ROLES, role, registry.ModelFile(spec.filename, loader))

    def loaded(**kw):
        raise _Loaded

    monkeypatch.setattr(registry, "Models", loaded)
    tasks = tmp_path / "tasks.txt"
    tasks.write_text("~p2 U p3\n", encoding="utf-8")
    run_dir = tmp_path / "run"
    run_dir.mkdir()

    def plan(method: str) -> list[str]:
        seen.clear()
        for spec in registry.MODEL_ROLES.values():
            (run_dir / spec.filename).touch()
        with pytest.raises(_Loaded):
            cli.main(["plan", "--ltl-file", str(tasks), "--env", "maze2d-medium", "--models",
                      str(run_dir), "--method", method, "--starts", "1", "--threads", "1",
                      "-o", str(tmp_path / f"plans-{method}.jsonl")], standalone_mode=False)
        return list(seen)

    return plan


def test_requires_is_what_plan_loads(run_cli, loads):
    for method in listing(run_cli)["methods"]:
        assert loads(method["name"]) == method["requires"], method["name"]


def test_the_listed_files_are_enough_to_plan(run_cli, tiny_run, tmp_path):
    """A run folder holding only the files `doppler methods doppler` names plans, and its
    records name exactly the roles the listing says doppler requires."""
    doc = listing(run_cli, "doppler")
    (method,) = doc["methods"]
    run = tmp_path / "run"
    run.mkdir()
    for role in doc["roles"]:
        shutil.copy(tiny_run["run"] / role["file"], run / role["file"])
    out = tmp_path / "plans.jsonl"
    r = run_cli("plan", "--ltl-file", tiny_run["tasks"], "--env", tiny_run["env"], "--models",
                run, "--method", "doppler", "--tasks", "1", "--starts", "1", "--max-options",
                "1", "--threads", "1", "-o", out)
    assert r.code == 0, r.err
    header, record = (json.loads(x) for x in out.read_text().splitlines())
    assert "provenance" in header
    assert sorted(record["models"]) == sorted(method["requires"])
    assert {Path(m["path"]).name for m in record["models"].values()} == {
        role["file"] for role in doc["roles"]}


def test_a_roles_training_command_reads_the_models_it_needs(run_cli):
    """Each trained role's command is a doppler command taking each needed model as a required
    --ROLE (and --closure when listed), no other role's model, and torchrun only with ddp."""
    roles = listing(run_cli)["roles"]
    names = {r["name"] for r in roles}
    for role in roles:
        if role["command"] is None:
            continue
        command = cli.commands[role["command"]]
        need = {f"--{n}" for n in role["needs"]}
        assert need <= required_options(command), role
        assert not ({f"--{n}" for n in names} - need) & option_names(command), role
        assert ("--closure" in required_options(command)) == role["closure"], role
        assert ("torchrun" in (command.help or "")) == role["ddp"], role


def test_trains_is_requires_and_what_their_training_needs(run_cli):
    doc = listing(run_cli)
    needs = {r["name"]: r["needs"] for r in doc["roles"]}
    order = [r["name"] for r in doc["roles"]]
    for i, name in enumerate(order):
        assert set(needs[name]) <= set(order[:i]), name  # training order
    for m in doc["methods"]:
        closure, todo = set(), list(m["requires"])
        while todo:
            role = todo.pop()
            closure.add(role)
            todo += needs[role]
        assert m["trains"] == [r for r in order if r in closure], m["name"]
    assert [m["trains"] for m in doc["methods"] if m["name"] == "ltldog-r"] == [
        ["plan", "regressor"]]


def test_a_selection_lists_those_methods_and_the_roles_they_train(run_cli):
    doc = listing(run_cli, "ltldog-r", "doppler")
    assert [m["name"] for m in doc["methods"]] == ["ltldog-r", "doppler"]
    trained = {r for m in doc["methods"] for r in m["trains"]}
    assert {r["name"] for r in doc["roles"]} == trained


def test_shell_lines_say_what_the_json_says(run_cli):
    doc = listing(run_cli, "ltldog-r", "diffusion-policy")
    r = run_cli("methods", "--shell", "ltldog-r", "diffusion-policy")
    assert r.code == 0, r.err
    rows = [line.split() for line in r.out.splitlines()]
    assert rows == [["method", m["name"], *m["trains"]] for m in doc["methods"]] + [
        ["role", x["name"], x["file"], x["command"] or "-", "yes" if x["closure"] else "no",
         "yes" if x["ddp"] else "no", *x["needs"]] for x in doc["roles"]]
    r = run_cli("methods", "--shell")
    assert [w[1] for w in map(str.split, r.out.splitlines()) if w[0] == "method"] == (
        registry.method_names())


def test_the_table_names_every_method_and_file(run_cli):
    doc = listing(run_cli)
    r = run_cli("methods")
    assert r.code == 0, r.err
    for m in doc["methods"]:
        assert any(line.split()[:1] == [m["name"]] for line in r.out.splitlines()), m["name"]
    for role in doc["roles"]:
        assert role["file"] in r.out


@pytest.mark.parametrize(("args", "message"), [
    (["nope"], "unknown method 'nope'"),
    (["--json", "--shell"], "exclusive"),
])
def test_bad_usage_exits_2(run_cli, args, message):
    r = run_cli("methods", *args)
    assert r.code == 2 and message in r.err, r.err
    assert r.out == ""
