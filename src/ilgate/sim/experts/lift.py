"""Scripted expert for Lift: grasp the cube and raise it (phases acquire → grasp → transport).

The cube is square in plan, so any grip yaw ψ_cube + k·π/2 closes on a pair of faces: the
styles below use that symmetry to disagree about the grasp from the same state.
"""

from __future__ import annotations

import numpy as np

from ilgate.sim.experts.common import CLOSED, OPEN, Servo, Style, YawTracker, body_yaw

HOVER = 0.06  # m above the cube centre before the vertical descent
GRASP_DZ = 0.0  # m, grip site relative to the cube centre when closing
CLOSE_STEPS = 6  # steps for the fingers to close on a 4 cm cube
LIFT = 0.10  # m the cube is raised (success needs 0.04)

STYLES = {
    # Straight over the cube, nearest face pair, fast (beyond the projection's step limit).
    "direct": Style(speed=0.9, turn=0.8, pause=0, path="direct", placement=0),
    # Swings in from the side via a waypoint and grasps the other face pair (90° away).
    "lateral": Style(speed=0.5, turn=0.45, pause=1, path="lateral", placement=1),
    # Slow, hovers higher and stops before closing and before lifting.
    "cautious": Style(speed=0.35, turn=0.35, pause=6, path="high", placement=0),
}


class LiftExpert:
    def __init__(self, style: Style, rng_seed: int):
        self.style = style
        self.rng = np.random.default_rng(rng_seed)

    def reset(self, env) -> None:
        self.servo = Servo()
        self.yaw = YawTracker(env)
        self.phase, self.stage, self.k = "acquire", 0, 0
        self.speed = self.style.speed * float(self.rng.uniform(0.9, 1.1))
        self.pause = self.style.pause + int(self.rng.integers(0, 3)) if self.style.pause else 0
        self.hover = HOVER + (0.05 if self.style.path == "high" else 0.0)
        self.side = float(self.rng.choice([-1.0, 1.0]))  # which side the lateral path swings to
        self.grasp_yaw = None
        self.via = None
        self.lift_to = None

    def _goto(self, env, target, yaw, gripper, speed=None):
        return self.servo(env, self.yaw.yaw, target, yaw, gripper, speed or self.speed, self.style.turn)

    def _set(self, phase: str) -> None:
        self.phase, self.stage, self.k = phase, 0, 0

    def act(self, env) -> tuple[np.ndarray, str]:
        self.yaw.update(env)
        self.k += 1
        return getattr(self, f"_{self.phase}")(env), self.phase

    def _acquire(self, env):
        cube = env.object_pos()
        if self.grasp_yaw is None:
            faces = [body_yaw(env.object_rot()) + k * np.pi / 2 for k in range(4)]
            self.grasp_yaw = YawTracker.choose(env, self.yaw.yaw, faces, rank=self.style.placement)
            if self.style.path == "lateral":
                self.via = cube + np.array([0.0, 0.10 * self.side, self.hover])
        if self.via is not None and np.linalg.norm(self.via - env.eef_pos()) < 0.02:
            self.via = None
        if self.via is not None:
            return self._goto(env, self.via, self.grasp_yaw, OPEN)
        hover = cube + np.array([0.0, 0.0, self.hover])
        if np.linalg.norm(hover - env.eef_pos()) < 0.012 and abs(self.grasp_yaw - self.yaw.yaw) < 0.08:
            self._set("grasp")
        return self._goto(env, hover, self.grasp_yaw, OPEN)

    def _grasp(self, env):
        target = env.object_pos() + np.array([0.0, 0.0, GRASP_DZ])
        if self.stage == 0:  # descend open
            if np.linalg.norm(target - env.eef_pos()) < 0.006 or self.k > 60:
                self.stage, self.k = 1, 0
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=min(self.speed, 0.6))
        if self.stage == 1:  # settle before closing
            if self.k > self.pause:
                self.stage, self.k = 2, 0
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=0.3)
        if self.k >= CLOSE_STEPS + self.pause:  # closed (and, for some, a pause before lifting)
            self._set("transport")
        return self._goto(env, target, self.grasp_yaw, CLOSED, speed=0.3)

    def _transport(self, env):
        if self.lift_to is None:
            self.lift_to = env.eef_pos() + np.array([0.0, 0.0, LIFT])
        return self._goto(env, self.lift_to, self.grasp_yaw, CLOSED)
