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


def test_the_action_space_is_the_card_and_a_release_without_one_is_refused(ws, so100, tmp_path):
    """Gates read what the actions are from the card; a non-OSC release with no card is refused,
    naming what to do, before any chunk runs."""
    from ilgate.errors import ConfigError
    from ilgate.gates.timing import action_space, controller_mode, motion_dims
    from ilgate.release.freeze import load_release
    from ilgate.runtime import ControllerMode

    res = freeze(so100, CARD, tmp_path)
    release, _ = load_release(ws, json.loads(res.stdout)["release_id"])
    space = action_space(release)
    assert space.action_kind == "joint_position" and space.grippers == ("gripper",)
    assert controller_mode(space) is ControllerMode.JOINT_POSITION and motion_dims(space) == [0, 1, 2, 3, 4]
    bare = release.model_copy(update={"task_card": release.task_card.model_copy(update={"robot_card": None})})
    with pytest.raises(ConfigError, match=r"6 dimensions, controller 'unknown'\) carry no robot card.*"
                                          r"--robot-card FILE"):
        action_space(bare)
    osc = bare.model_copy(update={"task_card": bare.task_card.model_copy(
        update={"controller": "OSC_POSE", "action_names": list(osc_pose_card().names)})})
    osc = osc.model_copy(update={"schema_": {**osc.schema_, osc.task_card.action_key: osc.schema_[
        osc.task_card.action_key].model_copy(update={"shape": [7]})}})
    assert action_space(osc) == osc_pose_card()  # a card-less release of ilgate's own action space
