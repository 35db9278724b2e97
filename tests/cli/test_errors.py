"""Bad input on the command line: the exact one-line `Error: …` and the exit code (README).

Exit codes: 1 an error in the input or the workspace, 2 a usage error, 3 a gate failed or a
decision is reject. Every case here fails before any data, model or simulator is touched.
"""

from __future__ import annotations

from pathlib import Path

import pytest

GATE_NAMES = "offline, sequence_replay, simulation, delay_drop, shadow, hardware_card"


def assert_error(result, exit_code: int, message: str) -> None:
    assert (result.exit_code, result.stderr) == (exit_code, f"Error: {message}\n"), result.output
    assert result.stdout == ""


@pytest.mark.parametrize("command", ["verify", "show"])
def test_unknown_release_id(cli, ws, command):
    assert_error(cli(command, "rel-ffff"), 1,
                 f"no dataset 'rel-ffff' in {ws.root / 'manifests' / 'datasets'}")


def test_unknown_processor_id(cli, ws):
    assert_error(cli("verify", "proc-ffff"), 1,
                 f"no processor 'proc-ffff' in {ws.root / 'manifests' / 'processors'}")


def test_outside_a_workspace(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ILGATE_STORE", raising=False)
    assert_error(cli("verify", "rel-ffff"), 1,
                 f"not inside an ilgate workspace (searched up from {tmp_path}); run `ilgate init` first")


def _edited_gate_file(ws, old: str, new: str) -> str:
    """The workspace's default gate file with one edit, written as ./bad.toml."""
    text = ws.gate_file.read_text(encoding="utf-8")
    assert old in text, f"the default gate file no longer contains {old!r}"
    Path("bad.toml").write_text(text.replace(old, new, 1), encoding="utf-8")
    return "bad.toml"


@pytest.mark.parametrize("old, new, message", [
    pytest.param('name = "offline"', 'name = "offlin"',
                 f"bad.toml: gate[0] (offlin): unknown gate 'offlin'; known: {GATE_NAMES}",
                 id="unknown-gate"),
    pytest.param("trace_frames = 100", "trace_frames = 100\nsead = 1",
                 "bad.toml: gate[0] (offline): unknown field 'sead'", id="unknown-key"),
    pytest.param("[ladder]", "colour = 1\n[ladder]",
                 "bad.toml: unknown field 'colour' (known: ladder, gate, instruction)",
                 id="unknown-top-level-key"),
    pytest.param("upper = 0.10", 'upper = "high"',
                 "bad.toml: gate[0] (offline): threshold[0]: upper: Input should be a valid number, "
                 "unable to parse string as a number", id="threshold-not-a-number"),
    pytest.param("upper = 0.10", "lower = 0.5\n  upper = 0.10",
                 "bad.toml: gate[0] (offline): threshold[0]: Value error, threshold on 'action_l1': "
                 "lower > upper, got 0.5 and 0.1", id="threshold-lower-above-upper"),
    pytest.param('  direction = "lower_is_better"\n  relative = 0.10', "  relative = 0.10",
                 "bad.toml: gate[0] (offline): threshold[3]: Value error, change threshold on "
                 "'action_l1' needs a direction (higher_is_better, lower_is_better)",
                 id="change-threshold-without-direction"),
    pytest.param("attempts = 1", "attempts = 0",
                 "bad.toml: ladder.attempts must be an integer from 1 to 20 (the recorded gate runs one "
                 "checkpoint may have), got 0", id="no-attempts"),
    pytest.param("attempts = 1", 'attempts = "x"',
                 "bad.toml: ladder.attempts must be an integer from 1 to 20 (the recorded gate runs one "
                 "checkpoint may have), got 'x'", id="attempts-not-an-integer"),
    pytest.param("[ladder]", "[ladder",
                 "bad.toml: not valid TOML: Expected ']' at the end of a table declaration "
                 "(at line {ladder_line}, column 8)", id="not-toml"),
])
def test_bad_gate_file(cli, ws, old, new, message):
    # The gate file is read before the checkpoint, so no checkpoint is needed to reach it.
    gates = _edited_gate_file(ws, old, new)
    # The TOML parser names the line of the broken table header: where [ladder] is in this file.
    ladder_line = ws.gate_file.read_text(encoding="utf-8").splitlines().index("[ladder]") + 1
    assert_error(cli("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", gates), 1,
                 message.format(ladder_line=ladder_line))


def test_missing_gate_file(cli, ws):
    assert_error(cli("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", "none.toml"), 1,
                 "gate file none.toml does not exist (`ilgate init` writes the default)")


def test_unknown_checkpoint(cli, ws):
    assert_error(cli("gate", "run", "--checkpoint", "ckpt-ffff"), 1,
                 f"no checkpoint 'ckpt-ffff' in {ws.root / 'manifests' / 'checkpoints'}")


@pytest.mark.parametrize("only", ["", " , "])
def test_gate_run_only_nothing(cli, ws, only):
    assert_error(cli("gate", "run", "--checkpoint", "ckpt-ffff", "--only", only), 2,
                 "--only needs at least one gate name")


def test_train_unknown_stage(cli, ws):
    assert_error(
        cli("train", "--stage", "nope", "--release", "rel-x", "--processor", "proc-x"),
        2,
        "--stage must be one of bc, chunked, act, diffusion, intent, window_mlp, window_bc, latent_forecast, "
        "world_model, value, got 'nope'",
    )


def test_train_unknown_release(cli, ws):
    assert_error(cli("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff"), 1,
                 f"no dataset 'rel-ffff' in {ws.root / 'manifests' / 'datasets'}")


def test_collect_into_a_non_empty_folder(cli, tmp_path):
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert_error(cli("collect", "--task", "lift", "--episodes", "1", "--out", out), 2,
                 f"--out {out} already exists and is not an empty folder; choose a new path")
    assert (out / "keep.txt").read_text() == "x"


def test_collect_unknown_task(cli, tmp_path):
    assert_error(cli("collect", "--task", "stack", "--episodes", "1", "--out", tmp_path / "d"), 2,
                 "unknown task 'stack'; choose one of lift, square")


def test_freeze_bad_held_out_value(cli, ws):
    assert_error(cli("freeze-dataset", "data", "--val", "op"), 2, "--val expects KEY=VALUE, got 'op'")


def test_freeze_missing_folder(cli, ws):
    assert_error(cli("freeze-dataset", "nowhere"), 1, "nowhere: no such file or directory")


def test_gate_check_missing_decision(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_error(cli("gate", "check", "missing.json"), 1, "decision missing.json is missing")


def test_gate_check_decision_that_does_not_parse(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("decision.json").write_text("{not json")
    assert_error(cli("gate", "check", "decision.json"), 1,
                 "decision decision.json is not valid JSON (Expecting property name enclosed in double "
                 "quotes: line 1 column 2 (char 1))")


def test_gate_check_decision_without_its_digest(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("decision.json").write_text('{"decision": "promote"}')
    assert_error(cli("gate", "check", "decision.json"), 1,
                 "decision decision.json was altered (its digest no longer matches its content)")


@pytest.mark.parametrize("text, kind", [("[]", "list"), ('"promote"', "str")])
def test_gate_check_decision_that_is_not_an_object(cli, tmp_path, monkeypatch, text, kind):
    monkeypatch.chdir(tmp_path)
    Path("decision.json").write_text(text)
    assert_error(cli("gate", "check", "decision.json"), 1,
                 f"decision decision.json is not a JSON object (got {kind})")
