"""The simulator as ilgate uses it: one robosuite task, its safety projection and its features.

``SimEnv`` is shared by ``ilgate collect`` and the simulation gates, so a checkpoint is
evaluated through exactly the projection, feature layout and success rule it was trained on.
Observations returned here are the *true* ones; ``apply_bias`` makes the observed ones.
Experts may read the true state through the accessors below; policies never should.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import CameraCard, TaskCard
from ilgate.sim import tasks
from ilgate.sim.cameras import CameraRenderer, CameraSpec, camera_cards, specs_of
from ilgate.sim.controllers import Controller, get_controller
from ilgate.sim.tasks import SCENES, Task

CONSTRUCTION_SEED = 0
SETTLE_STEPS = 3  # the object is dropped from a few mm at reset and lands within ~3 steps
CONTACT_EVERY = 5  # substeps (2 ms each) between contact-force samples; 25 substeps a step


@dataclass(frozen=True)
class StepResult:
    obs: dict[str, np.ndarray]  # true (unbiased) features after the step
    sent_action: np.ndarray  # (A,) what reached the controller (A: the controller's action_dim)
    projection_active: bool  # sent_action differs from the proposal
    contact_force: float  # N, max contact normal force on robot or object, sampled every 10 ms of the step
    success: bool
    done: bool  # success, or the horizon was reached


def apply_bias(obs: dict[str, np.ndarray], task_card: TaskCard, epoch: str) -> dict[str, np.ndarray]:
    """The observation a sensor calibrated in ``epoch`` reports: true value + the epoch's bias."""
    if epoch not in task_card.calibration_bias:
        raise UsageError(f"unknown calibration epoch {epoch!r}; the task card has "
                         f"{', '.join(sorted(task_card.calibration_bias)) or 'none'}")
    bias = task_card.calibration_bias[epoch]
    out = dict(obs)
    for key, vec in bias.items():
        if key in out:
            out[key] = (np.asarray(out[key], dtype=np.float32) + np.asarray(vec, dtype=np.float32))
    return out


def _suite():
    # Imported here so that commands which never simulate do not pay for it.
    os.environ.setdefault("MUJOCO_GL", "egl")
    if "robosuite" not in sys.modules:
        # At import robosuite warns about optional parts ilgate never uses (private macro file,
        # robosuite_models, mink IK for GR1), six lines twice over. Its console handler is
        # built during the import, so it is pointed at a null stream; ERROR lines still reach
        # the root logger (level set below).
        rs_log = logging.getLogger("robosuite_logs")
        rs_log.propagate = False  # and not echoed by a root handler someone else configured
        with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
            import robosuite  # noqa: F401
        rs_log.propagate = True
    import robosuite

    # robosuite logs an INFO line ("Loading controller configuration") for every environment made.
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    return robosuite


def task_card(task: str | Task, controller: str | Controller | None = None) -> TaskCard:
    """The task card of ``task``'s data in ``controller``'s action space (default OSC_POSE)."""
    task = tasks.get_task(task) if isinstance(task, str) else task
    return controller_of(controller).task_card(task.task_card())


def controller_of(controller: str | Controller | None) -> Controller:
    return get_controller(controller) if controller is None or isinstance(controller, str) else controller


class SimEnv:
    """One robosuite environment of ``task`` in ``scene`` under ``controller`` (a name from
    ``ilgate.sim.controllers``, or a task card's ``controller``; default OSC_POSE);
    ``reset(seed)`` fixes the placement."""

    def __init__(self, task: str | Task, seed: int, *, scene: str = "default", horizon: int | None = None,
                 controller: str | Controller | None = None, cameras: Sequence[CameraSpec | CameraCard] = ()):
        self.task: Task = tasks.get_task(task) if isinstance(task, str) else task
        if scene not in SCENES:
            raise UsageError(f"unknown scene {scene!r}; choose one of {', '.join(SCENES)}")
        self.controller = controller_of(controller)
        self.scene, self.seed = scene, int(seed)
        self.horizon = int(horizon or self.task.horizon)
        self.cameras = [c if isinstance(c, CameraSpec) else specs_of([c])[0] for c in cameras]
        self.task_card: TaskCard = task_card(self.task, self.controller)
        if self.cameras:
            self.task_card = self.task_card.model_copy(update={"cameras": camera_cards(self.cameras)})
        config = self.controller.robosuite_config()
        self.raw = _suite().make(
            self.task.env_name, robots="Panda", has_renderer=False, has_offscreen_renderer=False,
            **({} if config is None else {"controller_configs": config}),
            use_camera_obs=False, control_freq=tasks.FPS, horizon=10 * self.horizon, ignore_done=True,
            hard_reset=False,  # a hard reset rebuilds the model each episode: 10x slower resets
            table_friction=(SCENES[scene].table_friction, 0.005, 0.0001),
            # Fixed: robosuite also draws the model itself (Lift's cube size) at construction;
            # a constant keeps an episode a function of (task, scene, reset seed) alone.
            seed=CONSTRUCTION_SEED,
        )
        self.task.sampler.shift(self.raw.placement_initializer, SCENES[scene])
        self._model, self._data = self.raw.sim.model._model, self.raw.sim.data._data
        # Frames are drawn once per control tick, after the physics, for the cameras asked for only.
        self._renderer = CameraRenderer(self._model, self.cameras) if self.cameras else None
        self._robot = self.raw.robots[0]
        self._eef_site = self._robot.eef_site_id["right"]
        self._joint_qpos = np.asarray(self._robot._ref_joint_pos_indexes)
        self._joint_dofs = np.asarray(self._robot._ref_joint_vel_indexes)
        self._rest_qpos = np.asarray(self._robot.init_qpos, dtype=np.float64)
        self._object = self.task.object_model(self.raw)
        self._object_body = self._model.body(self._object.root_body).id
        self._relevant = self._relevant_geoms()
        # _contact_force_now reads the normal force as the first constraint row of a contact,
        # which holds for elliptic friction cones only (robosuite's setting; pyramidal differs).
        if self._model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:
            raise RuntimeError(
                f"{self.task.env_name}: expected elliptic friction cones, got {self._model.opt.cone}"
            )
        if self.task_card.safety is None:
            raise RuntimeError(f"task {self.task.name!r} has no safety card to project actions with")
        self.project = self.controller.projection(self.task_card.safety, self)
        self._force_max = 0.0
        self._substep = 0
        # robosuite calls _update_observables after every physics substep (25 per control step);
        # hooking it there makes the contact force a max over the step, not one sample at its
        # end. Every CONTACT_EVERY-th substep suffices: MuJoCo's contacts respond on a 20 ms
        # time constant (solref default), and sampling all 25 costs ~3 % of the stepping time.
        update = self.raw._update_observables

        def update_and_sample(force=False):
            update(force)
            self._substep += 1
            if self._substep % CONTACT_EVERY == 0:
                self._force_max = max(self._force_max, self._contact_force_now())

        self.raw._update_observables = update_and_sample
        self.t = 0
        self.init_bin = ""
        self._obs: dict | None = None
        self._in_force: np.ndarray | None = None

    # -- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode; the same seed gives the same placement and initial arm pose."""
        if seed is not None:
            self.seed = int(seed)
        self.task.sampler.rewind(self.raw, self.seed)
        raw_obs = self.raw.reset()
        hold = self.controller.hold(self)
        for _ in range(SETTLE_STEPS):
            raw_obs, *_ = self.raw.step(hold)
        self._in_force = hold
        self.t = 0
        self._obs = self._observe(raw_obs)
        self.init_bin = self.task.sampler.bin_of(self.object_pos()[:2])
        return self._obs

    def step(self, action) -> StepResult:
        if self._obs is None:
            raise RuntimeError("SimEnv.step called before reset")
        sent, active = self.project(action, self.eef_pos())
        self._force_max, self._substep = 0.0, 0
        raw_obs, *_ = self.raw.step(sent.astype(np.float64))
        self.t += 1
        self._obs = self._observe(raw_obs)
        success = self.success()
        return StepResult(obs=self._obs, sent_action=sent, projection_active=active,
                          contact_force=float(self._force_max), success=success,
                          done=success or self.t >= self.horizon)

    def _observe(self, raw_obs) -> dict[str, np.ndarray]:
        obs = self.task.features(raw_obs, self.eef_vel())
        if self._renderer is not None:
            obs.update(self._renderer.render(self._data))  # observation.images.<name>: (H, W, 3) uint8
        return obs

    def from_task_space(self, osc: np.ndarray) -> np.ndarray:
        """A task-space decision (a normalised OSC_POSE proposal) as this controller's action."""
        return self.controller.from_task(self, osc)

    def command_in_force(self) -> np.ndarray:
        """(A,) the command the controller holds when an episode starts (after ``reset``): the
        settle command, zero motion with the gripper open (OSC_POSE) or the joint positions at
        reset with the gripper open (JOINT_POSITION, an absolute mode's executor needs it)."""
        if self._in_force is None:
            raise RuntimeError("SimEnv.command_in_force called before reset")
        return self._in_force.copy()

    def success(self) -> bool:
        """The task's success rule, on the true state."""
        return self.task.success(self)

    def close(self) -> None:
        """Drop the simulator. Not robosuite's close(): it forces a full gc.collect(), which
        with torch and lerobot loaded costs ~0.5 s a call here; the references go either way."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self.raw is not None:
            self.raw._update_observables = None  # break the hook's cycle back to self
            self.raw = self._model = self._data = self._obs = self._object = None

    @property
    def obs(self) -> dict[str, np.ndarray]:
        return self._obs

    # -- true state, for the task's rules and its scripted expert (tasks.TrueState) ----------
    def eef_pos(self) -> np.ndarray:
        return self._data.site_xpos[self._eef_site].copy()

    def eef_rot(self) -> np.ndarray:
        return self._data.site_xmat[self._eef_site].reshape(3, 3).copy()

    def eef_vel(self) -> np.ndarray:
        """m/s, world frame (linear velocity of the grip site)."""
        return np.asarray(self.raw.sim.data.get_site_xvelp(self._model.site(self._eef_site).name))

    def gripper_width(self) -> float:
        q = self._data.qpos[self._robot._ref_gripper_joint_pos_indexes["right"]]
        return float(q[0] - q[1])

    def gripper_vel(self) -> np.ndarray:
        """m/s of the two finger joints (robosuite's robot0_gripper_qvel)."""
        return self._data.qvel[self._robot._ref_gripper_joint_vel_indexes["right"]].copy()

    def joint_pos(self) -> np.ndarray:
        return self._data.qpos[self._joint_qpos].copy()

    def rest_qpos(self) -> np.ndarray:
        """(7,) rad, the robot model's nominal initial joint position (a reset adds robosuite's noise)."""
        return self._rest_qpos.copy()

    def eef_jacobian(self) -> np.ndarray:
        """(6, 7): d(grip site position (m), orientation (rad)) / d(arm joints), world frame."""
        jacp = np.zeros((3, self._model.nv))
        jacr = np.zeros((3, self._model.nv))
        mujoco.mj_jacSite(self._model, self._data, jacp, jacr, self._eef_site)
        return np.vstack([jacp[:, self._joint_dofs], jacr[:, self._joint_dofs]])

    def object_pos(self) -> np.ndarray:
        return self._data.xpos[self._object_body].copy()

    def object_rot(self) -> np.ndarray:
        return self._data.xmat[self._object_body].reshape(3, 3).copy()

    def body_pos(self, name: str) -> np.ndarray:
        return self._data.body(name).xpos.copy()

    def robosuite_success(self) -> bool:
        return bool(self.raw._check_success())

    def gripper_touches_object(self) -> bool:
        return bool(self.raw.check_contact(self._robot.gripper["right"], self._object))

    # -- contact ---------------------------------------------------------------------------
    def _relevant_geoms(self) -> np.ndarray:
        names = (
            list(self._robot.robot_model.contact_geoms)
            + list(self._robot.gripper["right"].contact_geoms)
            + list(self._object.contact_geoms)
        )
        mask = np.zeros(self._model.ngeom, dtype=bool)
        for name in names:
            mask[self._model.geom(name).id] = True
        return mask

    def _contact_force_now(self) -> float:
        d = self._data
        n = d.ncon
        if n == 0:
            return 0.0
        geom = d.contact.geom[:n]  # (n, 2)
        adr = d.contact.efc_address[:n]  # (n,) first constraint row = normal force (elliptic cones)
        mask = (self._relevant[geom[:, 0]] | self._relevant[geom[:, 1]]) & (adr >= 0)
        if not mask.any():
            return 0.0
        return float(d.efc_force[adr[mask]].max())


def make_env(task: str | Task, seed: int, *, scene: str = "default", horizon: int | None = None,
             controller: str | Controller | None = None,
             cameras: Sequence[CameraSpec | CameraCard] = ()) -> SimEnv:
    return SimEnv(task, seed, scene=scene, horizon=horizon, controller=controller, cameras=cameras)
