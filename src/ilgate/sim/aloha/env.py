"""lerobot's ALOHA simulation (gym-aloha, transfer-cube) as an environment ilgate can roll out in.

``AlohaSimEnv`` has the members of ``ilgate.sim.envs.SimEnv`` that the closed-loop rollout
(``gates.closed_loop``, ``gates.plant``) uses: ``reset(seed)`` -> observation dict, ``step(action)``
-> ``StepResult``, ``horizon``, ``init_bin``, ``command_in_force()``, ``task_card``, ``project``,
``close()``. Observations are keyed by release feature names: ``observation.state`` (14 float32,
gym-aloha's ``agent_pos``: per arm 6 joint positions (rad) + the normalised gripper opening) and
``observation.images.<camera>`` ((H, W, 3) uint8, the top camera by default). An action is 14
absolute joint targets in the same layout (gym-aloha's action).

The environment is built by lerobot's own factory, ``lerobot.envs.factory.make_env`` with
``AlohaEnv(task="AlohaTransferCube-v0")`` and one environment: a ``SyncVectorEnv`` whose single
gym-aloha ``AlohaEnv`` is unwrapped here, so the model, task, reward and reset are exactly the
ones lerobot evaluates ACT in. Two things are then done differently, both for cost:

- gym-aloha's task draws three 480x640 cameras (top, angle, front_close) on every step whatever
  size is asked (its ``observation_width/height`` only shape the declared space, and lerobot 0.6.1's
  ``AlohaEnv.gym_kwargs`` does not pass them on): ~0.4 s a step here. The task's observation is
  replaced by one camera at the chosen size, drawn by one reused ``mujoco.Renderer``.
- MuJoCo's shadow pass (a 4096² shadow map for this scene) is most of a frame's cost on the
  software rasteriser (llvmpipe): at 96x128, 67 ms with shadows and 16 ms without. Shadows are
  off by default (``shadows=True`` draws gym-aloha's look; the frames differ by ~1/255 on
  average).

``step`` runs the control step's physics substeps itself (gym-aloha's ``before_step``, the
substeps, ``after_step``, ``get_reward``: dm_control's ``Environment.step`` without its
observation) so that the contact force can be sampled between substeps, as ``SimEnv`` does.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard, TaskCard
from ilgate.release.robot import RobotCard
from ilgate.sim.envs import StepResult
from ilgate.sim.tasks.base import ACTION_KEY, STATE_KEY, InitSampler, grid

if TYPE_CHECKING:
    import mujoco

TASK = "aloha_transfer_cube"
GYM_TASK = "AlohaTransferCube-v0"  # lerobot's AlohaEnv.task; the gym id is gym_aloha/<this>
EE_SCENE = "bimanual_viperx_end_effector_transfer_cube.xml"  # gym-aloha's mocap variant (the expert's)
IMAGE_PREFIX = "observation.images."
DEFAULT_CAMERA = "top"
# 96x128 keeps 4:3 like gym-aloha's 480x640. A frame's cost is mostly fixed here (without shadows:
# ~16 ms at 96x128 and ~36 ms at 480x640 idle, 33 and 42 ms loaded), so the small size is for the
# data: 400-frame episodes a CPU can train on.
DEFAULT_HEIGHT, DEFAULT_WIDTH = 96, 128
CONTACT_EVERY = 1  # substeps (2 ms each) between contact-force samples: every one of the 10 a step
PHASES = ("approach", "grasp", "lift", "handover", "transferred")  # in task order; TransferCubePhase
INSTRUCTION = "Pick up the cube with the right arm and hand it over to the left arm."
# N, on the step's *filtered* contact force: the median over its 10 substeps of the largest contact
# normal force on an arm or the cube (``StepResult.contact_force``; the unfiltered per-substep maximum
# is ``AlohaSimEnv.peak_force``). The unfiltered force is no usable signal in this scene: over the
# scripted expert's replays (seeds 0-2, 1,200 steps) the median step reads 1.5 N but 112 steps exceed
# 500 N, with single-substep spikes up to 20.4 kN whenever fingers close on the cube or the two
# grippers meet (the cube's contact is as stiff as MuJoCo allows: solimp "2 1 0.01"), so robosuite's
# 50 N would count an event at every grasp. The median drops those one-substep impulses and keeps
# a force held for half a step: over the same replays its p50 is 1.3 N, p99 5.3 N, max 116.7 N
# (3 steps over 50 N, none over 150 N). The limit sits just above the expert's own largest held
# force, so the expert's episodes have no events and an event is a policy pressing harder, for longer,
# than the scripted demonstrations ever do (crushing the cube into the table, arms colliding).
# Measured with /work/e2e/aloha/force_probe.py (the replays, every substep sampled).
CONTACT_LIMIT = 150.0
# rad per control step (50 Hz) between a joint target and the joint's position. Measured over the
# scripted expert's replays of seeds 0-19: its largest gap is 0.53 rad (the right wrist passing its
# roll singularity on the way down to the cube; elsewhere < 0.25), so 0.6 rad leaves every scripted
# step unprojected and still stops a proposal jumping across a joint's range in one step. The
# gripper entries are normalised (0..1): their bound is the whole range.
MAX_JOINT_STEP = 0.6
# Spawn ranges of gym-aloha's sample_box_pose (utils.py): x in [0, 0.2], y in [0.4, 0.6] m; 2 x 2 bins.
SAMPLER = InitSampler(spawn="cube x in [0.0, 0.2] m, y in [0.4, 0.6] m (gym-aloha's sample_box_pose)",
                      bins=grid([0.0, 0.1, 0.2], [0.4, 0.5, 0.6]))


def gym_aloha_modules():
    """gym-aloha's constants, end-effector tasks, utils and joint-space tasks, imported on first use
    (commands that never simulate do not pay for dm_control); EGL for headless rendering."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gym_aloha  # noqa: F401  (registers the gym ids, so lerobot's factory finds them)
    from gym_aloha import constants, utils
    from gym_aloha.tasks import sim, sim_end_effector

    return constants, sim_end_effector, utils, sim


def image_key(camera: str) -> str:
    return IMAGE_PREFIX + camera


@dataclass(frozen=True)
class Camera:
    """One camera stream: the model's camera name and the frame size (height x width)."""

    name: str = DEFAULT_CAMERA
    height: int = DEFAULT_HEIGHT
    width: int = DEFAULT_WIDTH

    def __post_init__(self):
        for what, v in (("height", self.height), ("width", self.width)):
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v <= 0:
                raise UsageError(f"camera {self.name!r}: {what} must be a positive number of pixels, "
                                 f"got {v!r}")

    @property
    def key(self) -> str:
        return image_key(self.name)


class TransferCubePhase:
    """The evaluator's phase, from where the cube and the two grippers are: the same for any driver.

    gym-aloha's reward level (which finger geom touches the cube) is not a usable phase: it reads
    0 for tens of steps while the cube is held, whenever only the other finger touches it
    (measured on seed 0: reward 0 at steps 258-286 with the cube 22 cm up between both grippers).
    The rule here: the cube on the table is ``grasp`` with the right gripper at it, else
    ``approach``; lifted, it is ``handover`` with both grippers at it, ``transferred`` with only the
    left, ``lift`` with only the right, ``approach`` with neither (dropped). A gripper is "at" the
    cube when the midpoint of its two finger links is within ``NEAR`` of the cube's centre.

    The members of ``ilgate.sim.tasks.StatePhase`` that ``gates.plant.SimPlant`` calls (``reset``,
    ``phase``), over ``AlohaSimEnv`` instead of robosuite's ``TrueState``; a phase the release's
    card lacks reads as its first, as there."""

    NEAR = 0.095  # m; measured holding the cube: 0.078-0.089 (right), 0.055-0.058 (left); 0.108 above it
    LIFTED = 0.01  # m above resting on the table (the cube's centre at its half-height)

    def __init__(self, phases: Sequence[str] = PHASES):
        self.phases = list(phases) or ["task"]

    def reset(self, env: AlohaSimEnv) -> None:
        pass  # the rule reads the current poses only

    def phase(self, env: AlohaSimEnv) -> str:
        name = self.rule(env)
        return name if name in self.phases else self.phases[0]

    def rule(self, env: AlohaSimEnv) -> str:
        box = env.object_pos()
        left, right = (float(np.linalg.norm(env.grip_point(s) - box)) < self.NEAR for s in ("left", "right"))
        if box[2] < env.box_half_height + self.LIFTED:
            return "grasp" if right else "approach"
        if left:
            return "handover" if right else "transferred"
        return "lift" if right else "approach"


class AlohaSimEnv:
    """gym-aloha's transfer-cube scene, made by lerobot's env factory; ``reset(seed)`` places the
    cube as gym-aloha does for that seed (``sample_box_pose(seed)``)."""

    def __init__(self, seed: int = 0, *, camera: Camera | None = None, horizon: int | None = None,
                 shadows: bool = False):
        from lerobot.envs.configs import AlohaEnv
        from lerobot.envs.factory import make_env

        self.camera = camera or Camera()
        constants, _, self._utils, self._sim = gym_aloha_modules()
        self.cfg = AlohaEnv(task=GYM_TASK, **({} if horizon is None else {"episode_length": int(horizon)}))
        if self.cfg.episode_length <= 0:
            raise UsageError(f"horizon must be a positive number of steps, got {self.cfg.episode_length}")
        self.horizon = int(self.cfg.episode_length)
        self._vec = make_env(self.cfg, n_envs=1)[self.cfg.type][0]
        self._gym = self._vec.envs[0].unwrapped  # gym_aloha.env.AlohaEnv
        self._control = self._gym._env  # dm_control's control.Environment
        self.physics, self._task = self._control.physics, self._control.task
        model = self.physics.model
        cameras = [model.id2name(i, "camera") for i in range(model.ncam)]
        if self.camera.name not in cameras:
            raise UsageError(f"unknown camera {self.camera.name!r}; the ALOHA scene has {', '.join(cameras)}")
        max_w, max_h = int(model.ptr.vis.global_.offwidth), int(model.ptr.vis.global_.offheight)
        if self.camera.width > max_w or self.camera.height > max_h:
            raise UsageError(f"camera {self.camera.name!r}: {self.camera.height}x{self.camera.width} "
                             f"exceeds the scene's offscreen buffer ({max_h}x{max_w})")
        if round(1.0 / constants.DT) != self.cfg.fps:
            raise RuntimeError(f"gym-aloha steps at {1 / constants.DT:g} Hz, "
                               f"lerobot's AlohaEnv says {self.cfg.fps}")
        self.fps = int(self.cfg.fps)
        self.n_substeps = int(round(constants.DT / self.physics.timestep()))
        self._norm_gripper = constants.normalize_puppet_gripper_position
        self.joint_names = list(constants.JOINTS)  # gym-aloha's agent_pos order
        self.action_names = list(constants.ACTIONS)
        self._shadows = bool(shadows)
        self._renderer: mujoco.Renderer | None = None  # made on first draw (an EGL context per environment)
        # gym-aloha's reset() asks the task for an observation: one camera at our size, not three.
        self._task.get_observation = self._task_observation
        self._relevant = self._relevant_geoms()
        self._box_adr = int(model.jnt_qposadr[model.name2id("red_box_joint", "joint")])
        self.box_half_height = float(model.geom_size[model.name2id("red_box", "geom")][2])
        self._fingers = {side: [model.name2id(f"vx300s_{side}/{finger}_finger_link", "body")
                                for finger in ("left", "right")] for side in ("left", "right")}
        self.task_card: TaskCard = self._card()
        self.project = self._project
        self.seed, self.t, self.init_bin = int(seed), 0, ""
        self._obs: dict[str, np.ndarray] | None = None
        self._in_force: np.ndarray | None = None
        self._force_max = 0.0
        self.peak_force = 0.0

    # -- episode ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start an episode; the same seed gives the same cube pose (gym-aloha's own seeding)."""
        if seed is not None:
            self.seed = int(seed)
        raw, _info = self._gym.reset(seed=self.seed)
        self.t = 0
        self._in_force = self._targets_of_ctrl()
        self._obs = self._features(raw["agent_pos"], raw["pixels"][self.camera.name])
        self.init_bin = SAMPLER.bin_of(self.box_pose()[:2])
        return self._obs

    def step(self, action) -> StepResult:
        if self._obs is None:
            raise RuntimeError("AlohaSimEnv.step called before reset")
        sent, active = self.project(action)
        physics = self.physics
        self._task.before_step(sent.astype(np.float64), physics)
        samples = []
        for k in range(self.n_substeps):
            physics.step()
            if (k + 1) % CONTACT_EVERY == 0:
                samples.append(self._contact_force_now())
        self.peak_force = float(max(samples))  # unfiltered: single-substep impulses included
        self._force_max = float(np.median(samples))  # the filtered force the card's limit is on
        self._task.after_step(physics)
        self._in_force = sent.astype(np.float64)
        self.t += 1
        self._obs = self._features(self._task.get_qpos(physics), self.render())
        success = self.success()
        return StepResult(obs=self._obs, sent_action=sent, projection_active=active,
                          contact_force=float(self._force_max), success=success,
                          done=success or self.t >= self.horizon)

    def command_in_force(self) -> np.ndarray:
        """(14,) the joint targets the actuators hold after ``reset`` (gym-aloha's start pose,
        grippers normalised); an absolute action space holds it until the first chunk runs."""
        if self._in_force is None:
            raise RuntimeError("AlohaSimEnv.command_in_force called before reset")
        return self._in_force.copy()

    def reward_level(self) -> int:
        """gym-aloha's transfer-cube reward now (0..4, from the cube's contacts)."""
        return int(self._task.get_reward(self.physics))

    def success(self) -> bool:
        return self.reward_level() == int(self._task.max_reward)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()  # explicitly: at interpreter exit EGL's own teardown is gone
            self._renderer = None
        if self._vec is not None:
            self._vec.close()
            self._vec = self._gym = self._control = self.physics = self._task = self._obs = None

    @property
    def obs(self) -> dict[str, np.ndarray] | None:
        return self._obs

    # -- true state (the phase rule, tests) -------------------------------------------------
    def box_pose(self) -> np.ndarray:
        """(7,) the cube's position (m) and wxyz orientation, world frame."""
        return self.physics.data.qpos[self._box_adr:self._box_adr + 7].copy()

    def object_pos(self) -> np.ndarray:
        return self.box_pose()[:3]

    def grip_point(self, side: str) -> np.ndarray:
        """(3,) m, the midpoint of the ``side`` ("left" / "right") gripper's two finger links."""
        return np.asarray(self.physics.data.xpos[self._fingers[side]]).mean(axis=0)

    def joint_pos(self) -> np.ndarray:
        """(14,) gym-aloha's agent_pos: joint positions (rad), grippers normalised."""
        return np.asarray(self._task.get_qpos(self.physics), dtype=np.float64)

    # -- drawing -----------------------------------------------------------------------------
    def render(self) -> np.ndarray:
        """(H, W, 3) uint8, the camera's frame of the current state (row 0 at the top)."""
        import mujoco

        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.physics.model.ptr, height=self.camera.height,
                                                 width=self.camera.width)
            except Exception as exc:  # no GL context: mujoco read MUJOCO_GL when it was first imported
                raise UsageError(f"cannot render offscreen (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} when "
                                 f"mujoco was imported; set MUJOCO_GL=egl before anything imports it): "
                                 f"{' '.join(str(exc).split())[:200]}") from exc
        r = self._renderer
        assert r is not None
        r.update_scene(self.physics.data.ptr, camera=self.camera.name)
        if not self._shadows:
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return r.render().copy()

    def _task_observation(self, physics) -> dict:
        """What gym-aloha's reset reads of the task's observation, with our one camera."""
        return {"qpos": self._task.get_qpos(physics), "qvel": self._task.get_qvel(physics),
                "env_state": self._task.get_env_state(physics), "images": {self.camera.name: self.render()}}

    def _features(self, qpos, image) -> dict[str, np.ndarray]:
        return {STATE_KEY: np.asarray(qpos, dtype=np.float32),  # (14,) joint_names
                self.camera.key: np.asarray(image, dtype=np.uint8)}  # (H, W, 3)

    # -- the action ---------------------------------------------------------------------------
    def _targets_of_ctrl(self) -> np.ndarray:
        """(14,) the actuators' current targets as an action (finger pairs -> normalised gripper)."""
        c = np.asarray(self.physics.data.ctrl, dtype=np.float64)  # (16,): per arm 6 joints + 2 fingers
        return np.concatenate([c[:6], [self._norm_gripper(c[6])], c[8:14], [self._norm_gripper(c[14])]])

    def _limits(self) -> np.ndarray:
        """(14, 2) the range each action entry may take: the arm actuators' control ranges (rad),
        the grippers' normalised command [0, 1] (0 closed, 1 open)."""
        rng = np.asarray(self.physics.model.actuator_ctrlrange, dtype=np.float64)  # (16, 2)
        g = np.array([[0.0, 1.0]])
        return np.concatenate([rng[:6], g, rng[8:14], g])

    def _project(self, action, eef_pos=None) -> tuple[np.ndarray, bool]:
        """(sent (14,) float32, whether it differs): each target within ``max_delta`` of the joint's
        position and inside its range; a non-finite entry holds that joint where it is. No
        workspace box is enforced here (the card's box says where the grippers work)."""
        proposal = np.asarray(action, dtype=np.float32).reshape(-1)
        if proposal.shape != (14,):
            raise UsageError(f"an ALOHA action has 14 joint targets, got shape {proposal.shape}")
        q = self.joint_pos()
        a = np.where(np.isfinite(proposal), proposal.astype(np.float64), q)
        bound = np.asarray(self.task_card.safety.max_delta, dtype=np.float64)  # type: ignore[union-attr]
        lim = self._limits()
        target = np.clip(np.clip(a, q - bound, q + bound), lim[:, 0], lim[:, 1])
        # Compared as sent (float32): a target at a range's end (the IK reaches ±3.14158 on the wrist
        # rolls) rounds past it in float32, and clipping that back is no projection.
        sent = target.astype(np.float32)  # (14,)
        return sent, bool(np.any(sent != proposal))  # a non-finite proposal never equals what is sent

    # -- contact ---------------------------------------------------------------------------
    def _relevant_geoms(self) -> np.ndarray:
        """Geoms of both arms and of the cube (bodies whose root is an arm's base or the box)."""
        m = self.physics.model
        roots = {m.name2id(n, "body") for n in ("vx300s_left", "vx300s_right", "box")}
        return np.isin(np.asarray(m.body_rootid)[np.asarray(m.geom_bodyid)], sorted(roots))

    def _contact_force_now(self) -> float:
        """N, the largest contact normal force on an arm or the cube (mj_contactForce: this scene
        uses pyramidal friction cones, where the normal is not one constraint row)."""
        import mujoco

        m, d = self.physics.model.ptr, self.physics.data.ptr
        best, f = 0.0, np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            if c.efc_address >= 0 and (self._relevant[c.geom1] or self._relevant[c.geom2]):
                mujoco.mj_contactForce(m, d, i, f)
                best = max(best, float(f[0]))
        return best

    # -- the task card -----------------------------------------------------------------------
    def _card(self) -> TaskCard:
        lim = self._limits()
        units = ["1, normalised gripper (0 closed, 1 open)" if n.endswith("gripper") else "rad"
                 for n in self.joint_names]
        m, table = self.physics.model, self.physics.model.name2id("table", "geom")
        aabb = np.asarray(m.geom_aabb[table])  # (6,) centre and half-sizes in the geom's (unrotated) frame
        centre, half = np.asarray(self.physics.data.geom_xpos[table]) + aabb[:3], aabb[3:]
        robot = RobotCard(
            action_kind="joint_position", names=tuple(self.action_names),
            units=tuple("normalised" if n.endswith("gripper") else "rad" for n in self.action_names),
            grippers=tuple(n for n in self.action_names if n.endswith("gripper")),
            limits={n: (float(lo), float(hi)) for n, (lo, hi) in zip(self.action_names, lim, strict=True)})
        return TaskCard(
            task=TASK, env_name=f"{self.cfg.package_name}/{GYM_TASK}", robot="aloha",
            controller="JOINT_POSITION",
            fps=self.fps, horizon=self.horizon, action_key=ACTION_KEY, action_semantics="proposal",
            action_units="absolute joint targets: per arm 6 joints (rad) then the gripper, normalised "
                         "(0 closed, 1 open); left arm first",
            action_frame="joint space", action_names=list(self.action_names), state_key=STATE_KEY,
            env_state_key=None, observation_layout={STATE_KEY: list(self.joint_names)},
            observation_units={STATE_KEY: units}, phases=list(PHASES), label_sources=["demo"],
            calibration_bias={"cal0": {}}, init_bins=dict(SAMPLER.bins),
            # The box: over the table's footprint, from its surface up to 0.5 m (reported, not projected).
            safety=SafetyCard(workspace_lo=[float(centre[0] - half[0]), float(centre[1] - half[1]), 0.0],
                              workspace_hi=[float(centre[0] + half[0]), float(centre[1] + half[1]), 0.5],
                              max_delta=[1.0 if n.endswith("gripper") else MAX_JOINT_STEP
                                         for n in self.action_names],
                              contact_force_limit=CONTACT_LIMIT),
            robot_card=robot,
        )


def make_env(seed: int = 0, *, camera: Camera | None = None, horizon: int | None = None,
             shadows: bool = False) -> AlohaSimEnv:
    return AlohaSimEnv(seed, camera=camera, horizon=horizon, shadows=shadows)


__all__ = ["DEFAULT_CAMERA", "DEFAULT_HEIGHT", "DEFAULT_WIDTH", "PHASES", "TASK", "AlohaSimEnv", "Camera",
           "TransferCubePhase", "gym_aloha_modules", "image_key", "make_env"]
