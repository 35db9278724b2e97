"""Lift: grasp the cube and raise it (robosuite ``Lift``; phases acquire → grasp → transport)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ilgate.release.manifest import SafetyCard
from ilgate.sim.experts import Expert
from ilgate.sim.experts.common import Style
from ilgate.sim.experts.lift import STYLES, LiftExpert
from ilgate.sim.tasks.base import CONTACT_LIMIT, InitSampler, StatePhase, Task, TrueState, grid

# The phase rule's thresholds. On expert-driven episodes (every operator style, two seeds
# each) the rule gave the expert's exact phase sequence, up to a few ticks at each boundary.
LIFTED = 0.01  # m above its resting height: the cube is off the table
NEAR_XY = 0.02  # m: the grip site is over the cube within this
HOVER_Z = 0.07  # m: the grip site is at most this high above it (the experts hover at 0.06)


class LiftPhase(StatePhase):
    def rule(self, env: TrueState) -> str:
        eef, cube = env.eef_pos(), env.object_pos()
        over = np.linalg.norm(eef[:2] - cube[:2]) < NEAR_XY and eef[2] - cube[2] < HOVER_Z
        if over and self.closed(env) and cube[2] - self.rest_z > LIFTED:
            return "transport"
        return "grasp" if over else "acquire"


@dataclass(frozen=True)
class LiftTask(Task):
    def expert(self, style: Style) -> Expert:
        return LiftExpert(style)

    def object_model(self, raw_env):
        return raw_env.cube

    def phase_tracker(self, phases: Sequence[str] | None = None) -> StatePhase:
        return LiftPhase(self.phases if phases is None else phases)


LIFT = LiftTask(
    name="lift", env_name="Lift", obs_prefix="cube", object="cube", instruction="lift the cube",
    horizon=200, phases=("acquire", "grasp", "transport"),
    sampler=InitSampler(spawn="cube x, y in [-0.03, 0.03] (scene shifted: x in [0, 0.06], y in [-0.06, 0])",
                        bins=grid([-0.08, 0.0, 0.08], [-0.08, 0.0, 0.08])),
    # The experts' grip site stays above z = 0.821 and well inside x, y.
    safety=SafetyCard(workspace_lo=[-0.30, -0.30, 0.805], workspace_hi=[0.30, 0.30, 1.20],
                      max_delta=[0.6, 0.6, 0.6, 0.5, 0.5, 0.5, 1.0], contact_force_limit=CONTACT_LIMIT),
    styles=STYLES,
)
