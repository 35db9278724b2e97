"""What each simulated task is: robosuite environment, feature layout, biases, bins, limits.

Everything a dataset's task card says about the simulator is derived from here, so that the
collector and the gates read one definition. Positions are in the world frame, whose axes
are those of the Panda's base frame in these scenes (base at (-0.56, 0, 0.912), no rotation);
OSC_POSE deltas are expressed along those axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ilgate.errors import UsageError
from ilgate.release.manifest import PHASES, SafetyCard, TaskCard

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


@dataclass(frozen=True)
class TaskSpec:
    name: str
    env_name: str
    obs_prefix: str  # robosuite's observation prefix for the object
    object: str  # the `object` group value and feature-name prefix
    horizon: int
    phases: tuple[str, ...]
    safety: SafetyCard
    init_bins: dict[str, list[float]] = field(default_factory=dict)


# N. Measured here: the scripted experts peak at 5 N (lift) and 11 N (square, nut on the peg);
# driving the open gripper into the table at full speed gives 89 N, sweeping it into the cube 116 N.
CONTACT_LIMIT = 50.0
# Box: the experts' grip site stays above z = 0.821 (lift) / 0.834 (square) and well inside x, y.


def _grid(x_edges: list[float], y_edges: list[float]) -> dict[str, list[float]]:
    bins = {}
    for i in range(len(x_edges) - 1):
        for j in range(len(y_edges) - 1):
            bins[f"x{i}y{j}"] = [x_edges[i], x_edges[i + 1], y_edges[j], y_edges[j + 1]]
    return bins


TASKS: dict[str, TaskSpec] = {
    "lift": TaskSpec(
        name="lift", env_name="Lift", obs_prefix="cube", object="cube", horizon=200,
        phases=("acquire", "grasp", "transport"),
        # Spawn is x, y in [-0.03, 0.03] (scene "shifted": x in [0, 0.06], y in [-0.06, 0]).
        init_bins=_grid([-0.08, 0.0, 0.08], [-0.08, 0.0, 0.08]),
        safety=SafetyCard(workspace_lo=[-0.30, -0.30, 0.805], workspace_hi=[0.30, 0.30, 1.20],
                          max_delta=[0.6, 0.6, 0.6, 0.5, 0.5, 0.5, 1.0], contact_force_limit=CONTACT_LIMIT),
    ),
    "square": TaskSpec(
        name="square", env_name="NutAssemblySquare", obs_prefix="SquareNut", object="square_nut",
        horizon=400, phases=PHASES,
        # Spawn is x in [-0.115, -0.11], y in [0.11, 0.225] ("shifted": +0.03, -0.03): one
        # column, three bands in y.
        init_bins=_grid([-0.17, -0.05], [0.06, 0.148, 0.187, 0.28]),
        safety=SafetyCard(workspace_lo=[-0.30, -0.20, 0.825], workspace_hi=[0.35, 0.40, 1.25],
                          max_delta=[0.6, 0.6, 0.6, 0.5, 0.5, 0.5, 1.0], contact_force_limit=CONTACT_LIMIT),
    ),
}


def get_spec(task: str) -> TaskSpec:
    if task not in TASKS:
        raise UsageError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    return TASKS[task]


def calibration_bias(spec: TaskSpec) -> dict[str, dict[str, list[float]]]:
    """epoch -> feature -> full-length additive bias on the observed vector."""
    out = {}
    for epoch, b in CALIBRATION.items():
        state = [0.0] * len(STATE_NAMES)
        state[EEF_POS] = list(b["eef"])
        env = [0.0] * len(env_state_names(spec.object))
        env[OBJ_POS] = list(b["object"])
        env[OBJ_TO_EEF] = [e - o for e, o in zip(b["eef"], b["object"])]
        out[epoch] = {STATE_KEY: state, ENV_STATE_KEY: env}
    return out


def init_bin(spec: TaskSpec, xy) -> str:
    """The bin holding the object's initial xy; outside every bin, the nearest one."""
    x, y = float(xy[0]), float(xy[1])

    def gap(box: list[float]) -> float:
        dx = max(box[0] - x, 0.0, x - box[1])
        dy = max(box[2] - y, 0.0, y - box[3])
        return dx * dx + dy * dy

    return min(sorted(spec.init_bins), key=lambda name: gap(spec.init_bins[name]))


def task_card(task: str) -> TaskCard:
    spec = get_spec(task)
    return TaskCard(
        task=spec.name, env_name=spec.env_name, robot="Panda", controller="OSC_POSE", fps=FPS,
        horizon=spec.horizon, action_key=ACTION_KEY, action_semantics="proposal",
        action_units=ACTION_UNITS, action_frame=ACTION_FRAME, action_names=list(ACTION_NAMES),
        state_key=STATE_KEY, env_state_key=ENV_STATE_KEY,
        observation_layout={STATE_KEY: list(STATE_NAMES), ENV_STATE_KEY: env_state_names(spec.object)},
        phases=list(spec.phases), calibration_bias=calibration_bias(spec),
        init_bins=dict(spec.init_bins), safety=spec.safety,
    )
