"""A scripted option proposer behind the method interface (no trained model), so the
planner's bookkeeping can be checked exactly. Imported by the planner tests."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from doppler_cli.ltl import Formula
from doppler_cli.planning.methods import Decision, Method, Models


class LineMethod(Method):
    """Plans a straight line from the state toward ``target`` at ``speed`` per step (maze2d
    obs [x, y, vx, vy], actions 0). Records the batch size of every decision."""

    name = "line"
    requires = ()

    def __init__(self, target: Sequence[float], speed: float = 0.03, horizon: int = 8) -> None:
        self.target = np.asarray(target, dtype=np.float64)
        self.speed = speed
        self.h = horizon
        self.calls: list[int] = []

    def horizon(self, models: Models) -> int:
        return self.h

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: torch.Generator) -> Decision:
        self.calls.append(len(states))
        plans = np.zeros((len(states), self.h, 6))
        for b, s in enumerate(states):
            d = self.target - s[:2]
            dist = float(np.linalg.norm(d))
            unit = d / dist if dist > 0 else np.zeros(2)
            for t in range(self.h):
                plans[b, t, 2:4] = s[:2] + unit * min(t * self.speed, dist)
                plans[b, t, 4:6] = unit * self.speed / 0.01 if t * self.speed < dist else 0.0
        return Decision(plans=plans, scores=np.zeros(len(states)))


class FanMethod(LineMethod):
    """M candidates per state, a line toward each of ``targets``, with the fixed critic
    ``values``; returns the highest-valued one as an option method does (Algorithm 1)."""

    name = "fan"

    def __init__(self, targets: Sequence[Sequence[float]], values: Sequence[float],
                 speed: float = 0.03, horizon: int = 8) -> None:
        super().__init__(targets[0], speed, horizon)
        self.targets = [np.asarray(t, dtype=np.float64) for t in targets]
        self.values = np.asarray(values, dtype=np.float64)

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: torch.Generator) -> Decision:
        fans = []
        for target in self.targets:
            self.target = target
            fans.append(super().decide(models, states, formulas, settings, generator).plans)
        candidates = np.stack(fans, axis=1)
        values = np.tile(self.values, (len(states), 1))
        best = int(np.argmax(self.values))
        return Decision(plans=candidates[:, best], scores=values[:, best],
                        candidates=candidates, values=values)
