"""`ilgate study window` on a tiny real release (lerobot-written, frozen, processor frozen)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.workspace import init_workspace


def test_window_study_writes_table_plot_and_verdict(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path / "ws")
    src = write_ilgate_dataset(tmp_path / "src", 12)
    release = freeze_dataset(ws, src, FreezeOptions(split=SplitRequest()))
    proc = freeze_processor(ws, release.release_id)
    monkeypatch.chdir(ws.root)
    res = CliRunner().invoke(app, ["study", "window", "--release", release.release_id, "--windows", "1,4",
                                   "--stages", "window_bc,latent_forecast", "--steps", "30", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert out["processor_id"] == proc.processor_id
    assert [row["window"] for row in out["table"]] == [1, 4]
    for row in out["table"]:
        assert row["window_bc"]["action_mse"] > 0 and row["window_bc"]["latent_mse"] is None
        assert row["latent_forecast"]["latent_mse"] is not None and row["latent_forecast"]["recon_mse"] > 0
    folder = ws.reports / out["study_id"]
    md = (folder / "study.md").read_text()
    assert "| Window |" in md and "Trend:" in md
    assert (folder / "study.png").read_bytes()[:4] == b"\x89PNG"
    # same inputs, same study id (the content is hashed, not the time)
    again = CliRunner().invoke(app, ["study", "window", "--release", release.release_id, "--windows", "1,4",
                                     "--steps", "30", "--json"])
    assert json.loads(again.output.strip().splitlines()[-1])["study_id"] == out["study_id"]


def test_window_study_refuses_unknown_stage(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    src = write_ilgate_dataset(tmp_path / "src", 12)
    release = freeze_dataset(ws, src, FreezeOptions(split=SplitRequest()))
    freeze_processor(ws, release.release_id)
    res = CliRunner().invoke(app, ["study", "window", "--release", release.release_id, "--stages", "act"])
    assert res.exit_code == 2
    assert "unknown study stage(s) act" in res.output
