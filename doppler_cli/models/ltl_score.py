"""A differentiable LTL satisfaction score of a trajectory: the guide of the LTLDoG-S baseline.

Quantitative (robustness) semantics of a :class:`~doppler_cli.ltl.Formula` over the signed
margins of a trajectory's positions to each proposition's region (positive inside, as
:meth:`~doppler_cli.envs.regions.Region.signed_margin`; a margin of 0, on the boundary, is
inside like the labeler's ``contains``), with max / min smoothed by log-sum-exp at a
temperature ``tau``::

    smax(x_1..x_n) = tau * log sum_k exp(x_k / tau)        smin(x) = -smax(-x)

    rho_t(p)      = margin_p(x_t)                rho_t(~a)    = -rho_t(a)
    rho_t(a & b)  = smin(rho_t(a), rho_t(b))     rho_t(a | b) = smax(rho_t(a), rho_t(b))
    rho_t(X a)    = rho_{t+1}(a)
    rho_t(a U b)  = smax(rho_t(b), smin(rho_t(a), rho_{t+1}(a U b)))
    rho_t(F a)    = smax(rho_t(a), rho_{t+1}(F a))
    rho_t(G a)    = smin(rho_t(a), rho_{t+1}(G a))

computed for every subformula as a time series t = 0..T by backward dynamic programming, so a
temporal subformula is judged from the step its parent reaches it (``~p0 U (p1 & (~p2 U p3))``
judges ``~p2 U p3`` from each step where ``p1`` could hold, not from step 0 as LTLDoG's
reference evaluator does). Position T is the empty remainder of the finite trace, with the
project's LTLf conventions (:func:`doppler_cli.ltl.end_value`): propositions and pending
``U``/``F``/``X`` are false there, ``G`` is true, and ``~`` / ``&`` / ``|`` are classical;
``X a`` at the last step is false (LTLf's strong next: no step follows), and an Until
still pending at the end fails. ``true`` / ``false`` (and those end values) are +-``BIG``, a
finite stand-in for infinity that keeps log-sum-exp and its gradient finite.

As ``tau -> 0`` the score is the classical robustness, whose sign is the exact verdict of
:func:`doppler_cli.ltl.verdict` (progression, then ``final=True``) wherever no margin is 0.
Log-sum-exp is an upper bound of max within ``tau log n``, so the sign is exact at a positive
temperature as long as every margin is clear of 0 by more than that (tests/models).

F and G are the associative log-sum-exp over the remaining steps (one ``logcumsumexp``);
Until needs the step-by-step recursion, run in numpy with its adjoint as the backward pass
(:class:`_SoftUntil`: one autograd node instead of T steps of small torch ops). Formulas of
one *shape* (the same syntax tree with propositions renamed, e.g. every
``~a U (b & (~c U d))``) are evaluated together in one batch, each row reading its own
propositions' margins: a task set has few shapes and many formulas.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from doppler_cli.envs.regions import RegionSpec
from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula
from doppler_cli.ltl.syntax import (
    ALWAYS,
    AND,
    EVENTUALLY,
    FALSE_OP,
    NEXT,
    NOT,
    OR,
    PROP,
    TRUE_OP,
    UNTIL,
)

__all__ = [
    "BIG",
    "DEFAULT_TEMPERATURE",
    "LTLScore",
    "region_margins",
    "shape_of",
    "smooth_series",
]

BIG = 1e4
# In units of the region size (margins are divided by each region's half-width / radius): a
# tenth of a region. Smooth enough that a trajectory outside every region still gets a useful
# gradient, sharp enough that the score's sign is the verdict on a clear trajectory.
DEFAULT_TEMPERATURE = 0.1


def _smax(xs: Sequence[Tensor], tau: float) -> Tensor:
    return torch.logsumexp(torch.stack(list(xs), dim=0) / tau, dim=0) * tau


def _end(like: Tensor, value: float) -> Tensor:
    return torch.full_like(like[:, :1], value)


class _SoftUntil(torch.autograd.Function):
    """``u_t = smax(b_t, smin(a_t, u_{t+1}))``, ``u_T = -BIG``: a (N, T), b (N, T) -> (N, T+1).

    The recursion is sequential in t; as T small torch ops per step (plus as many autograd
    nodes) its per-op overhead would be most of an LTLDoG-S decision, which evaluates the
    score many times. Here the loop runs in float64 numpy, whose per-op cost is far smaller,
    and the backward pass is the adjoint recursion, with the local derivatives taken in
    closed form after the loop::

        m_t = smin(a_t, u_{t+1}):  dm_t/da_t = exp((m_t - a_t) / tau),  dm_t/du_{t+1} = 1 - that
        u_t = smax(b_t, m_t):      du_t/db_t = exp((b_t - u_t) / tau),  du_t/dm_t     = 1 - that
    """

    @staticmethod
    def forward(ctx: Any, a: Tensor, b: Tensor, tau: float) -> Tensor:
        an = a.detach().cpu().double().numpy() / tau  # scaled by 1/tau once
        bn = b.detach().cpu().double().numpy() / tau
        n, t_len = an.shape
        u = np.empty((n, t_len + 1))
        m = np.empty((n, t_len))
        col = np.full(n, -BIG / tau)
        u[:, t_len] = col
        neg_a = -an
        for t in range(t_len - 1, -1, -1):
            mt = -np.logaddexp(neg_a[:, t], -col)
            col = np.logaddexp(bn[:, t], mt)
            m[:, t] = mt
            u[:, t] = col
        da = np.exp(m - an)            # dm_t / da_t
        db = np.exp(bn - u[:, :-1])    # du_t / db_t
        ctx.save_for_backward(torch.from_numpy(da), torch.from_numpy(db))
        ctx.meta = (a.dtype, a.device)
        return torch.from_numpy(u * tau).to(dtype=a.dtype, device=a.device)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, Tensor, None]:
        da_t, db_t = ctx.saved_tensors
        da, db = da_t.numpy(), db_t.numpy()
        g = grad.detach().cpu().double().numpy()
        n, t_len = da.shape
        carry_rate = (1.0 - db) * (1.0 - da)  # du_t / du_{t+1}
        total = np.empty((n, t_len))
        carry = np.zeros(n)
        for t in range(t_len):  # adjoint of u_t: its own gradient plus what u_{t-1} passes on
            gt = g[:, t] + carry
            total[:, t] = gt
            carry = gt * carry_rate[:, t]
        dtype, device = ctx.meta
        grad_b = torch.from_numpy(total * db).to(dtype=dtype, device=device)
        grad_a = torch.from_numpy(total * (1.0 - db) * da).to(dtype=dtype, device=device)
        return grad_a, grad_b, None


def region_margins(xy: Tensor, spec: RegionSpec, propositions: Sequence[str] | None = None,
                   *, relative: bool = True) -> Tensor:
    """Signed margins (..., P) of positions ``xy`` (..., 2) to the regions of ``propositions``
    (default: all of ``spec``'s, in order): positive inside, 0 on the boundary, the same values
    as :meth:`RegionSpec.margins`. ``relative`` divides each by its region's size (box: the
    smaller half-width; circle: the radius), so margins are comparable across envs."""
    by_name = {r.name: r for r in spec.regions}
    names = list(spec.propositions if propositions is None else propositions)
    out = []
    for name in names:
        r = by_name.get(name)
        if r is None:
            raise InputError(f"proposition '{name}' has no region (the env's regions are "
                             f"{', '.join(spec.propositions)})")
        c = xy.new_tensor(r.center)
        d = xy - c
        if r.kind == "box":
            assert r.half is not None
            h = xy.new_tensor(r.half)
            m = torch.min(h - d.abs(), dim=-1).values
            size = min(r.half)
        else:
            assert r.radius is not None
            # sqrt with a floor: the gradient of a norm at the centre would be NaN
            m = r.radius - torch.sqrt((d * d).sum(-1).clamp_min(1e-12))
            size = r.radius
        out.append(m / size if relative else m)
    return torch.stack(out, dim=-1)


def shape_of(formula: Formula) -> tuple[str, tuple[str, ...]]:
    """The formula's shape (its syntax with propositions replaced by slots ``#0, #1, ...`` in
    order of first occurrence) and the propositions of the slots."""
    slots: dict[str, int] = {}

    def rec(f: Formula) -> str:
        if f.op is PROP:
            assert f.name is not None
            k = slots.setdefault(f.name, len(slots))
            return f"#{k}"
        if not f.args:
            return f.op
        return f"{f.op}(" + ",".join(rec(a) for a in f.args) + ")"

    key = rec(formula)
    return key, tuple(slots)


def smooth_series(formula: Formula, leaves: Tensor, tau: float = DEFAULT_TEMPERATURE
                  ) -> dict[Formula, Tensor]:
    """Every subformula's smooth value at t = 0..T (N, T+1), the last column the end of trace.

    ``leaves`` (N, T, S): the margins of the formula's propositions, in the slot order of
    :func:`shape_of` (``leaves[..., k]`` is the k-th distinct proposition). One formula stands
    for all rows (rows may be other formulas of the same shape).
    """
    if tau <= 0:
        raise ValueError(f"temperature must be > 0, got {tau}")
    _, props = shape_of(formula)
    if leaves.ndim != 3 or leaves.shape[2] != len(props):
        raise ValueError(f"leaves must be (N, T, {len(props)}), got {tuple(leaves.shape)}")
    slot = {p: k for k, p in enumerate(props)}
    n, t_len = leaves.shape[0], leaves.shape[1]
    memo: dict[Formula, Tensor] = {}
    proto = leaves.new_zeros(n, t_len + 1)

    def rec(f: Formula) -> Tensor:
        got = memo.get(f)
        if got is not None:
            return got
        op = f.op
        if op is TRUE_OP:
            v = torch.full_like(proto, BIG)
        elif op is FALSE_OP:
            v = torch.full_like(proto, -BIG)
        elif op is PROP:
            assert f.name is not None
            v = torch.cat([leaves[:, :, slot[f.name]], _end(proto, -BIG)], dim=1)
        elif op is NOT:
            v = -rec(f.args[0])
        elif op is AND:
            v = -_smax([-rec(a) for a in f.args], tau)
        elif op is OR:
            v = _smax([rec(a) for a in f.args], tau)
        elif op is NEXT:
            # Strong next (LTLf): no step follows the last one, so X is false there and at T.
            a = rec(f.args[0])
            v = torch.cat([a[:, 1:-1], torch.full_like(a[:, -2:], -BIG)], dim=1)
        elif op is EVENTUALLY:
            a = rec(f.args[0])
            x = torch.cat([a[:, :-1], _end(proto, -BIG)], dim=1) / tau
            v = torch.logcumsumexp(x.flip(1), dim=1).flip(1) * tau
        elif op is ALWAYS:
            a = rec(f.args[0])
            x = torch.cat([-a[:, :-1], _end(proto, -BIG)], dim=1) / tau
            v = -torch.logcumsumexp(x.flip(1), dim=1).flip(1) * tau
        elif op is UNTIL:
            a, b = rec(f.args[0]), rec(f.args[1])
            v = _SoftUntil.apply(a[:, :-1], b[:, :-1], tau)
        else:  # pragma: no cover - every operator of ltl.syntax is handled above
            raise ValueError(f"unknown operator {op!r}")
        memo[f] = v
        return v

    rec(formula)
    return memo


@dataclass
class LTLScore:
    """The smooth satisfaction score of trajectories' positions for their formulas.

    ``score(formulas, xy)``: ``xy`` (N, T, 2) positions of the trace steps (the states reached,
    in order), one formula per row -> (N,) smooth robustness at t = 0 (> 0: satisfied).
    Rows are grouped by formula shape, one evaluation per shape.
    """

    spec: RegionSpec
    temperature: float = DEFAULT_TEMPERATURE
    relative: bool = True

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise InputError(f"LTL score temperature must be > 0, got {self.temperature}")
        self._props = list(self.spec.propositions)
        self._index = {p: j for j, p in enumerate(self._props)}

    def margins(self, xy: Tensor) -> Tensor:
        """(N, T, 2) -> (N, T, P) margins to every region of the spec."""
        return region_margins(xy, self.spec, relative=self.relative)

    def score(self, formulas: Sequence[Formula], xy: Tensor) -> Tensor:
        if xy.ndim != 3 or xy.shape[-1] != 2 or xy.shape[0] != len(formulas):
            raise ValueError(f"xy must be ({len(formulas)}, T, 2), got {tuple(xy.shape)}")
        marg = self.margins(xy)
        groups: dict[str, tuple[Formula, list[int], list[tuple[str, ...]]]] = {}
        for row, f in enumerate(formulas):
            key, props = shape_of(f)
            for p in props:
                if p not in self._index:
                    raise InputError(f"proposition '{p}' of '{f}' has no region (the env's "
                                     f"regions are {', '.join(self._props)})")
            g = groups.setdefault(key, (f, [], []))
            g[1].append(row)
            g[2].append(props)
        out = xy.new_zeros(len(formulas))
        for proto, rows, props in groups.values():
            idx = torch.as_tensor(rows, dtype=torch.long, device=xy.device)
            sub = marg[idx]  # (n, T, P)
            if props[0]:
                cols = torch.as_tensor([[self._index[p] for p in ps] for ps in props],
                                       dtype=torch.long, device=xy.device)  # (n, S)
                leaves = torch.gather(sub, 2, cols[:, None, :].expand(-1, sub.shape[1], -1))
            else:
                leaves = sub[:, :, :0]
            value = smooth_series(proto, leaves, self.temperature)[proto][:, 0]
            out = out.index_put((idx,), value)
        return out

    __call__ = score
