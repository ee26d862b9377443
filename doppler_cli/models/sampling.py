"""Sampling options: i.i.d. batches and diversity-guided batches (Algorithm 2), one loop.

Every sampler draws ``M`` options for each of ``B`` start states at once and returns
``(B, M, H, D)`` trajectories of ``[action, obs]`` steps (data units unless ``normalized``).

The reverse loop is DDPM with x0 prediction. With an x0-predicting denoiser the Tweedie
estimate ``x0_hat`` of Algorithm 2 is the network's (clipped, start-inpainted) output itself.
A **guide** plugs into the loop: ``guide(x0_hat, i) -> objective`` where ``x0_hat`` is the
normalized ``(B, M, H, D)`` estimate at reverse step ``i`` (T-1 ... 0) and the objective has
shape ``(B, M)`` (per sample) or ``(B,)`` (per batch of M); after the reverse step,

    x_{i-1} <- x_{i-1} + zeta_i * grad_{x_i} sum(objective)      (autograd through the net)

and the start is inpainted again. ``zeta_i = 0`` for the last ``off_last`` steps (i < 2 by
default, as in the reference), and any step with ``zeta_i = 0`` skips autograd entirely, so
``zeta = 0`` reproduces i.i.d. sampling bit for bit with the same generator. Diversity guidance
is the guide :func:`logdet_diversity`; Q-guidance and the LTLDoG baselines pass their own.

``n_guide_steps = K >= 1`` switches to the update of Diffuser's guided sampler
(``n_step_guided_p_sample``; LTLDoG-R's reference runs it with K = 10): before the reverse
step, K times

    x_i <- inpaint(x_i + zeta_i * grad_{x_i} sum(objective(x0_hat(x_i))))

and the reverse step then starts from the updated ``x_i`` (its own ``x0_hat``, no gradient).
``ps_steps = K >= 1`` is LTLDoG-S's posterior-sampling update instead (the reference's
``n_step_ps_p_sample``, its ``n_guide_steps`` = 10): the reverse step is taken unguided, and a
sample whose objective at ``x0_hat(x_{i-1})`` is not above ``ps_threshold`` (the LTL score's
0: satisfied) gets ``zeta_i * grad_{x_i} objective`` (computed once, at x_i) added to
``x_{i-1}`` up to K times, stopping as soon as it is above; a batch already above skips the
gradient. ``scale_by_variance`` multiplies ``zeta_i`` by the posterior variance of step i
(Diffuser's ``scale_grad_by_std``), in any mode. The defaults (K = 0, no scaling) are Algorithm 2's
update above, unchanged.

Diversity objective (Algorithm 2, lines 6-7): ``log det(L + eps I)`` with L the cosine Gram
matrix of the M estimates' positions. Positions are taken relative to the (shared, inpainted)
start and flattened over steps 1..H-1 (``relative=False`` uses them as they are): all M options
leave the same point, and without the shift the cosine of two paths would mostly measure where
in the scene the start lies (a start far from the origin gives cos ~ 1 for any two paths) rather
than where the paths go. The guard: cosine features are normalized with a floor on the norm
(an option that does not move has a finite gradient), ``eps I`` keeps ``L + eps I`` positive
definite so the log-determinant is finite (``L`` is a Gram matrix, PSD), a non-finite gradient
is zeroed, and ``max_grad_norm`` optionally clips each sample's step.

Precision: the denoiser runs in float32 unless a block sets another with :func:`precision`
(``plan --precision``). ``bfloat16`` runs every denoiser call under ``torch.autocast`` of the
model's device (convolutions and linear layers in bfloat16, the rest as autocast decides) and
returns its estimate as float32: the sample, the noise, the schedule arithmetic, the guide's
objective (the log-determinant, the critic) and the update stay float32. It changes the
floating-point results (more for guided samples, whose gradient goes through the denoiser), so
a run with it is a variant to be validated, never the default.

Sampling steps: the reverse loop runs all T steps of the model unless a block sets fewer with
:func:`sampling_steps` (``plan --sampling-steps K``) or :func:`sample` is given ``steps=K``:
then it runs K steps of the respaced schedule (:meth:`Schedule.respaced`, Nichol & Dhariwal's
respacing: K evenly spaced steps of the T, always 0 and T-1, the posterior jumping from one
kept step to the previous), calling the network with the kept steps' ORIGINAL indices. Every
index the loop hands out stays an original step index: the guide's ``i`` and the callback's
are the kept step ``t_j`` (the noise level the denoiser sees, which LTLDoG-R's regressor takes
as its own time input), and a zeta sequence of T values is read at ``t_j``. ``off_last`` keeps
its meaning of "no guidance for the last ``off_last`` reverse steps": it counts the steps the
loop runs (the last ``off_last`` of the K), not original indices, so K <= ``off_last`` leaves
no guided step. ``scale_by_variance`` uses
the respaced step's posterior variance, the noise that step adds. K = T is the default path,
bit for bit. Fewer steps change the samples (a coarser chain of the same trained model): a
run with them is a variant with its own row, never the default.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from collections.abc import Callable, Iterator, Sequence

import torch
from torch import Tensor

from .diffusion import OptionDiffusion

Guide = Callable[[Tensor, int], Tensor]
# One generator for the whole batch, or one per start state: with one per start, a start's M
# options depend on its own generator only, not on which other starts share the batch.
Noise = torch.Generator | Sequence[torch.Generator] | None

# The sampler's default zeta. The reference deploys zeta = 1 (``plan --zeta``'s default) with
# its own feature scaling; with these features 0.5 keeps Maze2d's options nearly as wall-free
# as unguided sampling while spreading them well apart, and zeta = 1 spreads them further at a
# visible cost in wall-free paths (docs/experiments/diffusion-and-critic.md, "Option quality on
# Maze2d-medium").
DEFAULT_ZETA = 0.5
DEFAULT_EPS = 1e-3
DEFAULT_OFF_LAST = 2
_NORM_FLOOR = 1e-3

# Denoiser precisions (``plan --precision``): float32 is the exact path; a run with another is
# a variant (module docstring, Precision).
PRECISIONS = ("float32", "bfloat16")
DEFAULT_PRECISION = "float32"
_PRECISION: contextvars.ContextVar[str] = contextvars.ContextVar(
    "sampling_precision", default=DEFAULT_PRECISION)


def check_precision(name: str) -> str:
    """``name`` if it is one of :data:`PRECISIONS`, else ValueError naming them."""
    if name not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    return name


@contextlib.contextmanager
def precision(name: str) -> Iterator[None]:
    """The denoiser precision of every sampler call in the block (restored after it)."""
    token = _PRECISION.set(check_precision(name))
    try:
        yield
    finally:
        _PRECISION.reset(token)


def current_precision() -> str:
    """The precision :func:`sample` runs its denoiser in here (float32 outside any block)."""
    return _PRECISION.get()


# Reverse steps per sample (``plan --sampling-steps``): None = all T of the model, the exact
# path; fewer is a variant (module docstring, Sampling steps).
_SAMPLING_STEPS: contextvars.ContextVar[int | None] = contextvars.ContextVar(
    "sampling_steps", default=None)


def check_sampling_steps(k: int | None, n_steps: int | None = None) -> int | None:
    """``k`` if it is None (all steps) or an int >= 1 (and <= ``n_steps`` when given), else
    ValueError."""
    if k is None:
        return None
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"sampling steps must be an integer >= 1, got {k!r}")
    if n_steps is not None and k > n_steps:
        raise ValueError(f"sampling steps must be <= the model's {n_steps} diffusion steps, "
                         f"got {k}")
    return k


@contextlib.contextmanager
def sampling_steps(k: int | None) -> Iterator[None]:
    """The reverse steps of every sampler call in the block (None: all T; restored after)."""
    token = _SAMPLING_STEPS.set(check_sampling_steps(k))
    try:
        yield
    finally:
        _SAMPLING_STEPS.reset(token)


def current_sampling_steps() -> int | None:
    """The reverse steps :func:`sample` runs here (None = all T, outside any block)."""
    return _SAMPLING_STEPS.get()


Denoiser = Callable[..., Tensor]


def _denoiser(model: OptionDiffusion, name: str) -> Denoiser:
    """``predict_x0`` of ``model`` in precision ``name``: the model's own method for float32
    (the exact path); otherwise under autocast, its estimate returned as float32."""
    if name == DEFAULT_PRECISION:
        return model.predict_x0
    dtype = {"bfloat16": torch.bfloat16}[check_precision(name)]
    device_type = model.mask.device.type

    def predict_x0(x_t: Tensor, cond: Tensor, feats: list[Tensor] | None = None) -> Tensor:
        with torch.autocast(device_type, dtype=dtype):
            x0 = model.predict_x0(x_t, cond, feats=feats)
        return x0.float()

    return predict_x0


def zeta_schedule(
    zeta: float | Sequence[float], n_steps: int, off_last: int = DEFAULT_OFF_LAST
) -> list[float]:
    """Per-step guidance scales, index i = reverse step (T-1 ... 0): a constant or a sequence
    of T values, zero where ``i < off_last``."""
    if isinstance(zeta, (int, float)):
        z = [float(zeta)] * n_steps
    else:
        z = [float(v) for v in zeta]
        if len(z) != n_steps:
            raise ValueError(f"zeta needs {n_steps} values (one per diffusion step), got {len(z)}")
    return [0.0 if i < off_last else z[i] for i in range(n_steps)]


def logdet_diversity(
    x0_hat: Tensor,
    channels: Sequence[int],
    *,
    eps: float = DEFAULT_EPS,
    relative: bool = True,
) -> Tensor:
    """``log det(L + eps I)`` per batch: x0_hat (B, M, H, D) -> (B,).

    ``L[u, v] = cos(p_u, p_v)`` over the M flattened position paths ``p`` (``channels`` of
    each step; relative to step 0 unless ``relative=False``). See the module docstring.
    """
    b, m, h, _ = x0_hat.shape
    pos = x0_hat[..., list(channels)]
    if relative:
        pos = pos[:, :, 1:] - pos[:, :, :1]
    feats = pos.reshape(b, m, -1)
    norm = feats.norm(dim=-1, keepdim=True).clamp_min(_NORM_FLOOR)
    unit = feats / norm
    gram = unit @ unit.transpose(1, 2)
    eye = torch.eye(m, dtype=gram.dtype, device=gram.device)
    return torch.logdet(gram + eps * eye)


def diversity_guide(
    model: OptionDiffusion, *, eps: float = DEFAULT_EPS, relative: bool = True
) -> Guide:
    """The guide of Algorithm 2 for ``model``'s position channels."""
    channels = model.config.position_channels

    def guide(x0_hat: Tensor, i: int) -> Tensor:
        return logdet_diversity(x0_hat, channels, eps=eps, relative=relative)

    return guide


def _prefer_native_conv(model: OptionDiffusion, n: int, device: torch.device) -> bool:
    """Whether oneDNN convolutions should be off for a batch of n trajectories.

    oneDNN has a fixed cost per Conv1d call whatever the size, which on a CPU is most of a
    decision's latency at small M; torch's native convolution is faster for such small
    batches but much slower for large ones (docs/experiments/diffusion-and-critic.md, "Training
    throughput and decision latency"). The rule keeps native for n * width <= 512, the
    crossover on the small preset's shapes.
    """
    width = model.config.dim * max(model.config.dim_mults)
    return device.type == "cpu" and n * width <= 512


@contextlib.contextmanager
def _onednn(enabled: bool) -> Iterator[None]:
    """Turn oneDNN off for a block (never on, when the user has turned it off). Not
    ``torch.backends.mkldnn.flags``: that also sets TF32 and warns about Intel GPUs."""
    old = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = bool(old and enabled)
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = old


@contextlib.contextmanager
def frozen(*modules: torch.nn.Module) -> Iterator[None]:
    """Parameters of ``modules`` not requiring grad for a block (restored after it).

    Guidance differentiates the objective with respect to the sample only; with the weights
    marked as not requiring grad, autograd neither records their edges nor keeps what their
    gradients would need. The gradient with respect to the sample is computed by the same
    kernels either way, so the floats are the same.
    """
    params = [p for mod in modules for p in mod.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def _view(x: Tensor, b: int, m: int) -> Tensor:
    """Channels layout (B*M, D, H) -> the guide's (B, M, H, D) view."""
    return x.view(b, m, x.shape[1], x.shape[2]).transpose(2, 3)


def _per_sample(objective: Tensor, b: int, m: int) -> Tensor:
    """A guide's (B, M) or per-batch (B,) objective as one value per sample (B*M,)."""
    if objective.ndim == 1:
        objective = objective[:, None].expand(b, m)
    return objective.reshape(b * m)


def _clean_grad(grad: Tensor, max_grad_norm: float | None) -> Tensor:
    """A guidance gradient with non-finite entries zeroed and, optionally, each sample's norm
    clipped to ``max_grad_norm``."""
    grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
    if max_grad_norm is not None:
        norms = grad.flatten(1).norm(dim=1).clamp_min(1e-12).view(-1, 1, 1)
        grad = grad * (max_grad_norm / norms).clamp(max=1.0)
    return grad


def _step_features(model: OptionDiffusion, device: torch.device) -> list[list[Tensor]]:
    """Time biases of every block at every step, as views (1, C, 1) indexed [step][block]."""
    t = torch.arange(model.n_steps, device=device)
    per_block = [f.unsqueeze(1).unbind(0) for f in model.net.time_features(t)]
    return [list(fs) for fs in zip(*per_block, strict=True)]


def sample(
    model: OptionDiffusion,
    start_obs: Tensor,
    m: int = 1,
    *,
    guide: Guide | None = None,
    zeta: float | Sequence[float] = DEFAULT_ZETA,
    off_last: int = DEFAULT_OFF_LAST,
    max_grad_norm: float | None = None,
    generator: Noise = None,
    normalized: bool = False,
    callback: Callable[[int, Tensor, Tensor], None] | None = None,
    n_guide_steps: int = 0,
    scale_by_variance: bool = False,
    ps_steps: int = 0,
    ps_threshold: float = 0.0,
    guide_on: str = "x0",
    steps: int | None = None,
) -> Tensor:
    """M options for each start obs (B, obs_dim) (data units) -> (B, M, H, D).

    Without ``guide`` (or with all-zero ``zeta``) this is i.i.d. DDPM sampling under
    ``torch.inference_mode``; with one it is guided batch sampling (module docstring).
    ``n_guide_steps`` >= 1 applies the guide K times to ``x_i`` before each reverse step
    (Diffuser; LTLDoG-R) instead of once after it; ``ps_steps`` >= 1 is LTLDoG-S's
    posterior-sampling update (up to K additions after an unguided reverse step, per sample
    until its objective exceeds ``ps_threshold``); ``scale_by_variance`` scales ``zeta_i`` by
    the step's posterior variance. ``guide_on="xt"`` (with ``n_guide_steps``) hands the guide
    the noisy ``x_i`` itself instead of the denoiser's ``x0_hat`` (LTLDoG-R's regressor is
    trained on noisy trajectories). ``steps`` = K runs K respaced reverse steps instead of
    the model's T (default: the :func:`sampling_steps` block's, else all T; module
    docstring, Sampling steps).
    ``generator`` (on the model's device) makes the draw reproducible; a sequence of B
    generators draws start j's noise from generator j alone (a planner batching many episodes
    gets the same options for an episode whatever else is in the batch); ``normalized``
    returns [-1, 1] units instead of data units. ``callback(i, x_i, x0_hat)`` sees every
    reverse step's input and estimate (normalized, channels layout (B*M, D, H); for
    visualizing the chain and for tests). The model should be in eval mode.
    """
    if start_obs.ndim != 2 or start_obs.shape[1] != model.config.obs_dim:
        raise ValueError(f"start_obs must be (B, {model.config.obs_dim}), "
                         f"got {tuple(start_obs.shape)}")
    if m < 1:
        raise ValueError("m must be >= 1")
    if n_guide_steps < 0 or ps_steps < 0:
        raise ValueError(f"n_guide_steps and ps_steps must be >= 0, got {n_guide_steps} and "
                         f"{ps_steps}")
    if n_guide_steps and ps_steps:
        raise ValueError("n_guide_steps and ps_steps are two guidance schemes: give one")
    if guide_on not in ("x0", "xt") or (guide_on == "xt" and not n_guide_steps):
        raise ValueError(f"guide_on must be 'x0' or 'xt' (the latter with n_guide_steps), got "
                         f"{guide_on!r}")
    cfg = model.config
    k = check_sampling_steps(steps if steps is not None else current_sampling_steps(),
                             model.n_steps)
    sch, kept = model.schedule.respaced(k if k is not None else model.n_steps)
    # j = 0..K-1 indexes the loop's steps (and ``sch``); kept[j] is step j's original index
    n_steps = len(kept)
    device = model.mask.device
    if guide is None:
        zetas = [0.0] * n_steps
    else:  # zeta read at the original step; off for the last off_last steps the loop runs
        per_t = zeta_schedule(zeta, model.n_steps, 0)
        zetas = [0.0 if j < off_last else per_t[t] for j, t in enumerate(kept)]
    if scale_by_variance:
        # Diffuser's model_var: exp of the clipped posterior log-variance (step 1's at t = 0)
        var = sch.posterior_log_variance_clipped
        zetas = [z * math.exp(float(var[j])) if z != 0.0 else 0.0 for j, z in enumerate(zetas)]
    guided = any(z != 0.0 for z in zetas)
    b = start_obs.shape[0]
    n = b * m
    shape = (n, cfg.transition_dim, cfg.horizon)
    # the model caches its own schedule's; a respaced one is computed here
    coef1, coef2, std = ((model.coef1, model.coef2, model.std) if sch is model.schedule
                         else sch.reverse_coefficients())

    native = _prefer_native_conv(model, n, device)
    predict_x0 = _denoiser(model, current_precision())
    with torch.inference_mode(not guided), torch.no_grad(), _onednn(not native), \
            frozen(*((model,) if guided else ())):
        cond = model.start_condition(start_obs.to(device=device, dtype=torch.float32))
        if m > 1:
            cond = cond.repeat_interleave(m, dim=0)
        feats = _step_features(model, device)
        x = model.inpaint(_randn(shape, generator, device, b), cond)
        x0 = x
        cached: Tensor | None = None  # x0_hat of x at step i, when ps steps computed it
        for j in reversed(range(n_steps)):
            i = kept[j]  # the original step index: the network's time input and the guide's
            z = zetas[j]
            known, cached = cached, None
            if z == 0.0:
                x0 = known if known is not None else predict_x0(x, cond, feats=feats[i])
                grad = None
            elif ps_steps:
                # LTLDoG-S (its n_step_ps_p_sample): an unguided reverse step; then the samples
                # whose estimate at x_{i-1} is not above ps_threshold get zeta_i * grad_{x_i}
                # (computed once) added, up to K times, each stopping once it is above.
                assert guide is not None
                x0 = known if known is not None else predict_x0(x, cond, feats=feats[i])
                if callback is not None:
                    callback(i, x, x0)
                if j == 0:
                    break
                nxt = coef1[j] * x0 + coef2[j] * x
                nxt.add_(_randn(shape, generator, device, b), alpha=std[j])
                nxt = model.inpaint(nxt, cond)
                # judged at the next step, where x_{i-1} is denoised next (the reference
                # reuses step i's time embedding for this check)
                prev = kept[j - 1]
                est = predict_x0(nxt, cond, feats=feats[prev])
                need = _per_sample(guide(_view(est, b, m), prev), b, m) <= ps_threshold
                if bool(need.any()):
                    x_req = x.detach().requires_grad_(True)
                    with torch.enable_grad():
                        e0 = predict_x0(x_req, cond, feats=feats[i])
                        (g,) = torch.autograd.grad(guide(_view(e0, b, m), i).sum(), x_req)
                    step = z * _clean_grad(g, max_grad_norm)
                    for _ in range(ps_steps):
                        nxt = torch.where(need.view(n, 1, 1), model.inpaint(nxt + step, cond),
                                          nxt)
                        est = predict_x0(nxt, cond, feats=feats[prev])
                        y = _per_sample(guide(_view(est, b, m), prev), b, m)
                        need = need & (y <= ps_threshold)
                        if not bool(need.any()):
                            break
                cached = est  # the next step's x0_hat: x_{i-1} denoised at its step
                x = nxt
                continue
            elif n_guide_steps:
                # Diffuser's n_step_guided_p_sample: move x_i up the objective's gradient
                # (through the denoiser's x0_hat) K times, then denoise from where it landed.
                assert guide is not None
                for _ in range(n_guide_steps):
                    x_req = x.detach().requires_grad_(True)
                    with torch.enable_grad():
                        judged = (x_req if guide_on == "xt"
                                  else predict_x0(x_req, cond, feats=feats[i]))
                        objective = guide(_view(judged, b, m), i)
                        (g,) = torch.autograd.grad(objective.sum(), x_req)
                    g = _clean_grad(g, max_grad_norm)
                    x = model.inpaint(x.detach() + z * g, cond)
                x0 = predict_x0(x, cond, feats=feats[i])
                grad = None
            else:
                x_req = x.detach().requires_grad_(True)
                with torch.enable_grad():
                    x0 = predict_x0(x_req, cond, feats=feats[i])
                    assert guide is not None
                    view = x0.view(b, m, cfg.transition_dim, cfg.horizon).transpose(2, 3)
                    objective = guide(view, i)
                    (grad,) = torch.autograd.grad(objective.sum(), x_req)
                x0 = x0.detach()
            if callback is not None:
                callback(i, x, x0)
            if j == 0:
                break  # Algorithm 2 returns the last x0_hat; the t = 0 posterior mean is x0_hat.
            x = coef1[j] * x0 + coef2[j] * x
            x.add_(_randn(shape, generator, device, b), alpha=std[j])
            if grad is not None:
                x.add_(_clean_grad(grad, max_grad_norm), alpha=z)
            x = model.inpaint(x, cond)
        out = x0.view(b, m, cfg.transition_dim, cfg.horizon).transpose(2, 3)
        if not normalized:
            out = model.unnormalize(out)
    # Cloned outside inference mode: callers (the critic) may feed it to autograd, which
    # refuses inference tensors.
    return out.contiguous() if guided else out.clone(memory_format=torch.contiguous_format)


def _randn(shape: tuple[int, int, int], generator: Noise, device: torch.device,
           b: int) -> Tensor:
    """Standard normal noise of ``shape`` (B*M rows, start-major) from ``generator``."""
    if generator is None or isinstance(generator, torch.Generator):
        return torch.randn(shape, generator=generator, device=device)
    if len(generator) != b:
        raise ValueError(f"one generator per start: got {len(generator)} for {b} starts")
    rows = (shape[0] // b, *shape[1:])
    return torch.cat([torch.randn(rows, generator=g, device=device) for g in generator])


def sample_iid(
    model: OptionDiffusion,
    start_obs: Tensor,
    m: int = 1,
    *,
    generator: Noise = None,
    normalized: bool = False,
) -> Tensor:
    """M independent options per start (B, obs_dim) -> (B, M, H, D)."""
    return sample(model, start_obs, m, generator=generator, normalized=normalized)


def sample_diverse(
    model: OptionDiffusion,
    start_obs: Tensor,
    m: int = 4,
    *,
    zeta: float | Sequence[float] = DEFAULT_ZETA,
    eps: float = DEFAULT_EPS,
    off_last: int = DEFAULT_OFF_LAST,
    relative: bool = True,
    max_grad_norm: float | None = None,
    generator: Noise = None,
    normalized: bool = False,
) -> Tensor:
    """Diversity-guided batch sampling (Algorithm 2): M options per start -> (B, M, H, D)."""
    return sample(
        model, start_obs, m,
        guide=diversity_guide(model, eps=eps, relative=relative),
        zeta=zeta, off_last=off_last, max_grad_norm=max_grad_norm,
        generator=generator, normalized=normalized,
    )
