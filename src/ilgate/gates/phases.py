"""The evaluator's task phase in closed loop, read from the simulator's true state.

The executor drops a chunk conditioned in another phase (004 §4.2), so a closed-loop gate needs a
phase owner that does not depend on who is driving. The scripted experts' own phase machines
advance on their own progress (a hover point reached within 1.2 cm, a counter), so under a
learned policy they can sit in ``acquire`` for a whole successful episode; these rules look only
at where the gripper, the object and the peg are, so they hold for any driver. They follow the
experts' phase names (``task_card.phases``) and, up to a few ticks at each boundary, their
transitions: on expert-driven episodes (Lift and Square, every operator style, two seeds each)
they gave the expert's exact phase sequence, agreeing on 80-93 % of ticks. The policy never
sees the phase.
"""

from __future__ import annotations

import numpy as np

from ilgate.sim.envs import RETREAT_HEIGHT

LIFTED = 0.01  # m above its resting height: the object is off the table
NEAR_XY = 0.02  # m: the grip site is over the object (or handle) within this
HOVER_Z = 0.07  # m: the grip site is at most this high above it (the experts hover at 0.06)
CLOSED = 0.85  # gripper width below this fraction of its open width is closing or closed
HELD = 0.03  # m: grip site within this of the grasp point while closed = holding
OVER_PEG = 0.02  # m: the nut's centre over the peg's axis within this
PLACED_Z = 0.87  # m: nut centre below this over the peg is seated (robosuite's success height)
HANDLE = 0.06  # m along the nut's +x axis: where the experts grasp the handle


class StatePhase:
    """``reset(env)`` at an episode start, then ``phase(env)`` once per control tick."""

    def __init__(self, task: str, phases: list[str]):
        self.task = task
        self.phases = list(phases) or ["task"]
        self.rest_z = 0.0
        self.open_width = 1.0

    def reset(self, env) -> None:
        self.rest_z = float(env.object_pos()[2])
        self.open_width = max(env.gripper_width(), 1e-6)

    def phase(self, env) -> str:
        if self.task == "lift":
            name = self._lift(env)
        elif self.task == "square":
            name = self._square(env)
        else:
            name = self.phases[0]
        return name if name in self.phases else self.phases[0]

    def _closed(self, env) -> bool:
        return env.gripper_width() < CLOSED * self.open_width

    def _lift(self, env) -> str:
        eef, cube = env.eef_pos(), env.object_pos()
        over = np.linalg.norm(eef[:2] - cube[:2]) < NEAR_XY and eef[2] - cube[2] < HOVER_Z
        if over and self._closed(env) and cube[2] - self.rest_z > LIFTED:
            return "transport"
        return "grasp" if over else "acquire"

    def _square(self, env) -> str:
        from ilgate.sim.experts.square import PEG, PEG_TOP

        eef, nut = env.eef_pos(), env.object_pos()
        handle = nut + env.object_rot() @ np.array([HANDLE, 0.0, 0.0])
        peg = env.body_pos(PEG)
        closed = self._closed(env)
        held = closed and np.linalg.norm(eef - handle) < HELD
        over_peg = np.linalg.norm(nut[:2] - peg[:2]) < OVER_PEG
        if over_peg and nut[2] < PLACED_Z:
            if closed:
                return "release"
            return "retreat" if eef[2] - nut[2] > RETREAT_HEIGHT / 2 else "release"
        if held and over_peg:
            return "insert" if nut[2] < PEG_TOP + 0.005 else "pre_contact"
        if held and nut[2] - self.rest_z > LIFTED:
            return "transport"
        near = np.linalg.norm(eef[:2] - handle[:2]) < NEAR_XY and eef[2] - handle[2] < HOVER_Z
        return "grasp" if near else "acquire"
