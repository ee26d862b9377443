"""Planning: the receding-horizon planner and the methods it runs (DESIGN §6).

* :mod:`.planner` -- the batched receding-horizon loop (planning and rollout modes).
* :mod:`.methods` -- the method registry (``doppler``, ``doppler-iid``; the baselines add
  theirs through the same interface) and loading a run folder's models.
* :mod:`.starts` -- seeded start states per task, the same for every method and seed.
* :mod:`.perturb` -- the kidnapped-robot perturbation.
* :mod:`.records` -- plan stream records; :mod:`.results` -- rollout results and resume.
* :mod:`.plan_stage`, :mod:`.rollout_stage` -- the plan and rollout stages as functions
  (what ``doppler plan`` / ``doppler rollout`` run); :mod:`.plan_stream` -- the checked plan
  stream a rollout reads; :mod:`.checks` -- the input checks both stages share.

Modules import torch only when they run a model, so `doppler --help` stays fast.
"""
