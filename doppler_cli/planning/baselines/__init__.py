"""The paper's baselines, each a :class:`~doppler_cli.planning.methods.Method` registered on
import (DESIGN §6.6):

* :mod:`.diffuser` -- ``diffuser``: one unguided long-horizon plan from the start, open loop.
* :mod:`.ltldog_s` -- ``ltldog-s``: posterior sampling with a smooth LTL satisfaction score.
* :mod:`.ltldog_r` -- ``ltldog-r``: guidance by a learned satisfaction regressor.
* :mod:`.q_guidance` -- ``q-guidance``: DOPPLER's options sampled with ∇Q guidance.
* :mod:`.diffusion_policy` -- ``diffusion-policy``: an imitation policy (PushT), no LTL.
"""

from . import diffuser, diffusion_policy, ltldog_r, ltldog_s, q_guidance  # noqa: F401
