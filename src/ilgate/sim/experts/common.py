"""Pieces every scripted expert uses: a damped Cartesian servo, yaw bookkeeping, styles.

Units: the servo returns normalised OSC_POSE actions (±1 = ±0.05 m, ±0.5 rad). The controller
adds each delta to the *current* pose, so an action behaves like a velocity command (measured
here: a = 0.5 moves the eef ≈ 0.11 m/s); a purely proportional law overshoots, hence the
damping on the measured eef velocity. Frames: the fingers close along the *grip site's* x axis
(the hand body's y axis, as FACTS.md puts it: the two frames differ by 90° in yaw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Q7_SAFE = 2.55  # rad; Panda joint 7 stops at ±2.8973, plans keep q7 within ±Q7_SAFE
MAX_TURN = np.pi + 0.3  # rad, the largest wrist turn a plan may ask for
OPEN, CLOSED = -1.0, 1.0


@dataclass(frozen=True)
class Style:
    """How an operator moves. Two styles with different `placement`/`path` act differently
    from the same state; `speed`/`settle` change timing only.

    Every decision a style makes reads the state a policy observes too (positions, the eef and
    finger velocities, the gripper opening): no step counters, no per-episode random draws. A
    "pause" is a wait until the hand is still (`settle`), which a policy sees as a velocity.
    """

    speed: float  # max |a| of the position part the operator proposes (normalised units)
    turn: float  # max |a| of the rotation part
    settle: float  # m/s: the eef speed below which the operator closes / inserts (lower = waits longer)
    path: str  # "direct" | "lateral" (side via-point) | "high" (lift first, then cross)
    placement: int  # 0: the valid yaw needing least wrist turn; 1: the next one (90° away)


FINGERS_STILL = 0.01  # m/s: both fingers slower than this = the gripper has finished moving


def fingers_still(env) -> bool:
    """The gripper has stopped opening or closing (observable: observation.state's gripper_qvel)."""
    return bool(np.max(np.abs(env.gripper_vel())) < FINGERS_STILL)


def still(env, settle: float) -> bool:
    """The hand has come to rest: eef speed below ``settle`` m/s (observable: eef_vel)."""
    return float(np.linalg.norm(env.eef_vel())) < settle


def wrap(angle: float) -> float:
    """Angle in (-pi, pi]."""
    return float(np.arctan2(np.sin(angle), np.cos(angle)))


def grip_yaw(rot: np.ndarray) -> float:
    """Yaw of the finger-closing axis: the grip site's x axis projected on the table."""
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def body_yaw(rot: np.ndarray) -> float:
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def down_rot(yaw: float) -> np.ndarray:
    """Grip-site orientation pointing straight down with the closing axis at `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.diag([1.0, -1.0, -1.0])


def rot_log(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of rotation matrix `r` (angle < pi assumed: callers limit the step)."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(angle))
    return axis * angle


def _limit(v: np.ndarray, vmax: float) -> np.ndarray:
    """Scale `v` so that its largest component is at most vmax (keeps the direction)."""
    peak = float(np.max(np.abs(v)))
    return v * (vmax / peak) if peak > vmax else v


class YawTracker:
    """Unwrapped grip yaw and the matching wrist angle, so turns never cross joint 7's stop."""

    def __init__(self, env):
        self.yaw = grip_yaw(env.eef_rot())

    def update(self, env) -> float:
        self.yaw += wrap(grip_yaw(env.eef_rot()) - self.yaw)
        return self.yaw

    @staticmethod
    def choose(env, current: float, options: list[float], rank: int = 0) -> float:
        """Among yaw targets (any branch), the rank-th smallest wrist turn that keeps q7 safe.

        q7 moves by about minus the yaw change (measured), so the reachable yaw is bounded;
        turns beyond MAX_TURN are refused too (seen: a 4.5 rad turn ends with the arm stalled)."""
        q7 = float(env.joint_pos()[6])
        cands = []
        for yaw in options:
            base = current + wrap(yaw - current)
            for k in (-1, 0, 1):
                target = base + 2 * np.pi * k
                if abs(q7 - (target - current)) <= Q7_SAFE and abs(target - current) <= MAX_TURN:
                    cands.append(target)
        if not cands:  # nothing fits the margin: take the turn that keeps q7 most central
            return min((current + wrap(y - current) for y in options), key=lambda t: abs(q7 - (t - current)))
        cands = sorted(set(round(c, 9) for c in cands), key=lambda t: abs(t - current))
        return cands[min(rank, len(cands) - 1)]


class Servo:
    """Damped proportional Cartesian servo to a position and a grip yaw."""

    def __init__(self, kp: float = 14.0, kd: float = 2.2, kr: float = 2.0):
        self.kp, self.kd, self.kr = kp, kd, kr  # kp: 1/m, kd: 1/(m/s), kr: 1/rad

    def __call__(self, env, yaw_now: float, target: np.ndarray, yaw: float, gripper: float,
                 speed: float, turn: float) -> np.ndarray:
        pos_err = np.asarray(target, dtype=np.float64) - env.eef_pos()  # (3,) m
        a_pos = self.kp * pos_err - self.kd * env.eef_vel()
        # Turn at most 0.8 rad towards the (unwrapped) target per step, so the axis-angle error
        # below stays < pi and rotates the way the yaw tracker planned.
        step_yaw = yaw_now + float(np.clip(yaw - yaw_now, -0.8, 0.8))
        rot_err = rot_log(down_rot(step_yaw) @ env.eef_rot().T)  # (3,) rad, world frame
        a_rot = self.kr * rot_err
        action = np.zeros(7)
        action[:3] = _limit(a_pos, speed)
        action[3:6] = _limit(a_rot, turn)
        action[6] = gripper
        return np.clip(action, -1.0, 1.0)

