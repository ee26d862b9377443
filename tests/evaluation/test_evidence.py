"""The statistics table's paired reference: the paper's method, and only one group of it."""

from __future__ import annotations

import json

import pytest

from doppler_cli.evaluation.evidence import evidence_rows
from doppler_cli.evaluation.metrics import method_label


def _rows(method: str, settings: dict, failed: set[tuple[int, str, int]]) -> list[dict]:
    """Rollout rows of 2 seeds x 2 tasks x 2 starts, satisfied except the (seed, task, start)
    in ``failed``."""
    return [{"env": "maze2d-medium", "method": method, "settings": json.dumps(settings),
             "condition": "nominal", "split": "val", "seed": seed, "task": task,
             "start": start, "mode": "rollout",
             "verdict": "violated" if (seed, task, start) in failed else "satisfied"}
            for seed in (0, 1) for task in ("val:0", "val:1") for start in (0, 1)]


PLAIN = {"m": 4, "zeta": 1.0}
LABELS = {**PLAIN, "critic_inputs": "labels"}
ZETA = {**PLAIN, "zeta": 0.5}
EVERY_EPISODE = {(s, t, i) for s in (0, 1) for t in ("val:0", "val:1") for i in (0, 1)}


def _by_label(rows: list[dict]) -> dict[str, dict]:
    out = evidence_rows(rows, lambda *_: {}, method_label)
    return {r["label"]: r["roll_sat"] for r in out}


def test_two_paper_method_groups_pair_with_the_plain_one() -> None:
    # The plain doppler row fails one of seed 0's four episodes (seed rates 75 and 100 %);
    # the label-reading critic's row and diffuser's rows are pure, so the paired differences
    # are the per-seed rate differences averaged: (25 + 0) / 2 and (-75 - 100) / 2.
    rows = (_rows("doppler", PLAIN, {(0, "val:0", 1)}) + _rows("doppler", LABELS, set())
            + _rows("diffuser", {"m": 1, "zeta": 0.0}, EVERY_EPISODE))
    cells = _by_label(rows)
    assert set(cells) == {"doppler", "doppler (critic_inputs=labels)", "diffuser"}
    assert cells["doppler"]["paired"] is None
    assert cells["doppler (critic_inputs=labels)"]["paired"]["mean"] == pytest.approx(12.5)
    assert cells["diffuser"]["paired"]["mean"] == pytest.approx(-87.5)


def test_no_reference_when_the_paper_method_groups_are_all_variants() -> None:
    rows = (_rows("doppler", ZETA, set()) + _rows("doppler", LABELS, set())
            + _rows("diffuser", {"m": 1, "zeta": 0.0}, EVERY_EPISODE))
    assert all(cell["paired"] is None for cell in _by_label(rows).values())


def test_a_single_paper_method_variant_is_the_reference() -> None:
    rows = _rows("doppler", ZETA, set()) + _rows("diffuser", {"m": 1, "zeta": 0.0}, EVERY_EPISODE)
    cells = _by_label(rows)
    assert cells["doppler (zeta=0.5)"]["paired"] is None
    assert cells["diffuser"]["paired"]["mean"] == pytest.approx(-100.0)


def test_two_groups_both_labelled_plainly_leave_no_reference() -> None:
    # The same label for two settings (a default spelled out): neither is the one plain row.
    spelled = {**PLAIN, "precision": "float32"}
    rows = (_rows("doppler", PLAIN, set()) + _rows("doppler", spelled, {(0, "val:0", 1)})
            + _rows("diffuser", {"m": 1, "zeta": 0.0}, EVERY_EPISODE))
    out = evidence_rows(rows, lambda *_: {}, method_label)
    assert [r["label"] for r in out].count("doppler") == 2
    assert all(r["roll_sat"]["paired"] is None for r in out)


def test_a_named_reference_pairs_every_row_with_it() -> None:
    # doppler-iid with the default option model fails seed 0's (val:0, 0) and (val:1, 1):
    # seed rates 50 and 100 %. The position-conditioned model's i.i.d. row is pure, so against
    # the named i.i.d. reference its paired difference is (50 + 0) / 2 = +25 points; the
    # doppler row (pure) is paired with the same reference, not with itself.
    iid = {"m": 4, "zeta": 0.0, "critic_inputs": "labels"}
    rows = (_rows("doppler-iid", iid, {(0, "val:0", 0), (0, "val:1", 1)})
            + _rows("doppler-iid", {**iid, "inpaint": "position"}, set())
            + _rows("doppler", LABELS, set()))
    ref = "doppler-iid (critic_inputs=labels)"
    out = {r["label"]: r["roll_sat"]
           for r in evidence_rows(rows, lambda *_: {}, method_label, reference=ref)}
    assert out[ref]["paired"] is None
    assert out["doppler-iid (critic_inputs=labels, inpaint=position)"]["paired"]["mean"] == 25.0
    assert out["doppler (critic_inputs=labels)"]["paired"]["mean"] == 25.0


def test_a_named_reference_no_row_has_is_refused() -> None:
    from doppler_cli.errors import InputError

    rows = _rows("doppler", LABELS, set())
    with pytest.raises(InputError, match="--reference 'doppler-iid': no row has that label"):
        evidence_rows(rows, lambda *_: {}, method_label, reference="doppler-iid")
