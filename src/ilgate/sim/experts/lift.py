"""Scripted expert for Lift: grasp the cube and raise it (phases acquire → grasp → transport).

The cube is square in plan, so any grip yaw ψ_cube + k·π/2 closes on a pair of faces: the
styles below use that symmetry to disagree about the grasp from the same state.

Every transition reads the observable state (positions, eef and finger velocities, gripper
opening): a policy that sees ``observation.state`` can tell which branch the label took.
``sync(env, phase)`` puts the expert into a phase the state is in when someone else has been
driving (DAgger labels learner states, ``ilgate.dagger``).
"""

from __future__ import annotations

import numpy as np

from ilgate.sim.experts.common import CLOSED, OPEN, Servo, Style, YawTracker, body_yaw, fingers_still, still

HOVER = 0.06  # m above the cube centre before the vertical descent
GRASP_DZ = 0.0  # m, grip site relative to the cube centre when closing
AT_TARGET = 0.006  # m: the descent is done within this of the grasp point (or level with it)
CLOSED_ON_CUBE = 0.06  # m: a gripper narrower than this (from 0.08 open) has closed on the cube
LIFT = 0.10  # m the cube is raised above its resting height (success needs 0.04)

STYLES = {
    # Straight over the cube, nearest face pair, fast (beyond the projection's step limit).
    "direct": Style(speed=0.9, turn=0.8, settle=0.05, path="direct", placement=0),
    # Swings in from the side via a waypoint and grasps the other face pair (90° away).
    "lateral": Style(speed=0.5, turn=0.45, settle=0.03, path="lateral", placement=1),
    # Slow, hovers higher and waits until the hand is nearly still before closing.
    "cautious": Style(speed=0.35, turn=0.35, settle=0.01, path="high", placement=0),
}


class LiftExpert:
    def __init__(self, style: Style):
        self.style = style

    def reset(self, env) -> None:
        self.servo = Servo()
        self.yaw = YawTracker(env)
        self.phase, self.step = "acquire", 0
        self.speed = self.style.speed
        self.hover = HOVER + (0.05 if self.style.path == "high" else 0.0)
        self.rest_z = float(env.object_pos()[2])  # the table height: the same in every episode
        self.grasp_yaw = None
        self.via = None

    def _goto(self, env, target, yaw, gripper, speed=None):
        return self.servo(env, self.yaw.yaw, target, yaw, gripper, speed or self.speed, self.style.turn)

    def _set(self, phase: str, step: int = 0) -> None:
        self.phase, self.step = phase, step

    def sync(self, env, phase: str) -> None:
        """Continue from ``phase`` (the task's state-phase rule's reading of where things are)."""
        self.yaw.update(env)
        if phase == "acquire":
            self.grasp_yaw, self.via = None, None
        elif phase == "grasp" and self.grasp_yaw is None:
            self._plan_grasp(env)
            self.via = None
        self._set(phase)

    def act(self, env) -> tuple[np.ndarray, str]:
        self.yaw.update(env)
        return getattr(self, f"_{self.phase}")(env), self.phase

    def _plan_grasp(self, env) -> None:
        faces = [body_yaw(env.object_rot()) + k * np.pi / 2 for k in range(4)]
        self.grasp_yaw = YawTracker.choose(env, self.yaw.yaw, faces, rank=self.style.placement)

    def _acquire(self, env):
        cube = env.object_pos()
        if self.grasp_yaw is None:
            self._plan_grasp(env)
            if self.style.path == "lateral":  # swing out to the side the cube is not on
                side = -1.0 if cube[1] > 0 else 1.0
                self.via = cube + np.array([0.0, 0.10 * side, self.hover])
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
        if self.step == 0:  # descend open
            err = target - env.eef_pos()
            if np.linalg.norm(err) < AT_TARGET or err[2] > -AT_TARGET:
                self.step = 1
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=min(self.speed, 0.6))
        if self.step == 1:  # settle: close once the hand is still
            if still(env, self.style.settle):
                self.step = 2
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=0.3)
        if env.gripper_width() < CLOSED_ON_CUBE and fingers_still(env):  # closed on the cube
            self._set("transport")
        return self._goto(env, target, self.grasp_yaw, CLOSED, speed=0.3)

    def _transport(self, env):
        eef = env.eef_pos()
        up = np.array([eef[0], eef[1], self.rest_z + GRASP_DZ + LIFT])
        return self._goto(env, up, self.grasp_yaw if self.grasp_yaw is not None else self.yaw.yaw, CLOSED)
