"""Scripted expert for NutAssemblySquare: put the square nut over the square peg (insertion).

Phase machine: acquire → grasp → transport → pre_contact → insert → release → retreat.
Geometry it relies on (measured, see shared FACTS): the handle is the nut's +x arm, free
between 0.044 and 0.079 m from the centre; the fingers close along the grip site's x axis;
the peg is 0.032 m square and the hole 0.0455 m square, so the nut must arrive at yaw ≈ 0
(mod π/2) within a few mm. The peg's body name and top height come from the task
(``ilgate.sim.tasks.square.SquareGeometry``). A handle pointing +x at the peg
would put the hand out of reach, so that placement is never chosen.

Every transition reads the observable state (positions, the eef and finger velocities, the
gripper opening); nothing counts steps and nothing is drawn per episode, so a policy that sees
``observation.state`` can tell which branch a label took. Plans made at a phase's start (the
grasp yaw, the placement yaw, a via point) are functions of the state at that moment.
``sync(env, phase)`` puts the expert into the phase the state is in when someone else has been
driving (DAgger labels learner states, ``ilgate.dagger``).
"""

from __future__ import annotations

import numpy as np

from ilgate.sim.experts.common import (
    CLOSED,
    OPEN,
    Servo,
    Style,
    YawTracker,
    body_yaw,
    fingers_still,
    still,
    wrap,
)

CARRY_Z = 1.02  # m, nut-centre height while carrying: its bottom (−0.01) clears the peg top
HOVER = 0.07  # m above the grasp point before descending
GRASP_DZ = 0.004  # m, grip site above the nut centre when closing
MIN_WIDTH = 0.01  # m; a closed width below this means the fingers missed the handle
CLOSED_ON_HANDLE = 0.06  # m: a gripper narrower than this (from 0.08 open) has closed
OPENED = 0.06  # m: wider than this after closing on the handle = released
GRIP_AT = (0.06, 0.063, 0.057)  # m along the handle: first grasp, then each regrasp in turn
AT_TARGET = 0.005  # m: the descent is done within this of the grasp point (or level with it)
STUCK_V = 0.004  # m/s: vertical eef speed below which an insertion push makes no progress
RETREAT = 0.16  # m above the seated nut's centre the hand retreats to
# Handle directions (yaw of the nut's +x arm) that seat the nut and keep the hand in reach.
PLACEMENTS = (np.pi / 2, np.pi, -np.pi / 2)

STYLES = {
    # Fast, straight lines, least wrist turn. Proposes beyond the projection's per-step limit.
    "direct": Style(speed=0.9, turn=0.8, settle=0.05, path="direct", placement=0),
    # Goes round a side via-point and seats the nut rotated 90° from `direct`'s choice.
    "lateral": Style(speed=0.5, turn=0.45, settle=0.03, path="lateral", placement=1),
    # Slow, lifts high before crossing, waits until nearly still before closing and inserting.
    "cautious": Style(speed=0.5, turn=0.4, settle=0.01, path="high", placement=0),
}


class SquareExpert:
    """``peg``: the peg's body name; ``peg_top``: world z (m) of its top face."""

    def __init__(self, style: Style, *, peg: str, peg_top: float):
        self.style = style
        self.peg_body, self.peg_top = peg, float(peg_top)

    def reset(self, env) -> None:
        self.servo = Servo()
        self.yaw = YawTracker(env)
        self.phase, self.step = "acquire", 0
        self.speed = self.style.speed
        self.attempts = 0
        self.grip_at = GRIP_AT[0]
        self.grasp_yaw = None
        self.place_yaw = None  # target yaw of the nut's +x arm
        self.place_grip = None  # the grip yaw (unwrapped) planned to get it there
        self.via = None
        self.peg = env.body_pos(self.peg_body)

    # -- helpers ---------------------------------------------------------------------------
    def _goto(self, env, target, yaw, gripper, speed=None, turn=None):
        return self.servo(env, self.yaw.yaw, target, yaw, gripper,
                          speed or self.speed, turn or self.style.turn)

    def _set(self, phase: str, step: int = 0) -> None:
        self.phase, self.step = phase, step

    def sync(self, env, phase: str) -> None:
        """Continue from ``phase`` (the task's state-phase rule's reading of where things are):
        re-plan what that phase needs from the current state."""
        self.yaw.update(env)
        if phase in ("acquire", "grasp"):
            self.grasp_yaw, self.via = None, None
            if phase == "grasp":
                base = self._nut_yaw(env) + np.pi / 2
                self.grasp_yaw = YawTracker.choose(env, self.yaw.yaw, [base, base + np.pi])
        step = 0
        if phase == "transport" and env.object_pos()[2] > self.peg_top + 0.01:
            self._plan_place(env, self.style.placement)  # already high: plan and cross
            step = 1
        elif phase in ("pre_contact", "insert"):
            self._plan_place(env, 0)  # over the peg already: the nearest valid placement
        self.via = None
        self._set(phase, step)

    def _handle(self, env) -> np.ndarray:
        return env.object_pos() + env.object_rot() @ np.array([self.grip_at, 0.0, 0.0])

    def _nut_yaw(self, env) -> float:
        return body_yaw(env.object_rot())

    def _via(self, start, goal, z) -> np.ndarray:
        mid = (np.asarray(start) + np.asarray(goal)) / 2.0
        return np.array([mid[0], max(start[1], goal[1]) + 0.10, z])

    # -- the policy ------------------------------------------------------------------------
    def act(self, env) -> tuple[np.ndarray, str]:
        self.yaw.update(env)
        step = getattr(self, f"_{self.phase}")
        action = step(env)
        return action, self.phase

    def _acquire(self, env):
        h = self._handle(env)
        if self.grasp_yaw is None:
            # The fingers must close across the handle: closing axis ⟂ the nut's x axis.
            base = self._nut_yaw(env) + np.pi / 2
            self.grasp_yaw = YawTracker.choose(env, self.yaw.yaw, [base, base + np.pi])
            if self.style.path == "lateral":  # come in over the table's front, not from the base
                start = env.eef_pos()
                self.via = np.array([h[0] + 0.12, (start[1] + h[1]) / 2, h[2] + HOVER + 0.05])
        hover = h + np.array([0.0, 0.0, HOVER])
        if self.via is not None and np.linalg.norm(self.via - env.eef_pos()) < 0.03:
            self.via = None
        if self.via is not None:
            return self._goto(env, self.via, self.grasp_yaw, OPEN)
        yaw_err = abs(self.grasp_yaw - self.yaw.yaw)
        if np.linalg.norm(hover - env.eef_pos()) < 0.012 and yaw_err < 0.06:
            self._set("grasp")
        return self._goto(env, hover, self.grasp_yaw, OPEN)

    def _grasp(self, env):
        h = self._handle(env)
        target = h + np.array([0.0, 0.0, GRASP_DZ])
        if self.step == 0:  # descend open
            err = target - env.eef_pos()
            if np.linalg.norm(err) < AT_TARGET or err[2] > -AT_TARGET:
                self.step = 1
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=min(self.speed, 0.5))
        if self.step == 1:  # settle: close once the hand is still
            if still(env, self.style.settle):
                self.step = 2
            return self._goto(env, target, self.grasp_yaw, OPEN, speed=0.3)
        hold = self._goto(env, target, self.grasp_yaw, CLOSED, speed=0.3)
        if env.gripper_width() < CLOSED_ON_HANDLE and fingers_still(env):
            if env.gripper_width() < MIN_WIDTH:  # closed on nothing: open, rise, try again
                self.attempts += 1
                self.grasp_yaw = None
                self.grip_at = GRIP_AT[self.attempts % len(GRIP_AT)]
                self._set("acquire")
            else:
                self._set("transport")
        return hold

    def _nut_target_action(self, env, nut_target, yaw_target, speed=None, turn=None):
        """Move the hand so that the *nut* goes to nut_target (closed loop on the nut)."""
        eef_target = env.eef_pos() + (np.asarray(nut_target) - env.object_pos())
        return self._goto(env, eef_target, yaw_target, CLOSED, speed, turn)

    def _nut_yaw_target(self, env) -> float:
        """Grip yaw that brings the nut to place_yaw, on the branch planned at pick-up: the
        planned turn, corrected by how far the nut has slipped from it."""
        planned = self.place_grip - self.yaw.yaw
        seen = wrap(self.place_yaw - self._nut_yaw(env))
        return self.yaw.yaw + planned + wrap(seen - planned)

    def _carry_z(self) -> float:
        return CARRY_Z + (0.04 if self.style.path == "high" else 0.0)

    def _plan_place(self, env, rank: int) -> None:
        """The placement yaw of the nut's +x arm and the grip yaw that gets it there (the
        rank-th smallest wrist turn among the valid placements)."""
        offset = self._nut_yaw(env) - self.yaw.yaw  # nut yaw relative to grip yaw
        targets = [p - offset for p in PLACEMENTS]
        self.place_grip = YawTracker.choose(env, self.yaw.yaw, targets, rank=rank)
        self.place_yaw = wrap(self.place_grip + offset)

    def _transport(self, env):
        nut = env.object_pos()
        carry = self._carry_z()
        if self.step == 0:  # straight up first: big wrist turns low lock joints 5-6
            if nut[2] > self.peg_top + 0.01:
                self.step = 1
                self._plan_place(env, self.style.placement)
                if self.style.path == "lateral":
                    self.via = self._via(nut, self.peg, carry)
            up = np.array([nut[0], nut[1], carry])
            return self._nut_target_action(env, up, self.yaw.yaw)
        goal = np.array([self.peg[0], self.peg[1], carry])
        yaw_t = self._nut_yaw_target(env)
        if self.via is not None and np.linalg.norm(self.via[:2] - nut[:2]) < 0.03:
            self.via = None
        if self.via is not None:
            return self._nut_target_action(env, self.via, yaw_t)
        if self.style.path == "high" and self.step == 1:  # turn in place, then cross
            if abs(yaw_t - self.yaw.yaw) < 0.1:
                self.step = 2
            return self._nut_target_action(env, np.array([nut[0], nut[1], carry]), yaw_t)
        xy_err = np.linalg.norm(goal[:2] - nut[:2])
        if xy_err < 0.01 and abs(yaw_t - self.yaw.yaw) < 0.08:
            self._set("pre_contact")
        return self._nut_target_action(env, goal, yaw_t)

    def _pre_contact(self, env):
        nut = env.object_pos()
        goal = np.array([self.peg[0], self.peg[1], self.peg_top + 0.025])
        yaw_t = self._nut_yaw_target(env)
        aligned = (np.linalg.norm(goal[:2] - nut[:2]) < 0.0025 and abs(yaw_t - self.yaw.yaw) < 0.03
                   and abs(goal[2] - nut[2]) < 0.01)
        if aligned and still(env, self.style.settle):
            self._set("insert")
        return self._nut_target_action(env, goal, yaw_t, speed=min(self.speed, 0.4), turn=0.3)

    def _insert(self, env):
        nut = env.object_pos()
        goal = np.array([self.peg[0], self.peg[1], 0.83])
        yaw_t = self._nut_yaw_target(env)
        if nut[2] < 0.855:
            self._set("release")
        # Pushed down below the hover height yet not descending: the nut sits on the peg's top
        # edge; lift and re-align.
        elif self.peg_top - 0.02 < nut[2] < self.peg_top + 0.01 and abs(env.eef_vel()[2]) < STUCK_V:
            self._set("pre_contact")
        return self._nut_target_action(env, goal, yaw_t, speed=min(self.speed, 0.35), turn=0.3)

    def _release(self, env):
        if env.gripper_width() > OPENED and fingers_still(env):
            self._set("retreat")
        hold = env.eef_pos()
        return self._goto(env, hold, self.yaw.yaw, OPEN, speed=0.2)

    def _retreat(self, env):
        eef = env.eef_pos()
        up = np.array([eef[0], eef[1], env.object_pos()[2] + RETREAT])
        return self._goto(env, up, self.yaw.yaw, OPEN)
