"""The robot card (issue 20): what the action numbers mean, given once at freeze, checked against the
data, hashed into the release. A LeRobot team's SO-100-style dataset, written by lerobot's own API."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.robot import osc_pose_card
from ilgate.release.synthetic import SO100_JOINTS, write_so100_dataset
from ilgate.workspace import init_workspace

cli = CliRunner()

CARD = """
action_kind = "joint_position"
units = "deg"
grippers = ["gripper"]
fps = 30
[limits]
shoulder_pan = [-110.0, 110.0]
gripper = [0.0, 100.0]
"""


@pytest.fixture(scope="module")
def so100(tmp_path_factory):
    return write_so100_dataset(tmp_path_factory.mktemp("so100") / "source")


@pytest.fixture
def ws(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    return ws


def freeze(source, card_text, tmp_path):
    card = tmp_path / "robot.toml"
    card.write_bytes(card_text.encode() if isinstance(card_text, str) else card_text)
    return cli.invoke(app, ["freeze-dataset", str(source), "--robot-card", str(card), "--json"])


def test_the_card_is_read_checked_and_hashed_into_the_release(ws, so100, tmp_path):
    plain = freeze_dataset(ws, so100, FreezeOptions())
    assert plain.task_card.robot_card is None
    written = json.loads(ws.manifest_path("datasets", plain.release_id).read_text())
    assert "robot_card" not in written["task_card"]  # no card: the release's content as before cards
    res = freeze(so100, CARD, tmp_path)
    assert res.exit_code == 0, res.output
    rid = json.loads(res.stdout)["release_id"]
    assert rid != plain.release_id  # the card is part of what the release is
    card = json.loads(ws.manifest_path("datasets", rid).read_text())["task_card"]
    assert card["robot_card"] == {
        "action_kind": "joint_position", "names": list(SO100_JOINTS), "units": ["deg"] * 6,
        "grippers": ["gripper"], "limits": {"shoulder_pan": [-110.0, 110.0], "gripper": [0.0, 100.0]}}
    assert card["action_names"] == list(SO100_JOINTS)
    assert card["action_units"].startswith("joint_position: shoulder_pan deg")
    again = freeze(so100, CARD, tmp_path)  # the same data and card: the same release
    assert json.loads(again.stdout)["release_id"] == rid


def test_a_units_table_names_each_dimension(ws, so100, tmp_path):
    table = "{ " + ", ".join(f'{n} = "{"mm" if n == "gripper" else "deg"}"' for n in SO100_JOINTS) + " }"
    res = freeze(so100, CARD.replace('units = "deg"', f"units = {table}").replace("[0.0, 100.0]",
                                                                                  "[0.0, 100.5]"), tmp_path)
    assert res.exit_code == 0, res.output
    card = json.loads(ws.manifest_path("datasets", json.loads(res.stdout)["release_id"]).read_text())
    assert card["task_card"]["robot_card"]["units"] == ["deg"] * 5 + ["mm"]


def test_ilgate_own_action_space_card():
    card = osc_pose_card()
    assert card.dim == 7 and card.gripper_indices == (6,) and not card.absolute


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.replace('"joint_position"', '"joint_torque"'),
     "action_kind must be one of joint_position, joint_delta, ee_pose_delta, ee_pose, got 'joint_torque'"),
    (lambda c: c.replace('grippers = ["gripper"]', 'grippers = ["claw"]'),
     "grippers ['claw'] are not action dimensions"),
    (lambda c: c.replace('units = "deg"\n', ''), "units must be one unit for every dimension or a table"),
    (lambda c: c.replace('units = "deg"', 'units = { shoulder_pan = "deg" }'),
     "units must name every action dimension exactly; missing ['shoulder_lift'"),
    (lambda c: c.replace("[-110.0, 110.0]", "[-inf, 110.0]"), "limits.shoulder_pan must be finite"),
    (lambda c: c.replace("[-110.0, 110.0]", "[-10.0, 10.0]"),
     "limits.shoulder_pan = [-10.0, 10.0] deg, but the recorded actions reach ["),
    (lambda c: c.replace("fps = 30", "fps = 50"), "fps 50 disagrees with the dataset's fps 30"),
    (lambda c: 'names = ["a", "b"]\n' + c, "names 2 action dimensions, the dataset's 'action' has 6"),
    (lambda c: 'names = ["a", "b", "c", "d", "e", "f"]\n' + c, "contradict the dataset's names"),
    (lambda c: "colour = 1\n" + c, "unknown field 'colour'"),
    (lambda c: c.encode() + b"\xff", "is not UTF-8 text"),
    (lambda c: "a = " + "[" * 5000 + "]" * 5000 + "\n", "not valid TOML: nested deeper than 64 levels"),
])
def test_a_card_that_contradicts_the_data_is_one_error_and_writes_nothing(ws, so100, tmp_path, edit,
                                                                         message):
    before = sorted(p.relative_to(ws.root).as_posix() for p in ws.root.rglob("*"))
    res = freeze(so100, edit(CARD), tmp_path)
    assert res.exit_code == 1
    errors = [line for line in res.stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in res.output, res.output
    assert errors[0].startswith(f"Error: robot card {tmp_path / 'robot.toml'}")
    assert sorted(p.relative_to(ws.root).as_posix() for p in ws.root.rglob("*")) == before


def test_the_executor_reads_the_card_and_refuses_absolute_joint_targets(ws, so100, tmp_path):
    """Until the executor can hold an absolute target (issue 20), a joint-position card is refused
    before any chunk runs; the message names what the card says."""
    from ilgate.errors import ConfigError
    from ilgate.gates.timing import check_executable
    from ilgate.release.freeze import load_release

    res = freeze(so100, CARD, tmp_path)
    release, _ = load_release(ws, json.loads(res.stdout)["release_id"])
    with pytest.raises(ConfigError, match=r"its actions \(robot card: joint_position, 6 dimensions in deg, "
                                          r"grippers gripper\) are not ilgate's OSC_POSE deltas"):
        check_executable(release)
    osc = release.model_copy(update={"task_card": release.task_card.model_copy(
        update={"robot_card": osc_pose_card()})})
    check_executable(osc)  # ilgate's own action space, by its card
