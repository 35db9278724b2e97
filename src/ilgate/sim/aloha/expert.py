"""The scripted transfer-cube expert: ACT's end-effector plan, turned into joint targets to replay.

ACT's authors (Zhao et al. 2023, tonyzhaozh/act: scripted_policy.py, record_sim_episodes.py)
script ALOHA's transfer-cube task in the *end-effector* variant of the scene, where each gripper
is welded to a mocap body: both mocap bodies follow piecewise-linear waypoint paths computed once
from the cube's initial pose (the right arm approaches, descends, closes on the cube and carries
it to a meeting point; the left arm meets it there and closes, the right one opens and withdraws).
The joint positions that result, with each gripper entry replaced by its normalised command, are
the 14 absolute joint targets then replayed in the joint-space scene (the one a policy is
evaluated in) from the same cube pose. The replay is the recorded episode; its success is
gym-aloha's reward reaching 4 (the left gripper holds the cube off the table).

The waypoints here are ACT's (same times, offsets and orientations). What differs is how a mocap
path becomes joint positions: ACT lets the weld pull the arms through the physics; here each
step's mocap pose is solved for by inverse kinematics (``ArmIK``) against the same weld offsets,
because under MuJoCo 3.9 the soft weld lags and mis-orients the grippers (see ``ArmIK``). The
plan costs no rendering and about 1 s an episode of 400 steps here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilgate.sim.aloha.env import EE_SCENE, gym_aloha_modules

EPISODE_STEPS = 400  # ACT's episode_len for sim_transfer_cube_scripted; the waypoints end here
MEET = np.array([0.0, 0.5, 0.25])  # m, world frame: where the cube changes hands, above the table centre
PICK_TILT_DEG = -60.0  # the right gripper's pitch about its y axis when it picks the cube from above
# Damped least squares, warm-started from the previous step. The damping keeps the right wrist's
# two roll joints from swinging where their axes line up on the way down to the cube: at 1e-3 they
# jumped up to 1.4 rad in one step (seeds 4, 9, 16, 18); at 0.05 the largest step of any joint over
# seeds 0-19 is 0.31 rad (most seeds < 0.2), for a gripper-link error of at most 3.5 mm.
IK_ITERS, IK_TOL, IK_DAMPING = 100, 1e-5, 0.05


@dataclass(frozen=True)
class Waypoint:
    t: int  # control step at which the gripper reaches this pose
    xyz: np.ndarray  # (3,) m, mocap position (world frame)
    quat: np.ndarray  # (4,) mocap orientation (w, x, y, z)
    gripper: float  # normalised command: 0 closed, 1 open


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import mujoco

    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def _axis_quat(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    import mujoco

    out = np.zeros(4)
    mujoco.mju_axisAngle2Quat(out, np.asarray(axis, dtype=np.float64), np.deg2rad(degrees))
    return out


def plan(box_xyz: np.ndarray, left_start: np.ndarray, right_start: np.ndarray) -> dict[str, list[Waypoint]]:
    """Both grippers' waypoints for the cube at ``box_xyz``; ``*_start`` are the mocap poses at
    reset (xyz + wxyz quaternion, (7,)). ACT's transfer-cube timing and offsets."""
    pick = _quat_mul(right_start[3:], _axis_quat((0.0, 1.0, 0.0), PICK_TILT_DEG))
    meet_left = _axis_quat((1.0, 0.0, 0.0), 90.0)  # the left gripper turned to face the right one
    level = np.array([1.0, 0.0, 0.0, 0.0])
    box = np.asarray(box_xyz, dtype=np.float64)
    m = MEET
    left = [
        Waypoint(0, left_start[:3], left_start[3:], 0.0),  # still
        Waypoint(100, m + [-0.1, 0, -0.02], meet_left, 1.0),  # towards the meeting point, opening
        Waypoint(260, m + [0.02, 0, -0.02], meet_left, 1.0),  # around the cube held by the right gripper
        Waypoint(310, m + [0.02, 0, -0.02], meet_left, 0.0),  # close on it
        Waypoint(360, m + [-0.1, 0, -0.02], level, 0.0),  # carry it away to the left
        Waypoint(EPISODE_STEPS, m + [-0.1, 0, -0.02], level, 0.0),  # hold
    ]
    right = [
        Waypoint(0, right_start[:3], right_start[3:], 0.0),  # still
        Waypoint(90, box + [0, 0, 0.08], pick, 1.0),  # above the cube, opening
        Waypoint(130, box + [0, 0, -0.015], pick, 1.0),  # down around it
        Waypoint(170, box + [0, 0, -0.015], pick, 0.0),  # close
        Waypoint(200, m + [0.05, 0, 0], pick, 0.0),  # lift it towards the meeting point
        Waypoint(220, m, pick, 0.0),  # at the meeting point
        Waypoint(310, m, pick, 1.0),  # open once the left gripper has closed
        Waypoint(360, m + [0.1, 0, 0], pick, 1.0),  # withdraw to the right
        Waypoint(EPISODE_STEPS, m + [0.1, 0, 0], pick, 1.0),  # hold
    ]
    return {"left": left, "right": right}


def pose_at(path: list[Waypoint], t: int) -> np.ndarray:
    """(8,) mocap xyz, quaternion and gripper command at step ``t``: linear between waypoints
    (the quaternion too, as ACT does; MuJoCo normalises a mocap quaternion before using it)."""
    if t >= path[-1].t:
        w = path[-1]
        return np.concatenate([w.xyz, w.quat, [w.gripper]])
    i = max(k for k, w in enumerate(path) if w.t <= t)
    a, b = path[i], path[i + 1]
    f = (t - a.t) / (b.t - a.t)
    return np.concatenate([a.xyz + (b.xyz - a.xyz) * f, a.quat + (b.quat - a.quat) * f,
                           [a.gripper + (b.gripper - a.gripper) * f]])


class ArmIK:
    """Joint positions of one arm that put its gripper link where its mocap weld would hold it.

    gym-aloha's end-effector scene drives each gripper by a soft weld to a mocap body. Under
    MuJoCo 3.9 that weld, against the arm joints' friction loss (30-60 N m), lags the mocap by
    up to 6 cm and tilts the gripper well short of the asked orientation (measured here: the
    right gripper pushes the cube away on seeds 0-2, reward 0). The plan is therefore followed
    kinematically: each step's mocap pose is turned into the gripper-link pose the weld defines
    (its relative pose, read from the compiled model) and solved for by damped least squares,
    warm-started from the previous step. The joint-space replay then supplies the dynamics.
    """

    def __init__(self, model, weld: int, joints: list[int]):
        import mujoco

        self.m = model
        self.d = mujoco.MjData(model)
        self.body = int(model.eq_obj2id[weld])  # body2: the gripper link
        self.relpos = np.array(model.eq_data[weld, 3:6])  # gripper link in the mocap frame
        self.relquat = np.array(model.eq_data[weld, 6:10])
        self.qadr = np.array([model.jnt_qposadr[j] for j in joints])
        self.dofs = np.array([model.jnt_dofadr[j] for j in joints])
        self.range = np.array([model.jnt_range[j] for j in joints])  # (6, 2)

    def gripper_target(self, mocap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The gripper link's (position, wxyz) when the weld holds it to the mocap pose ``mocap`` (7,)."""
        import mujoco

        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, mocap[3:] / np.linalg.norm(mocap[3:]))
        return mocap[:3] + rot.reshape(3, 3) @ self.relpos, _quat_mul(mocap[3:], self.relquat)

    def mocap_of(self, qpos: np.ndarray) -> np.ndarray:
        """(7,) the mocap pose at which the weld holds the arm at ``qpos`` (the inverse of the above)."""
        import mujoco

        self.d.qpos[:] = qpos
        mujoco.mj_kinematics(self.m, self.d)
        pos, quat = self.d.xpos[self.body], self.d.xquat[self.body]
        inv = np.zeros(4)
        mujoco.mju_negQuat(inv, self.relquat)
        q_m = _quat_mul(quat, inv)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, q_m)
        return np.concatenate([pos - rot.reshape(3, 3) @ self.relpos, q_m])

    def solve(self, mocap: np.ndarray, qpos: np.ndarray, iters: int = IK_ITERS) -> np.ndarray:
        """(nq,) ``qpos`` with this arm's joints moved to reach ``mocap`` (7,)."""
        import mujoco

        want_pos, want_quat = self.gripper_target(mocap)
        d = self.d
        d.qpos[:] = qpos
        jacp, jacr = np.zeros((3, self.m.nv)), np.zeros((3, self.m.nv))
        err_rot, rot = np.zeros(3), np.zeros(9)
        for _ in range(iters):
            mujoco.mj_kinematics(self.m, d)
            mujoco.mj_comPos(self.m, d)
            mujoco.mju_subQuat(err_rot, want_quat, d.xquat[self.body])  # in the gripper's frame
            mujoco.mju_quat2Mat(rot, d.xquat[self.body])
            err = np.concatenate([want_pos - d.xpos[self.body], rot.reshape(3, 3) @ err_rot])  # (6,) world
            if np.abs(err).max() < IK_TOL:
                break
            mujoco.mj_jacBody(self.m, d, jacp, jacr, self.body)
            jac = np.vstack([jacp[:, self.dofs], jacr[:, self.dofs]])  # (6, 6)
            step = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING**2 * np.eye(6), err)
            d.qpos[self.qadr] = np.clip(d.qpos[self.qadr] + step, self.range[:, 0], self.range[:, 1])
        return d.qpos.copy()


def _arm(physics, side: str) -> ArmIK:
    """The IK of the ``side`` arm: its hinge joints (those under its base body) and the weld that
    holds its gripper link, read from the end-effector model."""
    import mujoco

    m = physics.model.ptr
    base = physics.model.name2id(f"vx300s_{side}", "body")
    joints = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
              and m.body_rootid[m.jnt_bodyid[j]] == base]
    welds = [i for i in range(m.neq) if m.eq_type[i] == mujoco.mjtEq.mjEQ_WELD
             and m.body_rootid[m.eq_obj2id[i]] == base]
    if len(joints) != 6 or len(welds) != 1:
        raise RuntimeError(f"{EE_SCENE}: expected 6 hinge joints and one weld on the {side} arm, "
                           f"found {len(joints)} and {len(welds)}")
    return ArmIK(m, welds[0], joints)


@dataclass
class ScriptedEpisode:
    """The plan of one seed: the joint targets to replay."""

    seed: int
    box_pose: np.ndarray  # (7,) cube xyz + wxyz at reset (gym-aloha's sample_box_pose(seed))
    targets: np.ndarray  # (EPISODE_STEPS + 1, 14) absolute joint targets, grippers normalised
    ik_error: float  # m, the largest gripper-link position error the IK left over the episode
    wall_s: float


def scripted_targets(seed: int) -> ScriptedEpisode:
    """The 14 joint targets of each step of ``seed``'s transfer-cube plan (row t: step t's target).

    The arms start in gym-aloha's start pose (``initialize_robots`` of its end-effector task);
    each waypoint path starts at the mocap pose that holds the arm there, so row 0 is the start
    pose itself and nothing jumps."""
    import time

    import mujoco
    from dm_control import mujoco as dm_mujoco

    t0 = time.perf_counter()
    constants, sim_ee, utils, _ = gym_aloha_modules()
    box_pose = np.asarray(utils.sample_box_pose(seed), dtype=np.float64)
    physics = dm_mujoco.Physics.from_xml_path(str(constants.ASSETS_DIR / EE_SCENE))
    with physics.reset_context():
        sim_ee.TransferCubeEndEffectorTask().initialize_robots(physics)
    model = physics.model.ptr
    qpos = np.array(physics.data.qpos)
    arms = {side: _arm(physics, side) for side in ("left", "right")}
    paths = plan(box_pose[:3], arms["left"].mocap_of(qpos), arms["right"].mocap_of(qpos))
    rows, worst = [], 0.0
    for t in range(EPISODE_STEPS + 1):
        row = []
        for side in ("left", "right"):
            pose = pose_at(paths[side], t)
            ik = arms[side]
            qpos = ik.solve(pose[:7], qpos)
            ik.d.qpos[:] = qpos
            mujoco.mj_kinematics(model, ik.d)
            worst = max(worst, float(np.linalg.norm(ik.gripper_target(pose[:7])[0] - ik.d.xpos[ik.body])))
            row += [*qpos[ik.qadr], pose[7]]
        rows.append(row)
    return ScriptedEpisode(seed=int(seed), box_pose=box_pose, targets=np.asarray(rows, dtype=np.float64),
                           ik_error=worst, wall_s=time.perf_counter() - t0)


__all__ = ["EPISODE_STEPS", "ArmIK", "ScriptedEpisode", "Waypoint", "plan", "pose_at", "scripted_targets"]
