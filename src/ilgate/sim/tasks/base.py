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
from ilgate.sim.experts import Expert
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

ACTION_NAMES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
ACTION_UNITS = "normalised OSC_POSE delta in [-1,1]; ±1 = ±0.05 m, ±0.5 rad; gripper -1 open +1 closed"
ACTION_FRAME = "robot base frame"

# Proprioception, 16 values. Order chosen so that the biased part (eef position) comes first.
STATE_NAMES = (
    [f"eef_pos.{a}" for a in "xyz"]
    + [f"eef_quat.{a}" for a in "xyzw"]  # robosuite's xyzw convention
    + ["gripper_qpos.left", "gripper_qpos.right"]
    + [f"joint_pos.{i}" for i in range(7)]
)
EEF_POS = slice(0, 3)


def env_state_names(obj: str) -> list[str]:
    """Object state, 10 values: position, orientation and the object→eef vector (eef − object)."""
    return ([f"{obj}_pos.{a}" for a in "xyz"] + [f"{obj}_quat.{a}" for a in "xyzw"]
            + [f"{obj}_to_eef_pos.{a}" for a in "xyz"])


OBJ_POS = slice(0, 3)
OBJ_TO_EEF = slice(7, 10)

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
    calibration: Mapping[str, Mapping[str, tuple[float, float, float]]] = field(default_factory=lambda: CALIBRATION)

    # -- scripted operators ------------------------------------------------------------------
    @property
    def operators(self) -> tuple[str, ...]:
        return tuple(self.styles)

    def make_expert(self, operator: str, rng_seed: int) -> Expert:
        """The scripted expert in ``operator``'s style; ``rng_seed`` draws its per-episode variation."""
        if not self.styles:
            raise UsageError(f"task {self.name!r} has no scripted expert")
        if operator not in self.styles:
            raise UsageError(f"unknown operator {operator!r} for task {self.name!r}; "
                             f"choose one of {', '.join(self.styles)}")
        return self.expert(self.styles[operator], rng_seed)

    def expert(self, style: Style, rng_seed: int) -> Expert:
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

    def features(self, raw_obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """robosuite's observation dict -> ilgate's features, in ``observation_layout`` order."""
        p = self.obs_prefix
        eef = raw_obs["robot0_eef_pos"]
        obj = raw_obs[f"{p}_pos"]
        state = np.concatenate([eef, raw_obs["robot0_eef_quat"], raw_obs["robot0_gripper_qpos"],
                                raw_obs["robot0_joint_pos"]])
        env_state = np.concatenate([obj, raw_obs[f"{p}_quat"], eef - obj])
        return {STATE_KEY: state.astype(np.float32),  # (16,) STATE_NAMES
                ENV_STATE_KEY: env_state.astype(np.float32)}  # (10,) env_state_names(object)

    # -- the task card -----------------------------------------------------------------------
    def observation_layout(self) -> dict[str, list[str]]:
        return {STATE_KEY: list(STATE_NAMES), ENV_STATE_KEY: env_state_names(self.object)}

    def calibration_bias(self) -> dict[str, dict[str, list[float]]]:
        """epoch -> feature -> full-length additive bias on the observed vector."""
        out = {}
        for epoch, b in self.calibration.items():
            state = [0.0] * len(STATE_NAMES)
            state[EEF_POS] = list(b["eef"])
            env = [0.0] * len(env_state_names(self.object))
            env[OBJ_POS] = list(b["object"])
            env[OBJ_TO_EEF] = [e - o for e, o in zip(b["eef"], b["object"])]
            out[epoch] = {STATE_KEY: state, ENV_STATE_KEY: env}
        return out

    def task_card(self) -> TaskCard:
        return TaskCard(
            task=self.name, env_name=self.env_name, robot="Panda", controller="OSC_POSE", fps=FPS,
            horizon=self.horizon, action_key=ACTION_KEY, action_semantics="proposal",
            action_units=ACTION_UNITS, action_frame=ACTION_FRAME, action_names=list(ACTION_NAMES),
            state_key=STATE_KEY, env_state_key=ENV_STATE_KEY, observation_layout=self.observation_layout(),
            phases=list(self.phases), calibration_bias=self.calibration_bias(),
            init_bins=dict(self.sampler.bins), safety=self.safety,
        )
