"""The methods ``plan --method`` can run, behind one interface, and the models they load.

A :class:`Method` turns a batch of decision points -- states ``(n, obs_dim)`` in data units and
the formula each episode still has to satisfy -- into one trajectory per episode to execute
(``Decision.plans`` (n, H, D), ``[action, obs]`` rows in data units, row 0 at the state). The
planner (:mod:`.planner`) owns everything else: executing the trajectory (tracking its states,
or applying its actions), labelling, progressing the formula, replanning, stopping. So a new
method is one class and one :func:`register` call; the baselines ``diffuser``,
``ltldog-s``, ``ltldog-r``, ``q-guidance`` and ``diffusion-policy`` are registered the same way:

* an **option method** (:class:`OptionMethod`) proposes M options per state and picks the best
  by the critic (``doppler``: diversity-guided sampling; ``doppler-iid``: i.i.d.;
  ``q-guidance`` would pass its own guide to ``models.sampling.sample``);
* a **long-horizon baseline** sets ``open_loop = True`` (plan once, run it to its end, as the
  paper runs Diffuser and LTLDoG) and ``requires`` the model roles it loads (e.g. a
  ``plan.pt`` long-horizon diffusion model, registered with :func:`register_model_role`);
* ``execution = "actions"`` applies the planned actions instead of tracking the planned states
  (Diffusion Policy).

A role's :data:`TRAINING` says how a stage pipeline builds its model (the command, and the
models that training reads); ``doppler methods`` lists the methods, the roles they require,
the file of each role and its training, which the stage scripts read instead of a copy.

Every batch of decisions is ONE sampler call over all n states x M options and ONE critic call:
per-call overhead, not arithmetic, dominates CPU sampling (DESIGN §6.8).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula

if TYPE_CHECKING:  # torch is imported where a method runs, not when the CLI starts
    import torch

    from doppler_cli.models.sampling import Noise

__all__ = [
    "MODEL_ROLES",
    "Decision",
    "Method",
    "ModelFile",
    "Models",
    "OptionMethod",
    "TRAINING",
    "Training",
    "get_method",
    "load_models",
    "method_names",
    "register",
    "register_model_role",
    "role_order",
    "training_roles",
]


# -- models -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelFile:
    """One model role: the file it is read from inside ``--models RUN/`` and its loader
    ``loader(path, device, env_id) -> loaded object`` exposing ``content_hash``."""

    filename: str
    loader: Callable[[Path, str, str | None], Any]


def _load_diffusion(path: Path, device: str, env_id: str | None) -> Any:
    from doppler_cli.models.checkpoint import load_diffusion

    return load_diffusion(path, device=device, env_id=env_id)


def _load_critic(path: Path, device: str, env_id: str | None) -> Any:
    from doppler_cli.models.critic import load_critic

    return load_critic(path, device=device, env_id=env_id)


MODEL_ROLES: dict[str, ModelFile] = {
    "diffusion": ModelFile("diffusion.pt", _load_diffusion),
    "critic": ModelFile("critic.pt", _load_critic),
    # long-horizon diffusion model of the open-loop baselines (Diffuser, LTLDoG)
    "plan": ModelFile("plan.pt", _load_diffusion),
    # observation-conditioned action-chunk model of the Diffusion Policy baseline
    "policy": ModelFile("policy.pt", _load_diffusion),
}


def register_model_role(role: str, filename: str,
                        loader: Callable[[Path, str, str | None], Any]) -> None:
    """Declare a model file a method may require (e.g. ``plan`` -> ``plan.pt``)."""
    MODEL_ROLES[role] = ModelFile(filename, loader)


# -- training -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Training:
    """How a stage pipeline builds the model of a role: ``doppler COMMAND DATASET -o RUN/FILE``,
    reading the models of the roles it ``needs`` (each as ``--ROLE RUN/FILE``, so they are
    trained before it) and, with ``closure``, the closure of the training tasks
    (``--closure``). ``ddp``: the command trains one model with DDP under torchrun; otherwise
    it runs as one process."""

    command: str
    needs: tuple[str, ...] = ()
    closure: bool = False
    ddp: bool = True


# In training order: every role after the roles it needs. The long-horizon plan model and the
# policy are train-diffusion at a horizon of their own (the stage scripts' preset tables).
TRAINING: dict[str, Training] = {
    "diffusion": Training("train-diffusion"),
    # the option critic is trained on the option diffusion model's samples (Algorithm 1)
    "critic": Training("train-critic", needs=("diffusion",), closure=True),
    "plan": Training("train-diffusion"),
    # LTLDoG-R's satisfaction regressor is trained on the plan model's noised trajectories
    "regressor": Training("train-regressor", needs=("plan",), closure=True, ddp=False),
    "policy": Training("train-diffusion"),
}


def role_order() -> list[str]:
    """Every model role: the trained ones in training order, then those registered without
    a :class:`Training` (a method needing one cannot be run by the stage pipelines)."""
    return ([r for r in TRAINING if r in MODEL_ROLES]
            + [r for r in MODEL_ROLES if r not in TRAINING])


def training_roles(methods: Sequence[str]) -> list[str]:
    """The roles the ``methods`` require and, transitively, the roles their training needs:
    the models a pipeline builds for them, in training order (InputError: unknown method)."""
    wanted: set[str] = set()
    todo = [role for name in methods for role in get_method(name).requires]
    while todo:
        role = todo.pop()
        if role not in wanted:
            wanted.add(role)
            todo.extend(TRAINING[role].needs if role in TRAINING else ())
    return [r for r in role_order() if r in wanted]


@dataclass
class Models:
    """The loaded models of a run folder, by role, with their paths and content hashes."""

    loaded: dict[str, Any]
    device: str = "cpu"

    def __getitem__(self, role: str) -> Any:
        if role not in self.loaded:
            raise KeyError(f"model role '{role}' was not loaded")
        return self.loaded[role]

    def __contains__(self, role: object) -> bool:
        return role in self.loaded

    @property
    def files(self) -> dict[str, dict[str, str | None]]:
        """``{role: {"path", "content_hash"}}``: what a plan record names."""
        return {role: {"path": str(m.path), "content_hash": m.content_hash}
                for role, m in sorted(self.loaded.items())}

    @property
    def env_id(self) -> str:
        return next(iter(self.loaded.values())).env_id


def load_models(run_dir: str | os.PathLike[str] | None, roles: Sequence[str], *,
                env_id: str | None = None, device: str = "cpu",
                paths: Mapping[str, str | os.PathLike[str]] | None = None,
                expect: Mapping[str, str | None] | None = None) -> Models:
    """Load ``roles`` from ``run_dir`` (each role's default file name) or from ``paths``.

    ``env_id`` refuses models of another env; ``expect`` maps roles to the content hashes a
    plan record names, and a model whose hash differs is refused (InputError, exit 2): a
    rollout must replan with exactly the models that made the plan. The diffusion model and
    the critic must agree on the horizon and units (the critic is trained on that model's
    options).
    """
    loaded: dict[str, Any] = {}
    for role in roles:
        if role not in MODEL_ROLES:
            raise InputError(f"unknown model role '{role}' (known: {', '.join(MODEL_ROLES)})")
        spec = MODEL_ROLES[role]
        if paths is not None and role in paths:
            path = Path(paths[role])
        elif run_dir is not None:
            path = Path(run_dir) / spec.filename
        else:
            raise InputError(f"no path for the {role} model (give --models RUN/)")
        if run_dir is not None and not Path(run_dir).is_dir():
            raise InputError("not a directory (--models names a run folder holding "
                             f"{', '.join(MODEL_ROLES[r].filename for r in roles)})",
                             path=str(run_dir))
        if not path.exists():
            raise InputError(f"no {role} model here (expected {spec.filename} in the run "
                             "folder)", path=str(path))
        model = spec.loader(path, device, env_id)
        if expect is not None and role in expect and expect[role] != model.content_hash:
            raise InputError(
                f"{role} model has content hash {model.content_hash}, but the plan record "
                f"was made with {expect[role]} (an incompatible or retrained model; plan again "
                "with these models)", path=str(path))
        loaded[role] = model
    _check_compatible(loaded)
    return Models(loaded=loaded, device=device)


def _check_compatible(loaded: Mapping[str, Any]) -> None:
    # A model only valid beside another one (the regressor beside the plan model it was
    # trained on) checks the pairing itself, with the same check its method runs.
    for model in loaded.values():
        check = getattr(model, "check_compatible", None)
        if check is not None:
            check(loaded)
    if "diffusion" in loaded and "critic" in loaded:
        d, c = loaded["diffusion"], loaded["critic"]
        dc, cc = d.model.config, c.config
        if d.env_id != c.env_id:
            raise InputError(f"critic is for env '{c.env_id}', the diffusion model for "
                             f"'{d.env_id}'", path=str(c.path))
        if (dc.horizon, dc.obs_dim, dc.act_dim) != (cc.horizon, cc.obs_dim, cc.act_dim):
            raise InputError(
                f"critic expects options of horizon {cc.horizon} with obs_dim {cc.obs_dim} / "
                f"act_dim {cc.act_dim}, the diffusion model makes horizon {dc.horizon}, "
                f"{dc.obs_dim} / {dc.act_dim}", path=str(c.path))
        inputs = c.training.get("inputs")
        trained_on = inputs.get("diffusion_hash") if isinstance(inputs, dict) else None
        if trained_on and d.content_hash and trained_on != d.content_hash:
            raise InputError(f"critic was trained on diffusion model {trained_on}, not on "
                             f"{d.content_hash}", path=str(c.path))


# -- methods ------------------------------------------------------------------------------------
@dataclass
class Decision:
    """What a method decided for n episodes: the trajectory each executes (data units,
    ``[action, obs]`` rows, row 0 at the decision state), the chosen option's score (the
    critic's Q, NaN when there is none) and, for option methods, all candidates (n, M, H, D)
    with their scores ``values`` (n, M), from which the planner may choose by another rule
    (:mod:`.selection`)."""

    plans: np.ndarray
    scores: np.ndarray
    candidates: np.ndarray | None = None
    values: np.ndarray | None = None

    def choosing(self, pick: np.ndarray) -> Decision:
        """This decision with episode i executing candidate ``pick[i]`` (and its value)."""
        if self.candidates is None or self.values is None:
            raise ValueError("this decision has no candidates to choose among")
        rows = np.arange(len(pick))
        return replace(self, plans=self.candidates[rows, pick].astype(np.float64),
                       scores=self.values[rows, pick])


class Method(ABC):
    """A planning method. Subclasses set the class attributes and implement :meth:`decide`."""

    name: ClassVar[str]
    summary: ClassVar[str] = ""
    requires: ClassVar[tuple[str, ...]] = ("diffusion", "critic")
    open_loop: ClassVar[bool] = False
    execution: ClassVar[str] = "track"
    default_m: ClassVar[int] = 4
    # The settings key of the method's LTL guidance scale, which `plan --guide-scale` sets
    # (None: the method has none, and refuses the flag).
    guide_scale_setting: ClassVar[str | None] = None

    def horizon(self, models: Models) -> int:
        """Rows H of the trajectories :meth:`decide` returns (k + 1 for options)."""
        return int(models["diffusion"].model.config.horizon)

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        """The method's settings as recorded in plan records and results."""
        return {"m": int(m), "zeta": float(zeta)}

    @abstractmethod
    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Noise) -> Decision:
        """Plans (N, H, D) for N states with their formulas, and their scores."""


@dataclass
class OptionMethod(Method):
    """Propose M options per state with the diffusion model and execute the critic's argmax:
    ``o* = argmax_o Q1(s, φ, o)`` (DOPPLER's deployment rule). The setting ``value``
    (``plan --critic-value``; absent = ``q1``) ranks by min(Q1, Q2) or their mean instead."""

    propose_fn: Callable[..., torch.Tensor] | None = None

    def propose(self, models: Models, start: torch.Tensor, settings: Mapping[str, Any],
                generator: Noise) -> torch.Tensor:
        """(n, obs_dim) -> (n, M, H, D) option trajectories in data units."""
        assert self.propose_fn is not None, f"{self.name}: no option proposer"
        return self.propose_fn(models["diffusion"].model, start, settings, generator)

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Noise) -> Decision:
        import torch

        from doppler_cli.models.critic import score

        device = models.device
        start = torch.as_tensor(np.asarray(states, dtype=np.float32), device=device)
        options = self.propose(models, start, settings, generator)
        q = score(models["critic"].critic, start, list(formulas), options,
                  which=str(settings.get("value", "q1")))
        best = torch.argmax(q, dim=1)
        rows = torch.arange(len(best), device=q.device)
        plans = options[rows, best].detach().cpu().numpy().astype(np.float64)
        return Decision(plans=plans, scores=q[rows, best].detach().cpu().numpy(),
                        candidates=options.detach().cpu().numpy(),
                        values=q.detach().cpu().numpy())


def _diverse(model: Any, start: torch.Tensor, settings: Mapping[str, Any],
             generator: Noise) -> torch.Tensor:
    from doppler_cli.models.sampling import sample_diverse

    return sample_diverse(model, start, m=int(settings["m"]), zeta=float(settings["zeta"]),
                          generator=generator)


def _iid(model: Any, start: torch.Tensor, settings: Mapping[str, Any],
         generator: Noise) -> torch.Tensor:
    from doppler_cli.models.sampling import sample_iid

    return sample_iid(model, start, m=int(settings["m"]), generator=generator)


@dataclass
class DopplerMethod(OptionMethod):
    name: ClassVar[str] = "doppler"
    summary: ClassVar[str] = ("DOPPLER: M diversity-guided options (Algorithm 2, zeta = 1), "
                              "argmax of the option critic, receding horizon")
    propose_fn: Callable[..., torch.Tensor] = field(default=_diverse)


@dataclass
class DopplerIIDMethod(OptionMethod):
    name: ClassVar[str] = "doppler-iid"
    summary: ClassVar[str] = ("DOPPLER without diversity: M i.i.d. options, argmax of the "
                              "option critic (the paper's 'w.o. diversity' ablation)")
    propose_fn: Callable[..., torch.Tensor] = field(default=_iid)

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        return {"m": int(m), "zeta": 0.0}  # zeta has no effect: recorded as what ran


_REGISTRY: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add a method to the registry (``plan --method NAME``); returns it."""
    _REGISTRY[method.name] = method
    return method


def method_names() -> list[str]:
    """Registered method names, in registration order."""
    return list(_REGISTRY)


def get_method(name: str) -> Method:
    """The registered method ``name``; InputError listing the known ones otherwise."""
    if name not in _REGISTRY:
        raise InputError(f"unknown method '{name}' (known: {', '.join(_REGISTRY)})")
    return _REGISTRY[name]


register(DopplerMethod())
register(DopplerIIDMethod())

# The baselines register themselves on import (after the registry exists, so the import sits
# here); their modules import torch only when a method runs.
from doppler_cli.planning import baselines as _baselines  # noqa: E402,F401
