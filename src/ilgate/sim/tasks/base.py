"""What every simulated task shares, and the ``Task`` each task module fills in.

Feature layout, calibration epochs and scenes are the same for every task; a ``Task`` adds
what differs: robosuite environment, object, phases and the state-based phase rule, success
rule, scripted operators, initial-state sampler and bins, safety card. Everything a
dataset's task card says about the simulator is derived from here, so that the collector
and the gates read one definition. Positions are in the world frame, whose axes are those of
the Panda's base frame in these scenes (base at (-0.56, 0, 0.912), no rotation); OSC_POSE
deltas are expressed along those axes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard, TaskCard
from ilgate.release.robot import osc_pose_card
from ilgate.sim.experts import Expert, InEnvSpace
from ilgate.sim.experts.common import Style

FPS = 20  # robosuite control_freq; one dataset frame per control step
POS_SCALE = 0.05  # m per unit of normalised OSC_POSE position delta (robosuite default)
ROT_SCALE = 0.5  # rad per unit of normalised OSC_POSE rotation delta

STATE_KEY = "observation.state"
ENV_STATE_KEY = "observation.environment_state"
ACTION_KEY = "action"
SENT_KEY = "sent_action"
PROJECTION_KEY = "projection_active"
PHASE_KEY = "phase"
NOISE_KEY = "noise_sigma"
LABEL_SOURCE_KEY = "label_source"
# Where a frame's `action` label came from (seed 004 §2.2), never merged: `demo` an expert
# demonstration (with DART noise, still the clean label); `query` the expert's label of a state
# the learner drove into; `takeover` the expert's action while it holds authority; `recovery` its
# actions after the state is back inside the bound, before handing back.
LABEL_SOURCES = ("demo", "query", "takeover", "recovery")

ACTION_NAMES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
ACTION_UNITS = "normalised OSC_POSE delta in [-1,1]; ±1 = ±0.05 m, ±0.5 rad; gripper -1 open +1 closed"
ACTION_FRAME = "robot base frame"

# The observation contract: every quantity a scripted expert's label depends on is in these
# vectors (the servo's damping reads the eef velocity; "closed" and "released" read the finger
# velocities and the opening), so a policy can explain every label from what it sees.
# Proprioception, 21 values. Order chosen so that the biased part (eef position) comes first.
STATE_NAMES = (
    [f"eef_pos.{a}" for a in "xyz"]
    + [f"eef_quat.{a}" for a in "xyzw"]  # robosuite's xyzw convention
    + [f"eef_vel.{a}" for a in "xyz"]  # the grip site's linear velocity, world frame
    + ["gripper_qpos.left", "gripper_qpos.right"]
    + ["gripper_qvel.left", "gripper_qvel.right"]
    + [f"joint_pos.{i}" for i in range(7)]
)
EEF_POS = slice(0, 3)
SYMMETRY = 4  # both objects are square in plan: poses 90° apart grasp and seat alike


def env_state_names(obj: str) -> list[str]:
    """Object state, 12 values: position, orientation, the object→eef vector (eef − object),
    and sin/cos of 4·yaw, the object's yaw modulo its 90° symmetry (equally valid grasps and
    placements look alike there, while the quaternion still tells them apart)."""
    return ([f"{obj}_pos.{a}" for a in "xyz"] + [f"{obj}_quat.{a}" for a in "xyzw"]
            + [f"{obj}_to_eef_pos.{a}" for a in "xyz"] + [f"{obj}_yaw4.sin", f"{obj}_yaw4.cos"])


OBJ_POS = slice(0, 3)
OBJ_TO_EEF = slice(7, 10)


def unit_of(name: str) -> str:
    """The unit of one observation component, from its name (the task card lists them)."""
    field, _, _ = name.partition(".")
    if field.endswith("_qpos"):
        return "m, finger joint position"
    if field.endswith("_qvel"):
        return "m/s, finger joint velocity"
    if field.endswith("_vel"):
        return "m/s, world frame"
    if field.endswith("_quat"):
        return "unit quaternion (x, y, z, w), world frame"
    if field.endswith("_yaw4"):
        return "1, sin / cos of 4 x yaw about world z"
    if field == "joint_pos":
        return "rad"
    return "m, world frame" if field.endswith("_pos") else "1"


def yaw4(quat_xyzw) -> np.ndarray:
    """(sin 4ψ, cos 4ψ) of a quaternion's yaw ψ about world z (objects stay upright here)."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([np.sin(SYMMETRY * yaw), np.cos(SYMMETRY * yaw)])

# Calibration epochs: a fixed offset (m) on the observed eef and object positions, as a
# re-mounted camera / re-zeroed encoder would leave. The true state is never changed.
CALIBRATION = {
    "cal0": {"eef": (0.002, -0.001, 0.0), "object": (0.003, 0.002, 0.0)},
    "cal1": {"eef": (-0.003, 0.002, 0.001), "object": (-0.002, -0.004, 0.0)},
    "cal2": {"eef": (0.001, 0.003, -0.002), "object": (0.004, -0.003, 0.001)},
}
EPOCHS = tuple(CALIBRATION)


@dataclass(frozen=True)
class Scene:
    """A scene variant: the table's sliding friction and where objects are spawned."""

    table_friction: float = 1.0  # robosuite's default
    spawn_shift: tuple[float, float] = (0.0, 0.0)  # m, added to robosuite's spawn x and y ranges


# "shifted": another table (friction 0.7) with the fixture moved 3 cm towards the peg side and
# 3 cm towards the robot's right. Friction alone barely changes a scripted episode (measured:
# identical episode lengths over 50 square seeds), the spawn shift moves the initial states.
SCENES = {"default": Scene(), "shifted": Scene(table_friction=0.7, spawn_shift=(0.03, -0.03))}

# N. Measured here: the scripted experts peak at 5 N (lift) and 11 N (square, nut on the peg);
# driving the open gripper into the table at full speed gives 89 N, sweeping it into the cube 116 N.
CONTACT_LIMIT = 50.0


class TrueState(Protocol):
    """What a task's rules and its expert may read of the simulator: the *true* state (``SimEnv``)."""

    def eef_pos(self) -> np.ndarray: ...  # (3,) m, grip site
    def eef_rot(self) -> np.ndarray: ...  # (3, 3)
    def eef_vel(self) -> np.ndarray: ...  # (3,) m/s
    def gripper_width(self) -> float: ...  # m
    def gripper_vel(self) -> np.ndarray: ...  # (2,) m/s, the finger joints
    def joint_pos(self) -> np.ndarray: ...  # (7,) rad
    def object_pos(self) -> np.ndarray: ...  # (3,) m, the task's object
    def object_rot(self) -> np.ndarray: ...  # (3, 3)
    def body_pos(self, name: str) -> np.ndarray: ...  # (3,) m, any body of the scene
    def robosuite_success(self) -> bool: ...  # robosuite's own check
    def gripper_touches_object(self) -> bool: ...


def grid(x_edges: Sequence[float], y_edges: Sequence[float]) -> dict[str, list[float]]:
    """Bins ``x{i}y{j}`` -> [x_lo, x_hi, y_lo, y_hi] over the given edges."""
    bins = {}
    for i in range(len(x_edges) - 1):
        for j in range(len(y_edges) - 1):
            bins[f"x{i}y{j}"] = [x_edges[i], x_edges[i + 1], y_edges[j], y_edges[j + 1]]
    return bins


@dataclass(frozen=True)
class InitSampler:
    """How a reset seed becomes an initial state, and the bins that reports group states in.

    robosuite's placement sampler draws the object's pose, and the robot its joint noise, from
    the environment's one generator; rewinding that generator to the seed makes an episode a
    function of (task, scene, seed) alone. A scene shifts the sampler's spawn ranges.
    """

    spawn: str  # robosuite's spawn ranges of the object, in words (the bins are drawn around them)
    bins: Mapping[str, list[float]]  # bin -> [x_lo, x_hi, y_lo, y_hi] of the object's initial xy, m

    def shift(self, placement_initializer, scene: Scene) -> None:
        """Move robosuite's spawn ranges in place (hard_reset=False: the sampler lives on)."""
        dx, dy = scene.spawn_shift
        for part in getattr(placement_initializer, "samplers", {"": placement_initializer}).values():
            part.x_range = [x + dx for x in part.x_range]
            part.y_range = [y + dy for y in part.y_range]

    def rewind(self, raw_env, seed: int) -> None:
        """Before ``raw_env.reset()``: the placement that ``seed`` names (the sampler holds a
        reference to ``raw_env.rng``, so its state is replaced in place)."""
        raw_env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def bin_of(self, xy) -> str:
        """The bin holding the object's initial xy; outside every bin, the nearest one."""
        x, y = float(xy[0]), float(xy[1])

        def gap(box: list[float]) -> float:
            dx = max(box[0] - x, 0.0, x - box[1])
            dy = max(box[2] - y, 0.0, y - box[3])
            return dx * dx + dy * dy

        return min(sorted(self.bins), key=lambda name: gap(self.bins[name]))


CLOSED_FRACTION = 0.85  # gripper width below this fraction of its open width is closing or closed


class StatePhase:
    """The evaluator's task phase in closed loop, read from the simulator's true state.

    The executor drops a chunk conditioned in another phase (004 §4.2), so a closed-loop gate
    needs a phase owner that does not depend on who is driving. The scripted experts' own phase
    machines advance on their own progress (a hover point reached within 1.2 cm, a counter), so
    under a learned policy they can sit in ``acquire`` for a whole successful episode; a task's
    rule (``rule``, in its module) looks only at where the gripper, the object and the task's
    fixtures are, so it holds for any driver. The policy never sees the phase.

    ``reset(env)`` at an episode start, then ``phase(env)`` once per control tick. ``phases``
    are the release's phase names (its task card): a phase the rule names that the release
    lacks reads as the release's first, so a gate never reports a phase its data has no frames
    of. This base class has no rule: every tick is in the first phase.
    """

    def __init__(self, phases: Sequence[str]):
        self.phases = list(phases) or ["task"]
        self.rest_z = 0.0  # m, the object's height at rest (reset)
        self.open_width = 1.0  # m, the gripper's width at reset (open)

    def reset(self, env: TrueState) -> None:
        self.rest_z = float(env.object_pos()[2])
        self.open_width = max(env.gripper_width(), 1e-6)

    def phase(self, env: TrueState) -> str:
        name = self.rule(env)
        return name if name in self.phases else self.phases[0]

    def rule(self, env: TrueState) -> str:
        return self.phases[0]

    def closed(self, env: TrueState) -> bool:
        return env.gripper_width() < CLOSED_FRACTION * self.open_width


@dataclass(frozen=True)
class Task:
    """One simulated task. A task module makes one instance (of a subclass when its object,
    success rule, phase rule or expert need code) and ``ilgate.sim.tasks.TASKS`` lists it."""

    name: str  # the task card's `task`, the CLI's --task
    env_name: str  # robosuite environment
    obs_prefix: str  # robosuite's observation prefix for the object
    object: str  # the `object` group value and feature-name prefix
    instruction: str  # the language annotation recorded with every frame
    horizon: int  # control steps per episode
    phases: tuple[str, ...]  # what the `phase` column indexes, in task order
    safety: SafetyCard  # the projection's limits
    sampler: InitSampler  # initial states and their bins
    styles: Mapping[str, Style] = field(default_factory=dict)  # operator -> style; none = no expert
    calibration: Mapping[str, Mapping[str, tuple[float, float, float]]] = field(
        default_factory=lambda: CALIBRATION
    )

    # -- scripted operators ------------------------------------------------------------------
    @property
    def operators(self) -> tuple[str, ...]:
        return tuple(self.styles)

    def make_expert(self, operator: str) -> Expert:
        """The scripted expert in ``operator``'s style (deterministic: the scene varies, the expert
        does not), answering in the action space of the environment it is shown."""
        if not self.styles:
            raise UsageError(f"task {self.name!r} has no scripted expert")
        if operator not in self.styles:
            raise UsageError(f"unknown operator {operator!r} for task {self.name!r}; "
                             f"choose one of {', '.join(self.styles)}")
        return InEnvSpace(self.expert(self.styles[operator]))

    def expert(self, style: Style) -> Expert:
        raise NotImplementedError(f"task {self.name!r} declares styles but no expert")

    # -- the simulator -----------------------------------------------------------------------
    def object_model(self, raw_env):
        """The robosuite object model whose pose is the task's object state."""
        raise NotImplementedError(f"task {self.name!r} names no object model")

    def success(self, env: TrueState) -> bool:
        return env.robosuite_success()

    def phase_tracker(self, phases: Sequence[str] | None = None) -> StatePhase:
        """A fresh phase owner for closed-loop gates; ``phases`` default to the task's own."""
        return StatePhase(self.phases if phases is None else phases)

    def features(self, raw_obs: Mapping[str, np.ndarray], eef_vel: np.ndarray) -> dict[str, np.ndarray]:
        """robosuite's observation dict (+ the grip site's velocity, which robosuite does not
        report) -> ilgate's features, in ``observation_layout`` order."""
        p = self.obs_prefix
        eef = raw_obs["robot0_eef_pos"]
        obj, quat = raw_obs[f"{p}_pos"], raw_obs[f"{p}_quat"]
        state = np.concatenate([eef, raw_obs["robot0_eef_quat"], eef_vel, raw_obs["robot0_gripper_qpos"],
                                raw_obs["robot0_gripper_qvel"], raw_obs["robot0_joint_pos"]])
        env_state = np.concatenate([obj, quat, eef - obj, yaw4(quat), *self.extra_features(eef, obj, quat)])
        return {STATE_KEY: state.astype(np.float32),  # (21,) STATE_NAMES
                ENV_STATE_KEY: env_state.astype(np.float32)}  # (12 + extra,) env_state_names(object)

    def extra_features(self, eef: np.ndarray, obj: np.ndarray, quat: np.ndarray) -> list[np.ndarray]:
        """Task-specific object features appended to the environment state (``extra_names``)."""
        return []

    def extra_names(self) -> list[str]:
        return []

    # -- the task card -----------------------------------------------------------------------
    def observation_layout(self) -> dict[str, list[str]]:
        return {
            STATE_KEY: list(STATE_NAMES),
            ENV_STATE_KEY: env_state_names(self.object) + self.extra_names(),
        }

    def observation_units(self) -> dict[str, list[str]]:
        return {key: [unit_of(n) for n in names] for key, names in self.observation_layout().items()}

    def calibration_bias(self) -> dict[str, dict[str, list[float]]]:
        """epoch -> feature -> full-length additive bias on the observed vector.

        A calibration epoch offsets the observed eef and object positions; every feature
        derived from them carries the derived offset: an eef-minus-object vector gets
        eef − object, velocities and orientations none."""
        out = {}
        for epoch, b in self.calibration.items():
            out[epoch] = {key: [float(v) for n in names for v in [_bias_of(n, b)]]
                          for key, names in self.observation_layout().items()}
        return out

    def task_card(self) -> TaskCard:
        return TaskCard(
            task=self.name, env_name=self.env_name, robot="Panda", controller="OSC_POSE", fps=FPS,
            horizon=self.horizon, action_key=ACTION_KEY, action_semantics="proposal",
            action_units=ACTION_UNITS, action_frame=ACTION_FRAME, action_names=list(ACTION_NAMES),
            state_key=STATE_KEY, env_state_key=ENV_STATE_KEY, observation_layout=self.observation_layout(),
            observation_units=self.observation_units(), label_sources=list(LABEL_SOURCES),
            phases=list(self.phases), calibration_bias=self.calibration_bias(),
            init_bins=dict(self.sampler.bins), safety=self.safety,
            # What the actions are, as every release says it: nothing downstream assumes OSC.
            robot_card=osc_pose_card(ACTION_NAMES),
        )


def _bias_of(name: str, bias: Mapping[str, tuple[float, float, float]]) -> float:
    """The calibration offset of one observation component (see ``Task.calibration_bias``)."""
    field, _, axis = name.partition(".")
    if axis not in ("x", "y", "z") or not field.endswith("_pos"):
        return 0.0
    i = "xyz".index(axis)
    if field.endswith("_to_eef_pos"):  # eef − (object or a point fixed to it)
        return bias["eef"][i] - bias["object"][i]
    return bias["eef"][i] if field == "eef_pos" else bias["object"][i]
