"""A robot of one's own, no simulator (issue 20): LeRobotDatasets written by lerobot's own API — a
6-joint SO-100-style arm (absolute joint positions in degrees, the gripper a joint) and a bimanual
14-dimensional one with two grippers (rad, normalised openings) — frozen with a robot card, trained
tiny, and gated under the no-simulator gate file (`ilgate init --no-sim`) to a signed decision
that `gate check --trusted-keys --policy` verifies. Every command runs in-process through the CLI.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ilgate.release.synthetic import write_bimanual_dataset, write_so100_dataset
from ilgate.signing import generate_key, write_trusted_keys
from ilgate.workspace import default_gate_text
from tests.no_sim import invoke, tiny_no_sim_file

TINY = (
    "[policy]\ndim_model = 16\nn_heads = 2\ndim_feedforward = 32\nn_encoder_layers = 1\n"
    "chunk_size = 4\nn_action_steps = 2\n[train]\nsteps = 150\nbatch_size = 16\nval_every = 50\nlr = 3e-3\n"
)
ROBOTS = {
    "so100": (write_so100_dataset, 'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'),
    "bimanual": (
        write_bimanual_dataset,
        'action_kind = "joint_position"\n'
        'grippers = ["left_gripper", "right_gripper"]\n[units]\n'
        + "".join(
            f'{side}_{j} = "{"normalised" if j == "gripper" else "rad"}"\n'
            for side in ("left", "right")
            for j in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
        ),
    ),
}
@pytest.fixture(scope="module", params=sorted(ROBOTS))
def robot(request, tmp_path_factory):
    """A workspace made with `init --no-sim`, the robot's dataset frozen with its card, a chunked
    checkpoint, and one signed gate run under the (tiny) no-simulator gate file."""
    name = request.param
    write, card = ROBOTS[name]
    root = tmp_path_factory.mktemp(name)
    source = write(root / "source", 16)
    (root / "robot.toml").write_text(card)
    (root / "ws").mkdir()
    mp = pytest.MonkeyPatch()
    mp.chdir(root / "ws")
    mp.delenv("ILGATE_SIGNING_KEY", raising=False)
    try:
        code, out, err = invoke("init", "--no-sim", "--json")
        assert code == 0, err
        gates = Path(json.loads(out)["gate_file"])
        assert gates.read_text() == default_gate_text(no_sim=True)
        gates.write_text(tiny_no_sim_file())
        code, out, err = invoke(
            "freeze-dataset", str(source), "--robot-card", str(root / "robot.toml"), "--json"
        )
        assert code == 0, err
        rel = json.loads(out)["release_id"]
        code, out, err = invoke("freeze-processor", "--release", rel, "--json")
        assert code == 0, err
        proc = json.loads(out)["processor_id"]
        (root / "tiny.toml").write_text(TINY)
        code, out, err = invoke(
            "train",
            "--stage",
            "chunked",
            "--release",
            rel,
            "--processor",
            proc,
            "--config",
            str(root / "tiny.toml"),
            "--no-progress",
            "--json",
        )
        assert code == 0, err
        ckpt = json.loads(out)["checkpoint_id"]
        key = generate_key(root / "keys" / "ci.pem")
        write_trusted_keys(root / "trusted.json", [key])
        code, out, err = invoke(
            "gate",
            "run",
            "--checkpoint",
            ckpt,
            "--keep-going",
            "--signing-key",
            str(root / "keys" / "ci.pem"),
            "--json",
        )
        assert code in (0, 3), err
        yield {
            "name": name,
            "root": root,
            "ws": root / "ws",
            "run": json.loads(out),
            "release": rel,
            "gates": gates,
        }
    finally:
        mp.undo()


def report(robot) -> dict:
    return json.loads((robot["ws"] / robot["run"]["report_path"]).read_text())


def test_every_gate_runs_without_a_simulator_and_the_decision_verifies(robot, monkeypatch):
    monkeypatch.chdir(robot["ws"])
    gates = {g["gate"]: g for g in report(robot)["gates"]}
    assert list(gates) == ["offline", "sequence_replay", "delay_drop", "shadow", "hardware_card"]
    assert all(g["status"] in ("pass", "fail") for g in gates.values()), {
        k: g["reason"] for k, g in gates.items()
    }
    # The CI job: signature, every field re-derived, the gate file the run used is the policy.
    code, _, err = invoke(
        "gate",
        "check",
        robot["run"]["decision_path"],
        "--trusted-keys",
        str(robot["root"] / "trusted.json"),
        "--policy",
        str(robot["gates"]),
    )
    assert code == 0, err


def test_metrics_are_in_the_card_units_and_train_std(robot):
    gates = {g["gate"]: g for g in report(robot)["gates"]}
    offline = gates["offline"]
    units = offline["details"]["units"]
    if robot["name"] == "so100":
        assert units["action_l1"] == "deg" and units["action_l1.dim.gripper"] == "deg"
        assert "endpoint_error.dim.wrist_roll" in offline["metrics"]
        assert "endpoint_error.dim.gripper" not in offline["metrics"]  # a gripper is no motion
    else:
        assert (
            units["action_l1"] == "rad, normalised" and units["action_l1.dim.right_gripper"] == "normalised"
        )
        assert units["endpoint_error.dim.left_elbow"] == "rad"
    assert "endpoint_error_m" not in offline["metrics"]  # metres exist only for OSC pose deltas
    assert 0 < offline["metrics"]["hold_l1_std"] and offline["metrics"]["action_l1_vs_hold"] == pytest.approx(
        offline["metrics"]["action_l1_std"] / offline["metrics"]["hold_l1_std"]
    )
    contract = offline["details"]["executed"]["contract"]["candidate"]
    assert contract["controller_mode"] == "joint_position" and contract["action_bound"] is None
    lo, hi = contract["action_range"]
    assert len(lo) == len(hi) == (6 if robot["name"] == "so100" else 14)
    # the motion dimensions (grippers aside) share one unit: deg, or rad for the bimanual arms
    jerk_unit = gates["sequence_replay"]["details"]["units"]["jerk.boundary"]
    assert jerk_unit == ("deg" if robot["name"] == "so100" else "rad")
    assert gates["sequence_replay"]["details"]["units"]["jerk.boundary_vs_expert"] == "ratio"
    # No closed-loop success anywhere: the plant is the recorded stream.
    dd = gates["delay_drop"]
    assert dd["details"]["plant"] == "logged" and not any(k.startswith("success") for k in dd["metrics"])
    assert dd["metrics"]["invariant_violations"] == 0 and dd["metrics"]["ticks_checked"] > 0
    assert gates["shadow"]["details"]["plant"] == "logged"
    assert gates["shadow"]["details"]["driver"] == "recorded operator"


def test_the_trial_card_is_finite_and_says_no_closed_loop_success_was_measured(robot):
    card = json.loads(
        (robot["ws"] / robot["run"]["report_path"]).parent.joinpath("trial_card.json").read_text()
    )
    env = card["envelope"]
    assert env["workspace_m"] is None and env["max_eef_speed_m_s"] is None  # no end-effector column
    box = env["state_box"]
    dims = 6 if robot["name"] == "so100" else 14
    assert len(box["lo"]) == len(box["hi"]) == dims
    assert all(a < b for a, b in zip(box["lo"], box["hi"], strict=True))
    assert box["units"][0] == ("deg" if robot["name"] == "so100" else "rad")  # the joint's, by name
    assert len(env["command_range"]["lo"]) == dims and env["action_kind"] == "joint_position"
    assert not card["closed_loop"]["measured"] and card["closed_loop"]["statement"].startswith(
        "NO closed-loop success was measured"
    )
    assert "hold the last command" in card["stop_authority"]["on_deadline_miss"]
    md = (robot["ws"] / robot["run"]["report_path"]).parent.joinpath("trial_card.md").read_text()
    assert "inf" not in md and "What the trial asks of a person on the robot" in md


def test_simulator_gates_and_impossible_bounds_are_refused_before_anything_runs(robot, monkeypatch, tmp_path):
    monkeypatch.chdir(robot["ws"])
    ckpt = report(robot)["inputs"]["checkpoint"]["id"]
    before = sorted(p.name for p in (robot["ws"] / "reports").iterdir())
    sim = tmp_path / "sim.toml"
    sim.write_text(default_gate_text())
    code, _, err = invoke("gate", "run", "--checkpoint", ckpt, "--gates", str(sim))
    errors = [line for line in err.splitlines() if line.startswith("Error: ")]
    assert (
        code == 1 and len(errors) == 1 and "needs a simulator" in errors[0] and "init --no-sim" in errors[0]
    )
    bound = tmp_path / "bound.toml"
    bound.write_text(
        default_gate_text(no_sim=True).replace(
            'metric = "action_l1_vs_hold"', 'metric = "action_l1.dim.wrist_pitch"'
        )
    )
    code, _, err = invoke("gate", "run", "--checkpoint", ckpt, "--gates", str(bound))
    errors = [line for line in err.splitlines() if line.startswith("Error: ")]
    assert code == 1 and len(errors) == 1 and "no action dimension 'wrist_pitch'" in errors[0]
    assert "mark it optional = true" in errors[0] and "Traceback" not in err
    assert sorted(p.name for p in (robot["ws"] / "reports").iterdir()) == before  # nothing written


def test_an_optional_bound_on_a_dimension_the_robot_lacks_is_skipped_with_the_reason(
    robot, monkeypatch, tmp_path
):
    monkeypatch.chdir(robot["ws"])
    ckpt = report(robot)["inputs"]["checkpoint"]["id"]
    gates = tmp_path / "optional.toml"
    gates.write_text(
        tiny_no_sim_file().replace(
            'metric = "action_l1_vs_hold"\n  upper = 0.8',
            'metric = "action_l1.dim.wrist_pitch"\n  upper = 0.8\n  optional = true',
        )
    )
    code, out, err = invoke(
        "gate", "run", "--checkpoint", ckpt, "--gates", str(gates), "--only", "offline", "--json"
    )
    assert code == 3, err  # --only leaves gates out: never a promotion
    offline = json.loads((robot["ws"] / json.loads(out)["report_path"]).read_text())["gates"][0]
    skipped = [t for t in offline["thresholds"] if t["threshold"]["metric"] == "action_l1.dim.wrist_pitch"]
    assert skipped[0]["verdict"] == "skipped" and "not reported by this run" in skipped[0]["reason"]


def test_gates_say_which_metrics_a_robot_cannot_have():
    """A robot with no gripper has no gripper metric, joint targets no metres of OSC drift; every
    other metric is reportable (the pre-flight refuses only the first kind, unless optional)."""
    from ilgate.gates import GATES
    from ilgate.release.robot import RobotCard, osc_pose_card

    arm = RobotCard(action_kind="joint_delta", names=("j1", "j2"), units=("rad", "rad"), grippers=())
    assert "names no gripper" in GATES["shadow"].cannot_report("gripper_disagreement_rate", arm)
    assert "no action dimension 'gripper'" in GATES["offline"].cannot_report("action_l1.dim.gripper", arm)
    assert "metres of OSC" in GATES["offline"].cannot_report("endpoint_error_m", arm)
    assert GATES["sequence_replay"].cannot_report("endpoint_error_m", arm) is not None
    assert GATES["sequence_replay"].cannot_report("endpoint_error", osc_pose_card()) is not None
    for gate, metric in (("offline", "action_l1.dim.j2"), ("offline", "action_l1_vs_hold"),
                         ("sequence_replay", "endpoint_error"), ("shadow", "divergence_p95")):
        assert GATES[gate].cannot_report(metric, arm) is None, (gate, metric)
    for gate, metric in (("shadow", "gripper_disagreement_rate"), ("offline", "endpoint_error_m"),
                         ("offline", "action_l1.dim.gripper")):
        assert GATES[gate].cannot_report(metric, osc_pose_card()) is None, (gate, metric)
