"""The Env contract every domain implements, and the schematic description of a scene.

Gymnasium-shaped (reset/step/render) but not a ``gymnasium.Env``: the planner and the
collectors only need these methods, plus full simulator state save/restore (for datasets,
seeded starts and the kidnapped-robot perturbation). :mod:`doppler_cli.envs.gym` wraps any of
them as a registered Gymnasium environment for other people's code.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doppler_cli.envs.regions import RegionSpec


@dataclass
class Schematic:
    """What a top-down schematic view draws: scene bounds, walls/furniture, regions, extras.

    Coordinates are the env's position coordinates (the obs dims named by the region spec).
    ``walls`` are axis-aligned boxes (cx, cy, hx, hy); ``polygons`` are extra shapes such as
    PushT's goal T, as (name, (K, 2) array, RGB colour, filled).
    ``x_down`` draws the first coordinate downwards (D4RL mazes use row = x); ``y_down``
    draws the second coordinate downwards (PushT's pymunk/pygame coordinates).
    """

    bounds: tuple[float, float, float, float]
    walls: list[tuple[float, float, float, float]]
    regions: RegionSpec
    polygons: list[tuple[str, np.ndarray, tuple[int, int, int], bool]] = field(default_factory=list)
    x_down: bool = False
    y_down: bool = False


class Env(ABC):
    """A domain. Subclasses set the class attributes and implement the abstract methods."""

    env_id: str
    obs_dim: int
    act_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    max_episode_steps: int
    region_spec: RegionSpec
    # The step limit `plan` uses when neither --max-steps nor --max-options is given: the
    # planner's choice (the paper states none), sized to the domain's tasks. ``step_budget``
    # (steps, the same for every method whatever its option length) where the env declares
    # one, else ``option_budget`` options of the method's replanning interval. 50 options of
    # k steps outlast Maze2d's episodes; a domain with longer routes declares more.
    option_budget: int = 50
    step_budget: int | None = None

    @abstractmethod
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode. ``options`` may hold ``sim_state`` or ``position`` to start from."""

    @abstractmethod
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one action: (obs, reward, terminated, truncated, info)."""

    @abstractmethod
    def render(self, *, roles: Mapping[str, str] | None = None) -> np.ndarray:
        """An off-screen RGB frame (H, W, 3) uint8 of the current state.

        ``roles`` (``{proposition: role}``, as ``schematic.draw_schematic`` takes them): the
        regions take the colours draw_schematic gives them for the same roles
        (``schematic.region_colors``; a proposition not named is "neutral", an unknown role
        raises ``InputError``), so a video's camera half and schematic half agree. ``None``:
        regions coloured by index (``REGION_PALETTE``), as before. Rendering never changes
        the simulation state, and a frame's roles do not carry over to the next frame."""

    @abstractmethod
    def get_sim_state(self) -> np.ndarray:
        """Everything needed to put the simulator back to this step (float64 vector)."""

    @abstractmethod
    def set_sim_state(self, state: np.ndarray) -> np.ndarray:
        """Restore a state saved by get_sim_state; returns the obs there."""

    @abstractmethod
    def track(self, obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Tracking controller: the action that moves from ``obs`` toward the planned ``target``
        obs (the plan's next step). Used to execute diffusion options in closed loop."""

    @abstractmethod
    def sample_free_position(self, rng: np.random.Generator) -> np.ndarray:
        """A random collision-free position (for starts and perturbations)."""

    @abstractmethod
    def teleport(self, position: np.ndarray) -> np.ndarray:
        """Carry the robot (PushT: the block) to ``position`` at rest; returns the new obs.

        A position the robot cannot occupy (outside the scene, overlapping a wall or
        furniture) raises ``ValueError`` and leaves the env as it was, or is moved to the
        nearest free spot (PushT's block): ``rollout --perturb`` draws again on the error.
        A pose accepted inside a wall would let the robot leave its room."""

    @abstractmethod
    def schematic(self) -> Schematic:
        """The scene for top-down drawings."""

    @abstractmethod
    def spec(self) -> dict[str, Any]:
        """JSON-serializable description (id, physics constants, layout) stored in artifacts."""

    def label(self, obs: np.ndarray) -> np.ndarray:
        """Truth assignments (T, P) uint8 of observations."""
        return self.region_spec.label(obs)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release renderers and simulator resources."""


class Collector(ABC):
    """A scripted non-expert data source for one env."""

    name: str

    @abstractmethod
    def episode(self, env: Env, rng: np.random.Generator, max_steps: int) -> dict[str, np.ndarray]:
        """Run one episode of at most ``max_steps`` steps: arrays ``obs``
        (T, obs_dim) float32, ``action`` (T, act_dim) float32, ``sim_state`` (T, S) float64,
        where obs[t] and sim_state[t] are BEFORE action[t] is applied. A collector may chain
        episodes (start where the last one ended, as D4RL's continuous maze2d stream does);
        the first episode on an env starts from a reset."""

    @abstractmethod
    def settings(self) -> dict[str, Any]:
        """The collector's settings, stored in the dataset's attrs."""
