"""Go2-sized leg geometry and a kinematic trot gait for the quadruped env.

The legs are visual-kinematic: the base is driven by body-frame velocity commands (the Go2's
high-level interface), and the twelve leg joints are *set* every control step from a trot
pattern whose phase advances with the commanded speed. Diagonal pairs (FL+RR, FR+RL) are in
phase; each foot sweeps backwards in stance at the speed of its hip (so it roughly stays put
on the floor) and swings forwards with a lift. At zero command the activity goes to zero, the
sweep and lift vanish and every foot returns to the neutral stance: the legs are still.

Pure numpy, no MuJoCo: the scene builder and the env import the constants from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Unitree Go2 dimensions (metres), rounded from the public model.
TRUNK_HALF = (0.19, 0.047, 0.057)
HIP_X = 0.1934  # hip joint, forward of the trunk centre
HIP_Y = 0.0465  # hip joint, lateral
THIGH_OFFSET = 0.0955  # thigh joint, lateral from the hip joint
L_THIGH = 0.213
L_CALF = 0.213
FOOT_RADIUS = 0.022
STAND_DEPTH = 0.28  # vertical distance thigh joint -> foot centre in the neutral stance
BASE_Z = STAND_DEPTH + FOOT_RADIUS  # the trunk's (fixed) height, so stance feet touch the floor

LEG_NAMES = ("FL", "FR", "RL", "RR")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEG_NAMES for j in ("hip", "thigh", "calf"))
_SX = np.array([1.0, 1.0, -1.0, -1.0])
_SY = np.array([1.0, -1.0, 1.0, -1.0])
# Trot: the diagonal pairs FL+RR and FR+RL are half a cycle apart.
PHASE_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])
# Neutral foot positions in the body frame (under the thigh joints).
FOOT_X = _SX * HIP_X
FOOT_Y = _SY * (HIP_Y + THIGH_OFFSET)


@dataclass(frozen=True)
class TrotParams:
    """Gait shape. Frequencies in Hz, lengths in metres, speeds in m/s."""

    f_min: float = 1.8  # stepping frequency when barely moving
    f_max: float = 2.8  # at ``v_ref`` and above
    v_ref: float = 1.0
    lift: float = 0.07  # swing foot height
    v_active: float = 0.08  # hip speed at which the gait is fully active
    max_step_x: float = 0.13  # half stride limits (keep the IK inside the leg's reach)
    max_step_y: float = 0.07

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def _hip_velocities(cmd: np.ndarray) -> np.ndarray:
    """Body-frame horizontal velocity (4, 2) of each neutral foot point for cmd (vx, vy, wz)."""
    vx, vy, wz = float(cmd[0]), float(cmd[1]), float(cmd[2])
    return np.stack([vx - wz * FOOT_Y, vy + wz * FOOT_X], axis=1)


def _activity_and_frequency(v_hip: np.ndarray, p: TrotParams) -> tuple[float, float]:
    speed = float(np.max(np.hypot(v_hip[:, 0], v_hip[:, 1])))
    activity = min(speed / p.v_active, 1.0)
    freq = p.f_min + (p.f_max - p.f_min) * min(speed / p.v_ref, 1.0)
    return activity, freq


def phase_rate(cmd: np.ndarray, p: TrotParams) -> float:
    """Gait cycles per second for a body-frame command: zero when standing."""
    activity, freq = _activity_and_frequency(_hip_velocities(cmd), p)
    return activity * freq


def phase_rate_scalar(vx: float, vy: float, wz: float, p: TrotParams) -> float:
    """``phase_rate`` without numpy (it runs every physics substep)."""
    speed = 0.0
    for fx, fy in zip(FOOT_X, FOOT_Y, strict=True):
        speed = max(speed, math.hypot(vx - wz * fy, vy + wz * fx))
    activity = min(speed / p.v_active, 1.0)
    return activity * (p.f_min + (p.f_max - p.f_min) * min(speed / p.v_ref, 1.0))


def foot_offsets(phase: float, cmd: np.ndarray, p: TrotParams) -> np.ndarray:
    """Foot targets (4, 3) relative to the neutral stance: (dx, dy) in the body frame, lift z."""
    v_hip = _hip_velocities(cmd)
    activity, freq = _activity_and_frequency(v_hip, p)
    t_stance = 0.5 / freq  # duty factor 0.5
    sweep = v_hip * t_stance
    sweep[:, 0] = np.clip(sweep[:, 0], -2 * p.max_step_x, 2 * p.max_step_x)
    sweep[:, 1] = np.clip(sweep[:, 1], -2 * p.max_step_y, 2 * p.max_step_y)
    psi = (phase + PHASE_OFFSETS) % 1.0
    stance = psi < 0.5
    s = np.where(stance, psi / 0.5, (psi - 0.5) / 0.5)
    # Stance: the foot moves from +sweep/2 to -sweep/2 (backwards under the moving body);
    # swing: back to the front along a smooth (cosine) profile, lifted by a half sine.
    frac = np.where(stance, 0.5 - s, -0.5 + 0.5 * (1.0 - np.cos(np.pi * s)))
    out = np.empty((4, 3))
    out[:, :2] = sweep * frac[:, None]
    out[:, 2] = np.where(stance, 0.0, p.lift * activity * np.sin(np.pi * s))
    return out


def leg_ik(offsets: np.ndarray) -> np.ndarray:
    """Joint angles (12,) [hip, thigh, calf] x (FL, FR, RL, RR) placing the feet at ``offsets``.

    Go2 conventions: the hip (abduction) turns about x, +angle moves the foot to +y; thigh and
    calf turn about y, the knee points backwards (calf angle negative).
    """
    dx, dy, lift = offsets[:, 0], offsets[:, 1], offsets[:, 2]
    depth = STAND_DEPTH - lift
    hip = np.arctan2(dy, depth)
    pz = -np.hypot(depth, dy)  # leg length in the (rotated) sagittal plane
    px = dx
    r = np.minimum(np.hypot(px, pz), L_THIGH + L_CALF - 1e-3)
    cos_knee = (r**2 - L_THIGH**2 - L_CALF**2) / (2 * L_THIGH * L_CALF)
    calf = -np.arccos(np.clip(cos_knee, -1.0, 1.0))
    knee_angle = np.arctan2(L_CALF * np.sin(calf), L_THIGH + L_CALF * np.cos(calf))
    thigh = np.arctan2(-px, -pz) - knee_angle
    return np.stack([hip, thigh, calf], axis=1).reshape(12)


def joint_angles(phase: float, cmd: np.ndarray, p: TrotParams) -> np.ndarray:
    """The twelve leg joint angles at gait ``phase`` (cycles) for body-frame command ``cmd``."""
    return leg_ik(foot_offsets(phase, np.asarray(cmd, dtype=np.float64), p))


NEUTRAL_ANGLES = leg_ik(np.zeros((4, 3)))
