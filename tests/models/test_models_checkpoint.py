"""Checkpoints: weights_only loading, bit-identical reload, refusal of foreign checkpoints."""

from __future__ import annotations

import pytest
import torch

from doppler_cli.artifacts import diff_artifacts
from doppler_cli.errors import InputError
from doppler_cli.models import FORMAT, diffusion_payload, load_diffusion, sample_iid, save_diffusion
from doppler_cli.models.checkpoint import content_hash


def test_checkpoint_format_and_weights_only(trained_tiny):
    path, _ = trained_tiny
    raw = torch.load(path, map_location="cpu", weights_only=True)
    assert raw["format"] == FORMAT
    assert set(raw) >= {"config", "state_dict", "normalizer", "env_id", "env_spec", "training",
                        "provenance", "content_hash"}
    assert raw["env_id"] == "maze2d-medium"
    assert raw["normalizer"]["mins"].shape == (6,)
    assert raw["content_hash"] == content_hash(raw)
    assert raw["provenance"]["content_hash"] == raw["content_hash"]


def test_reload_is_bit_identical(trained_tiny, tmp_path, starts_of):
    path, data = trained_tiny
    loaded = load_diffusion(path)
    start = starts_of(data, 5, loaded.model.config.horizon)
    a = sample_iid(loaded.model, start, 3, generator=torch.Generator().manual_seed(11))
    # Save what was loaded under a new name and load that: the same samples, bit for bit.
    payload = diffusion_payload(loaded.model, env_id=loaded.env_id, env_spec=loaded.env_spec,
                                training=loaded.training, provenance=None)
    assert payload["content_hash"] == loaded.content_hash
    copy = tmp_path / "copy.pt"
    save_diffusion(copy, payload)
    again = load_diffusion(copy)
    b = sample_iid(again.model, start, 3, generator=torch.Generator().manual_seed(11))
    assert torch.equal(a, b)
    assert diff_artifacts(path, copy).equal  # provenance differs, content does not
    with pytest.raises(InputError, match="exists"):
        save_diffusion(copy, payload)


def test_refuses_foreign_and_damaged_checkpoints(trained_tiny, tmp_path):
    path, _ = trained_tiny
    with pytest.raises(InputError, match="env 'maze2d-medium', not 'pusht'"):
        load_diffusion(path, env_id="pusht")
    with pytest.raises(InputError, match="obs_dim 4, expected 5"):
        load_diffusion(path, obs_dim=5)
    with pytest.raises(InputError, match="act_dim 2, expected 3"):
        load_diffusion(path, act_dim=3)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable diffusion checkpoint"):
        load_diffusion(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something/1"}, other)
    with pytest.raises(InputError, match="not a diffusion checkpoint"):
        load_diffusion(other)
    with pytest.raises(InputError, match="no such file"):
        load_diffusion(tmp_path / "missing.pt")


class _Payload:
    """Unpickling this calls ``exec``: it writes the file ``target`` (the proof it ran)."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (exec, (f"open({self.target!r}, 'w').write('pwned')",))


@pytest.mark.parametrize("container", ["raw pickle", "torch.save archive"])
def test_a_checkpoint_holding_code_is_refused_and_never_run(tmp_path, container, run_cli):
    import pickle
    import warnings

    proof = tmp_path / "pwned.txt"
    evil = tmp_path / "evil.pt"
    if container == "raw pickle":
        evil.write_bytes(pickle.dumps({"format": FORMAT, "x": _Payload(proof)}, protocol=4))
        expected = "not a doppler diffusion checkpoint (a raw Python pickle, which doppler " \
                   "never loads)"
    else:
        torch.save({"format": FORMAT, "x": _Payload(proof)}, evil)
        expected = "not a doppler diffusion checkpoint: refused: it holds code (pickled " \
                   "objects: exec), which doppler never loads"
    assert not proof.exists()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(InputError) as err:
            load_diffusion(evil)
    assert str(err.value) == f"{evil}: {expected}"
    assert "weights_only" not in str(err.value)
    assert [str(w.message) for w in caught] == []  # no torch warning reaches the user
    assert not proof.exists()
    # Through the CLI: one line on stderr, exit 2, nothing executed.
    r = run_cli("diff", str(evil), str(evil))
    assert r.code == 2
    assert r.err.strip().splitlines() == [
        f"doppler: error: {evil}: {expected.replace('diffusion checkpoint', 'checkpoint')}"]
    assert not proof.exists()
