"""Square: put the square nut over the square peg (robosuite ``NutAssemblySquare``; insertion).

Phases acquire → grasp → transport → pre_contact → insert → release → retreat. The geometry
below is the world's (measured, see shared FACTS); the expert is told it, and so is the phase
rule, which reads it against the true state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ilgate.release.manifest import PHASES, SafetyCard
from ilgate.sim.experts import Expert
from ilgate.sim.experts.common import Style
from ilgate.sim.experts.square import STYLES, SquareExpert
from ilgate.sim.tasks.base import CONTACT_LIMIT, InitSampler, StatePhase, Task, TrueState, grid


@dataclass(frozen=True)
class SquareGeometry:
    peg: str = "peg1"  # body of the square peg
    peg_top: float = 0.95  # m, world z of the peg's top face
    handle: float = 0.06  # m along the nut's +x axis: where the experts grasp the handle (free 0.044-0.079)
    seated_z: float = 0.87  # m: nut centre below this over the peg is seated (robosuite's success height)
    # m: success needs the gripper this far above the released nut. robosuite's own check also
    # reads true while the handle is still held (the grasp point is 5.4 cm from the nut centre,
    # its threshold 4.2 cm), so success here requires release and retreat as well.
    retreat: float = 0.04


# The phase rule's thresholds. On expert-driven episodes (every operator style, two seeds
# each) the rule gave the expert's exact phase sequence, agreeing on 80-93 % of ticks.
LIFTED = 0.01  # m above its resting height: the nut is off the table
NEAR_XY = 0.02  # m: the grip site is over the handle within this
HOVER_Z = 0.07  # m: the grip site is at most this high above the handle
HELD = 0.03  # m: grip site within this of the grasp point while closed = holding
OVER_PEG = 0.02  # m: the nut's centre over the peg's axis within this
INSERTING = 0.005  # m: nut centre below peg top + this, held over the peg = inserting


class SquarePhase(StatePhase):
    def __init__(self, phases: Sequence[str], geometry: SquareGeometry):
        super().__init__(phases)
        self.geometry = geometry

    def rule(self, env: TrueState) -> str:
        g = self.geometry
        eef, nut = env.eef_pos(), env.object_pos()
        handle = nut + env.object_rot() @ np.array([g.handle, 0.0, 0.0])
        peg = env.body_pos(g.peg)
        closed = self.closed(env)
        held = closed and np.linalg.norm(eef - handle) < HELD
        over_peg = np.linalg.norm(nut[:2] - peg[:2]) < OVER_PEG
        if over_peg and nut[2] < g.seated_z:
            if closed:
                return "release"
            return "retreat" if eef[2] - nut[2] > g.retreat / 2 else "release"
        if held and over_peg:
            return "insert" if nut[2] < g.peg_top + INSERTING else "pre_contact"
        if held and nut[2] - self.rest_z > LIFTED:
            return "transport"
        near = np.linalg.norm(eef[:2] - handle[:2]) < NEAR_XY and eef[2] - handle[2] < HOVER_Z
        return "grasp" if near else "acquire"


def _rotate(quat_xyzw, v: np.ndarray) -> np.ndarray:
    """``v`` rotated by the unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in quat_xyzw)
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


@dataclass(frozen=True)
class SquareTask(Task):
    geometry: SquareGeometry = field(default_factory=SquareGeometry)

    def expert(self, style: Style) -> Expert:
        return SquareExpert(style, peg=self.geometry.peg, peg_top=self.geometry.peg_top)

    def object_model(self, raw_env):
        return raw_env.nuts[raw_env.nut_id]

    def extra_features(self, eef: np.ndarray, obj: np.ndarray, quat: np.ndarray) -> list[np.ndarray]:
        # eef − the grasp point on the handle: where the experts' approach and grasp aim.
        return [eef - (obj + _rotate(quat, np.array([self.geometry.handle, 0.0, 0.0])))]

    def extra_names(self) -> list[str]:
        return [f"handle_to_eef_pos.{a}" for a in "xyz"]

    def success(self, env: TrueState) -> bool:
        if not env.robosuite_success() or env.gripper_touches_object():
            return False
        return bool(env.eef_pos()[2] - env.object_pos()[2] > self.geometry.retreat)

    def phase_tracker(self, phases: Sequence[str] | None = None) -> StatePhase:
        return SquarePhase(self.phases if phases is None else phases, self.geometry)


SQUARE = SquareTask(
    name="square", env_name="NutAssemblySquare", obs_prefix="SquareNut", object="square_nut",
    instruction="put the square nut onto the square peg", horizon=400, phases=PHASES,
    # One column, three bands in y.
    sampler=InitSampler(spawn="nut x in [-0.115, -0.11], y in [0.11, 0.225] (scene shifted: +0.03, -0.03)",
                        bins=grid([-0.17, -0.05], [0.06, 0.148, 0.187, 0.28])),
    # The expert's grip site stays above z = 0.834 and well inside x, y.
    safety=SafetyCard(workspace_lo=[-0.30, -0.20, 0.825], workspace_hi=[0.35, 0.40, 1.25],
                      max_delta=[0.6, 0.6, 0.6, 0.5, 0.5, 0.5, 1.0], contact_force_limit=CONTACT_LIMIT),
    styles=STYLES,
)
