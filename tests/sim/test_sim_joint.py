"""The joint_position action space: robosuite's JOINT_POSITION controller (absolute targets, rad),
the task-space experts mapped into it, its safety projection, and a collection frozen through the
CLI whose release says what its actions are."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard
from ilgate.release.robot import osc_pose_card
from ilgate.sim import controllers, tasks
from ilgate.sim.controllers import PANDA_JOINT_RANGE, JointProjection, get_controller
from ilgate.sim.envs import make_env, task_card
from ilgate.workspace import init_workspace

pytestmark = pytest.mark.sim
runner = CliRunner()


@pytest.fixture(scope="module")
def env():
    env = make_env("lift", 0, controller="joint_position")
    yield env
    env.close()


def test_cards_say_which_space_and_osc_is_unchanged(env):
    osc = task_card("lift")
    assert osc == tasks.get_task("lift").task_card() and osc.robot_card == osc_pose_card()  # OSC says so too
    card = env.task_card
    assert card == task_card("lift", "JOINT_POSITION")  # the card's own name finds the controller
    assert card.controller == "JOINT_POSITION" and card.action_semantics == "proposal"
    robot = card.robot_card
    assert robot is not None and robot.action_kind == "joint_position" and robot.absolute
    assert card.action_names == list(robot.names) == [f"joint_{i}" for i in range(1, 8)] + ["gripper"]
    assert robot.units == ("rad",) * 7 + ("command",) and robot.gripper_indices == (7,)
    assert card.safety is not None and len(card.safety.max_delta) == 8
    assert card.safety.workspace_lo == osc.safety.workspace_lo  # the same box, in metres
    # The card's joint limits are the simulated Panda's.
    model = env.raw.sim.model._model
    ranges = [tuple(model.jnt_range[model.joint(f"robot0_joint{i}").id]) for i in range(1, 8)]
    assert np.allclose(ranges, PANDA_JOINT_RANGE, atol=1e-4)
    with pytest.raises(UsageError, match="unknown controller 'torque'"):
        get_controller("torque")


def test_a_step_moves_the_joints_as_commanded(env):
    env.reset(3)
    hold = env.command_in_force()
    assert hold.shape == (8,) and np.allclose(hold[:7], env.joint_pos(), atol=1e-3) and hold[7] == -1.0
    q0 = env.joint_pos()
    target = hold.copy()
    target[[0, 3, 6]] += [0.1, -0.1, 0.2]  # inside the step bound: sent as proposed
    res = env.step(target)
    assert not res.projection_active and np.array_equal(res.sent_action, target.astype(np.float32))
    moved = env.joint_pos() - q0
    assert np.all(np.sign(moved[[0, 3, 6]]) == [1, -1, 1])
    for _ in range(15):  # the same absolute target, held: the joints settle on it
        env.step(target)
    assert np.allclose(env.joint_pos(), target[:7], atol=0.01)


def test_task_space_proposals_move_the_hand_where_they_ask(env):
    """The map from an OSC proposal to a joint target: a few ticks of one normalised OSC step move
    the grip site along it (a wrong Jacobian, sign or scale fails here), and a yaw turns the hand."""
    for axis, sign in [(0, 1), (1, -1), (2, 1), (2, -1)]:
        env.reset(1)
        p0 = env.eef_pos()
        osc = np.zeros(7)
        osc[axis], osc[6] = 0.5 * sign, -1.0
        for _ in range(6):
            env.step(env.from_task_space(osc))
        d = env.eef_pos() - p0
        asked = np.eye(3)[axis] * sign
        assert d @ asked / np.linalg.norm(d) > 0.95, (axis, sign, d)
        # ~0.11 m/s at 0.5 under OSC_POSE (experts/common.py); the same order here
        assert 0.01 < d @ asked < 0.05, (axis, sign, d)
    env.reset(1)
    yaw0 = np.arctan2(env.eef_rot()[1, 0], env.eef_rot()[0, 0])
    osc = np.zeros(7)
    osc[5], osc[6] = 0.5, -1.0
    for _ in range(4):
        env.step(env.from_task_space(osc))
    turned = np.arctan2(env.eef_rot()[1, 0], env.eef_rot()[0, 0]) - yaw0
    assert 0.1 < turned < 1.0


def test_the_expert_drives_the_hand_towards_its_first_target(env):
    """The scripted Lift expert's first ticks in joint space close the distance to the hover point
    above the cube, as they do under OSC_POSE."""
    env.reset(2)
    expert = tasks.get_task("lift").make_expert("cautious")
    expert.reset(env)
    hover = env.object_pos() + [0.0, 0.0, 0.11]  # the cautious style hovers 0.11 m over the cube
    start = np.linalg.norm(hover - env.eef_pos())
    for _ in range(10):
        action, phase = expert.act(env)
        assert action.shape == (8,) and phase == "acquire"
        env.step(action)
    assert np.linalg.norm(hover - env.eef_pos()) < 0.6 * start


class _Still:
    """A Panda at a fixed pose whose hand moves 0.5 m per rad of joint 1 along +x."""

    def __init__(self):
        self.q = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.0, 0.8])

    def joint_pos(self):
        return self.q.copy()

    def eef_jacobian(self):
        jac = np.zeros((6, 7))
        jac[0, 0] = 0.5
        return jac


def test_joint_projection_bounds_steps_box_and_range():
    safety = SafetyCard(
        workspace_lo=[-0.3, -0.3, 0.8],
        workspace_hi=[0.3, 0.3, 1.2],
        max_delta=[0.1] * 7 + [1.0],
        contact_force_limit=50.0,
    )
    env = _Still()
    project = JointProjection(safety, env)
    inside = np.array([0.0, 0.0, 1.0])
    ok = np.append(env.q + 0.05, 1.0).astype(np.float32)
    sent, active = project(ok, inside)
    assert not active and np.array_equal(sent, ok)
    sent, active = project(np.append(env.q + [0, 0.3, 0, 0, 0, -0.3, 0], 1.0), inside)  # step bound
    assert active and np.allclose(sent[:7] - env.q, [0, 0.1, 0, 0, 0, -0.1, 0], atol=1e-6)
    # 1 cm short of the +x face: a 0.04 rad step of joint 1 (2 cm) is cut to 0.02 rad.
    sent, active = project(np.append(env.q + [0.04, 0, 0, 0, 0, 0, 0], 1.0), np.array([0.29, 0.0, 1.0]))
    assert active and sent[0] == pytest.approx(0.02, abs=1e-6)
    # Already outside: no further outward, inward allowed.
    sent, _ = project(np.append(env.q + [0.04, 0, 0, 0, 0, 0, 0], 1.0), np.array([0.31, 0.0, 1.0]))
    assert sent[0] == pytest.approx(0.0, abs=1e-6)
    sent, _ = project(np.append(env.q - [0.04, 0, 0, 0, 0, 0, 0], 1.0), np.array([0.31, 0.0, 1.0]))
    assert sent[0] == pytest.approx(-0.04, abs=1e-6)
    # Joint 4's range ends at -0.0698: a target beyond it is clipped there.
    env.q[3] = -0.1
    sent, active = project(np.append(env.q + [0, 0, 0, 0.09, 0, 0, 0], 1.0), inside)
    assert active and sent[3] == pytest.approx(PANDA_JOINT_RANGE[3][1], abs=1e-6)
    sent, active = project(np.array([np.nan] * 7 + [np.inf]), inside)  # non-finite: hold
    assert active and np.allclose(sent[:7], env.q) and np.all(np.isfinite(sent))
    with pytest.raises(ValueError, match="shape"):
        project(np.zeros(7), inside)


def test_collect_refuses_an_unknown_controller(tmp_path):
    res = runner.invoke(
        app,
        [
            "collect",
            "--task",
            "lift",
            "--episodes",
            "1",
            "--controller",
            "torque",
            "--out",
            str(tmp_path / "d"),
        ],
    )
    assert res.exit_code == 2 and not (tmp_path / "d").exists()
    assert res.stderr.strip() == "Error: unknown controller 'torque'; choose one of osc_pose, joint_position"


TINY_CHUNKED = (
    "[policy]\ndim_model = 16\nn_heads = 2\ndim_feedforward = 32\nn_encoder_layers = 1\n"
    "chunk_size = 4\nn_action_steps = 2\n[train]\nsteps = 10\nbatch_size = 16\nval_every = 5\n"
)


def tiny_default_gates() -> str:
    """The default gate file at test sizes: one episode of 30 ticks, a 2 x 2 fault grid."""
    import re

    from ilgate.workspace import default_gate_text

    text = re.sub(r"^episodes = \d+", "episodes = 1\nhorizon = 30", default_gate_text(), flags=re.M)
    text = re.sub(r"^frames = \d+", "frames = 16", text, flags=re.M)
    text = re.sub(r"^latency_steps = \[[^\]]*\]", "latency_steps = [0, 4]", text, flags=re.M)
    return text.replace("measure_latency = true", "measure_latency = false")


def test_collect_freeze_joint_space_release(tmp_path, monkeypatch):
    """3 short Lift episodes under the joint controller (with DART noise), through the CLI and
    the freeze: the release's card says joint space, the actions are joint targets in rad."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    data = tmp_path / "data"
    res = runner.invoke(
        app,
        [
            "collect",
            "--task",
            "lift",
            "--episodes",
            "3",
            "--seed",
            "5",
            "--operators",
            "direct",
            "--controller",
            "joint_position",
            "--noise",
            "0.1",
            "--workers",
            "1",
            "--out",
            str(data),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["controller"] == "joint_position" and summary["successes"] == 3
    res = runner.invoke(
        app, ["freeze-dataset", str(data), "--split-by", "scene", "--test", "scene=shifted", "--json"]
    )
    assert res.exit_code == 0, res.output
    release_id = json.loads(res.output.strip().splitlines()[-1])["release_id"]
    manifest = json.loads((ws.manifests / "datasets" / f"{release_id}.json").read_text())
    card = manifest["task_card"]
    assert card["controller"] == "JOINT_POSITION" and card["robot_card"]["action_kind"] == "joint_position"
    assert card["robot_card"]["units"] == ["rad"] * 7 + ["command"]

    table = LeRobotDataset("ilgate/test", root=data).hf_dataset.with_format("numpy")
    action, sent = np.stack(table["action"]), np.stack(table["sent_action"])  # (T, 8)
    state = np.stack(table["observation.state"])  # (T, 21); joint_pos.0-6 are the last 7
    assert action.shape[1:] == (8,) and set(np.unique(action[:, 7])) <= {-1.0, 1.0}
    lo, hi = np.asarray(PANDA_JOINT_RANGE).T
    assert np.all((action[:, :7] >= lo) & (action[:, :7] <= hi))
    # Absolute targets: each lies near the joint position it was proposed from (rad, not deltas).
    lead = np.abs(action[:, :7] - state[:, -7:])
    assert np.percentile(lead, 99) < 0.5 and np.median(np.abs(action[:, :7])) > 0.1
    # DART moved what was sent off the clean label, in joint space, by a task-space-sized step.
    off = np.abs(sent[:, :7] - action[:, :7]).max(axis=1)
    assert np.mean(off > 1e-4) > 0.9 and np.median(off) < 0.1
    assert controllers.DEFAULT == "osc_pose"

    # The full default gate file runs on it (tiny sizes): every gate, closed loop under the joint
    # controller, the executor in joint_position mode holding the command in force.
    res = runner.invoke(app, ["freeze-processor", "--release", release_id, "--json"])
    assert res.exit_code == 0, res.output
    proc = json.loads(res.output.strip().splitlines()[-1])["processor_id"]
    (tmp_path / "tiny.toml").write_text(TINY_CHUNKED)
    res = runner.invoke(
        app,
        [
            "train",
            "--stage",
            "chunked",
            "--release",
            release_id,
            "--processor",
            proc,
            "--config",
            str(tmp_path / "tiny.toml"),
            "--no-progress",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    ckpt = json.loads(res.output.strip().splitlines()[-1])["checkpoint_id"]
    gates = tmp_path / "tiny-gates.toml"
    gates.write_text(tiny_default_gates())
    res = runner.invoke(
        app, ["gate", "run", "--checkpoint", ckpt, "--gates", str(gates), "--keep-going", "--json"]
    )
    assert res.exit_code in (0, 3), res.output
    report = json.loads((ws.root / json.loads(res.stdout)["report_path"]).read_text())
    ran = {g["gate"]: g for g in report["gates"]}
    assert list(ran) == ["offline", "sequence_replay", "simulation", "delay_drop", "shadow", "hardware_card"]
    assert all(g["status"] in ("pass", "fail") for g in ran.values()), {
        k: g["reason"] for k, g in ran.items()
    }
    assert (
        ran["offline"]["details"]["executed"]["contract"]["candidate"]["controller_mode"] == "joint_position"
    )
    assert ran["offline"]["details"]["units"]["action_l1.dim.joint_1"] == "rad"
    skipped = [t for t in ran["offline"]["thresholds"] if t["verdict"] == "skipped"]
    assert [t["threshold"]["metric"] for t in skipped] == ["endpoint_error_m"]  # metres: OSC only
    assert "success_rate.nominal" in ran["delay_drop"]["metrics"]  # closed loop in the joint simulator
    assert ran["simulation"]["metrics"]["episodes"] == 1
