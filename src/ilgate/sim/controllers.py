"""The action spaces a simulated release is collected and evaluated in: one ``Controller`` each.

osc_pose        robosuite's OSC_POSE, 6 normalised pose deltas + gripper (ilgate's original space)
joint_position  robosuite's JOINT_POSITION with absolute input: 7 Panda joint targets in rad +
                gripper, the space SO-100-style teams record (a "do nothing" is holding the
                last command, not zero)

A controller knows everything its action numbers mean: the robosuite configuration that consumes
them, the task card's action fields and robot card, the safety projection in its own space, the
command that holds the arm still, and how a task-space decision (a scripted expert's normalised
OSC proposal) becomes one of its actions. The scripted experts decide in task space under every
controller (``Task.make_expert`` wraps them), so the same script, through the same task object,
collects both spaces.

Why absolute joint targets with kp = 150: the controller then accelerates each joint by
kp·(target − q), as OSC_POSE accelerates the end effector by kp·(goal − pose) with the same kp; a
target set one mapped OSC step ahead of the current joint position (``JointPosition.from_task``)
moves the hand as the OSC step would to first order, so the experts' servo gains (tuned under
OSC) hold unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard, TaskCard
from ilgate.release.robot import RobotCard
from ilgate.sim.projection import Projection
from ilgate.sim.tasks.base import POS_SCALE, ROT_SCALE, TrueState

OSC_GRIPPER = 6
OPEN = -1.0  # the gripper command that opens (robosuite GRIP: -1 open, +1 closed)

JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 8))
JOINT_GRIPPER = 7
# rad; the Panda's joint ranges (robosuite's panda/robot.xml, checked against the model in tests).
PANDA_JOINT_RANGE = ((-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                     (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973))
JOINT_KP = 150.0  # robosuite OSC_POSE's kp (see the module doc); robosuite's JOINT_POSITION default is 50
# rad a target may lead the current joint position (the projection's max_delta), joints 1-7. Set as
# OSC_POSE's bounds are: the fast "direct" style exceeds them (measured peaks 0.22 rad on joints 2
# and 4, 0.43 on joint 7, the wrist turn), "lateral" and "cautious" stay inside (0.12-0.14 on
# joints 1-6, 0.30 on joint 7), so the projection acts on the same operator under both controllers.
JOINT_MAX_STEP = (0.15,) * 6 + (0.35,)
DLS_DAMPING = 0.02  # damped least squares λ (m / rad): keeps the step bounded near singular poses
NULLSPACE_GAIN = 0.05  # per step, towards the Panda's rest pose (OSC_POSE's nullspace term does the same)
JOINT_UNITS = ("absolute joint position targets, rad (Panda joints 1-7, robosuite JOINT_POSITION, "
               "input_type absolute, kp 150); gripper -1 open +1 closed")


class Env(TrueState, Protocol):
    """What a controller reads of ``SimEnv`` beyond the true state."""

    def eef_jacobian(self) -> np.ndarray: ...  # (6, 7) d(eef pos, rot)/dq, world frame

    def rest_qpos(self) -> np.ndarray: ...  # (7,) rad, the robot model's initial joint position


Project = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, bool]]


class Controller(Protocol):
    @property
    def name(self) -> str: ...  # --controller; upper-cased, the task card's `controller` (robosuite's name)

    @property
    def action_dim(self) -> int: ...

    @property
    def gripper(self) -> int: ...  # index of the gripper command

    def robosuite_config(self) -> dict | None: ...  # controller_configs for robosuite.make; None: its default

    def task_card(self, base: TaskCard) -> TaskCard: ...  # the task's card in this action space

    def projection(self, safety: SafetyCard, env: Env) -> Project: ...  # (action, eef_pos) -> (sent, active)

    def hold(self, env: Env) -> np.ndarray: ...  # keeps the arm where it is, the gripper open

    def from_task(self, env: Env, osc: np.ndarray) -> np.ndarray: ...  # an OSC proposal in this space

    def perturb(self, env: Env, action: np.ndarray, noise: np.ndarray) -> np.ndarray: ...  # DART


@dataclass(frozen=True)
class OscPose:
    """robosuite's default Panda controller: what ilgate's releases have always been."""

    name: str = "osc_pose"
    action_dim: int = 7
    gripper: int = OSC_GRIPPER

    def robosuite_config(self) -> dict | None:
        return None  # robosuite's default for the Panda is OSC_POSE: the environment is built as before

    def task_card(self, base: TaskCard) -> TaskCard:
        return base  # Task.task_card is written in this space (its ids must not change)

    def projection(self, safety: SafetyCard, env: Env) -> Project:
        return Projection(safety)

    def hold(self, env: Env) -> np.ndarray:
        hold = np.zeros(7)
        hold[OSC_GRIPPER] = OPEN
        return hold

    def from_task(self, env: Env, osc: np.ndarray) -> np.ndarray:
        return osc

    def perturb(self, env: Env, action: np.ndarray, noise: np.ndarray) -> np.ndarray:
        out = np.asarray(action, dtype=np.float64).copy()
        out[:6] = np.clip(out[:6] + noise, -1.0, 1.0)
        return out


@dataclass(frozen=True)
class JointPosition:
    """Absolute joint targets (rad) for the Panda's 7 joints, then the gripper command."""

    name: str = "joint_position"
    action_dim: int = 8
    gripper: int = JOINT_GRIPPER

    def robosuite_config(self) -> dict | None:
        # robosuite's composite config for the Panda (load_composite_controller_config(robot="Panda")
        # as it reads default_panda.json), with the arm's OSC_POSE part replaced; the gripper is
        # GRIP as under OSC_POSE.
        arm = {"type": "JOINT_POSITION", "input_type": "absolute", "kp": JOINT_KP, "damping_ratio": 1,
               "impedance_mode": "fixed", "kp_limits": [0, 300], "damping_ratio_limits": [0, 10],
               "qpos_limits": None, "interpolation": None, "ramp_ratio": 0.2, "gripper": {"type": "GRIP"}}
        return {"type": "BASIC", "body_parts": {"right": arm}}

    def robot_card(self) -> RobotCard:
        return RobotCard(action_kind="joint_position", names=(*JOINT_NAMES, "gripper"),
                         units=("rad",) * 7 + ("command",), grippers=("gripper",),
                         limits={**dict(zip(JOINT_NAMES, PANDA_JOINT_RANGE, strict=True)),
                                 "gripper": (-1.0, 1.0)})

    def task_card(self, base: TaskCard) -> TaskCard:
        safety = base.safety
        if safety is not None:  # the box and the force limit stay; the step bound is per joint, in rad
            safety = safety.model_copy(update={"max_delta": [*JOINT_MAX_STEP, 1.0]})
        robot = self.robot_card()
        return base.model_copy(update={
            "controller": self.name.upper(), "action_units": JOINT_UNITS, "action_frame": "joint space",
            "action_names": list(robot.names), "robot_card": robot, "safety": safety})

    def projection(self, safety: SafetyCard, env: Env) -> Project:
        return JointProjection(safety, env)

    def hold(self, env: Env) -> np.ndarray:
        return np.append(env.joint_pos(), OPEN)

    def from_task(self, env: Env, osc: np.ndarray) -> np.ndarray:
        """The joint target that makes the OSC step ``osc`` (normalised, base frame) in one tick:
        current q + the damped least-squares joint step, plus a nullspace pull towards rest."""
        osc = np.asarray(osc, dtype=np.float64)
        jac = env.eef_jacobian()  # (6, 7)
        q = env.joint_pos()  # (7,)
        dq = _dls(jac, _twist(osc[:6]))
        null = np.eye(7) - np.linalg.pinv(jac) @ jac  # (7, 7)
        dq += null @ (NULLSPACE_GAIN * (env.rest_qpos() - q))
        return np.append(q + dq, osc[OSC_GRIPPER])

    def perturb(self, env: Env, action: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """DART noise drawn in task space (normalised OSC units, so --noise means the same motion
        under either controller) and mapped through the same Jacobian as the label."""
        out = np.asarray(action, dtype=np.float64).copy()
        out[:7] += _dls(env.eef_jacobian(), _twist(noise))
        return out


def _twist(osc6: np.ndarray) -> np.ndarray:
    """(6,) normalised OSC pose delta -> (m, m, m, rad, rad, rad) displacement of one step."""
    return np.concatenate([np.asarray(osc6[:3]) * POS_SCALE, np.asarray(osc6[3:6]) * ROT_SCALE])


def _dls(jac: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(7,) joint step whose eef displacement is closest to ``twist`` (damped least squares)."""
    return jac.T @ np.linalg.solve(jac @ jac.T + DLS_DAMPING**2 * np.eye(6), twist)


class JointProjection:
    """The safety projection in joint space: the same workspace box, a per-joint step bound.

    Rules, in this order: the joint step (target − current q) is scaled down so that its one-step
    end-effector displacement (Jacobian × step) stays inside the box (never further outward when
    already outside); each joint's step is clipped to ``max_delta`` (rad); the target is clipped
    to the joint's range; the gripper to ``|g| ≤ max_delta[7]``. A non-finite target holds that
    joint where it is. Dimensions no rule changed are sent exactly as proposed.
    """

    def __init__(self, safety: SafetyCard, env: Env):
        self.lo = np.asarray(safety.workspace_lo, dtype=np.float64)  # (3,)
        self.hi = np.asarray(safety.workspace_hi, dtype=np.float64)  # (3,)
        self.max_delta = np.asarray(safety.max_delta, dtype=np.float64)  # (8,)
        if self.max_delta.shape != (8,):
            raise ValueError(f"a joint-space safety card needs 8 max_delta values, got {len(self.max_delta)}")
        self.range = np.asarray(PANDA_JOINT_RANGE, dtype=np.float64)  # (7, 2)
        self.env = env

    def __call__(self, action: np.ndarray, eef_pos: np.ndarray) -> tuple[np.ndarray, bool]:
        """(sent action (8,) float32, whether it differs from the proposal)."""
        proposal = np.asarray(action, dtype=np.float32)
        if proposal.shape != (8,):
            raise ValueError(f"action must have shape (8,), got {proposal.shape}")
        q = self.env.joint_pos()
        a = proposal.astype(np.float64)
        a[:7] = np.where(np.isfinite(a[:7]), a[:7], q)
        a[7] = a[7] if np.isfinite(a[7]) else 0.0
        step = a[:7] - q
        dp = self.env.eef_jacobian()[:3] @ step  # (3,) m, predicted eef displacement
        room = np.where(dp > 0, np.maximum(self.hi - eef_pos, 0.0), np.maximum(eef_pos - self.lo, 0.0))
        with np.errstate(divide="ignore"):
            scale = float(np.min(np.where(np.abs(dp) > 1e-12, room / np.abs(dp), np.inf), initial=1.0))
        step = np.clip(step * min(scale, 1.0), -self.max_delta[:7], self.max_delta[:7])
        target = np.clip(q + step, self.range[:, 0], self.range[:, 1])
        sent = proposal.copy()
        moved = ~np.isclose(target, a[:7], rtol=0.0, atol=1e-9) | ~np.isfinite(proposal[:7])
        sent[:7] = np.where(moved, target.astype(np.float32), proposal[:7])
        sent[7] = np.float32(np.clip(a[7], -self.max_delta[7], self.max_delta[7]))
        return sent, bool(np.any(sent != proposal))  # a non-finite proposal never equals what is sent


CONTROLLERS: dict[str, Controller] = {c.name: c for c in (OscPose(), JointPosition())}
DEFAULT = "osc_pose"


def get_controller(name: str | None) -> Controller:
    """The controller named ``name`` (--controller, or a task card's robosuite name); None: OSC."""
    key = (name or DEFAULT).lower()
    if key not in CONTROLLERS:
        raise UsageError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[key]
