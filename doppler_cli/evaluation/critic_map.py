"""A look at the option critic: max_o Q(s, φ, o) over the scene, for a formula and its
progressions (what ``train-critic --preview`` writes).

It lives with the trainers (:mod:`doppler_cli.learn.previews`), which draw it after training
and may not import evaluation; this module keeps the evaluation-side name.
"""

from __future__ import annotations

from doppler_cli.learn.previews import critic_map, panel_formulas, write_critic_map

__all__ = ["critic_map", "panel_formulas", "write_critic_map"]
