"""The `ilgate collect` command in-process: output, exit codes and messages."""

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app

pytestmark = pytest.mark.sim


def test_collect_json(tmp_path):
    out = tmp_path / "ds"
    result = CliRunner().invoke(app, ["collect", "--task", "lift", "--episodes", "1", "--seed", "2",
                                      "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["frames"] > 0 and summary["out"] == str(out)
    assert (out / "meta" / "ilgate.json").is_file()


def test_collect_refuses_a_non_empty_out(tmp_path):
    (tmp_path / "keep.txt").write_text("x")
    result = CliRunner().invoke(app, ["collect", "--task", "lift", "--episodes", "1", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert f"Error: --out {tmp_path} already exists and is not an empty folder" in result.stderr
    assert (tmp_path / "keep.txt").read_text() == "x"


def test_collect_unknown_task(tmp_path):
    result = CliRunner().invoke(
        app, ["collect", "--task", "stack", "--episodes", "1", "--out", str(tmp_path / "d")]
    )
    assert result.exit_code == 2
    assert result.stderr.strip() == "Error: unknown task 'stack'; choose one of lift, square"
