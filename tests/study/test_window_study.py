"""`ilgate study window` on a tiny real release: every column, both presets, the report."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.study import STAGES, run_window_study

from .conftest import TINY

cli = CliRunner()


def test_a_tiny_study_has_all_three_columns_under_both_presets(tiny):
    out = run_window_study(tiny.ws, tiny.release.release_id, [1, 3], presets=["ilgate", "seed000"], steps=12,
                           seeds=[0, 1, 2], model=TINY, episodes=0)
    assert out["columns"] == [f"{p}/{s}" for p in ("ilgate", "seed000") for s in STAGES]
    assert [row["window"] for row in out["table"]] == [1, 3]
    assert len(out["cells"]) == 6 * 2 * 3 and out["selection"] == "val" and out["closed_loop"] is None
    for row in out["table"]:
        for col, e in row["cells"].items():
            stage = col.split("/")[1]
            assert e["seeds"] == [0, 1, 2]
            mse = e["action_mse"]
            assert mse["ci_low"] < mse["mean"] < mse["ci_high"] and mse["n"] == 3  # Student-t over 3 seeds
            assert len(e["dims"]) == len(e["dims_raw"]) == 7
            # gripper apart: the arm is the other six dimensions
            assert abs(e["arm_mse"]["mean"] * 6 + e["gripper_mse"]["mean"] - 7 * mse["mean"]) < 1e-6
            assert e["action_mse_raw"]["mean"] > 0 and e["action_mse_raw"]["mean"] != mse["mean"]
            assert (e["latent_mse"] is not None) == (stage == "latent_forecast")
            assert (e["recon_mse"] is not None) == (stage == "latent_forecast")
            assert e["success"] is None
        assert row["disagreements"] == []
    seed_cells = [c for c in out["cells"] if c["preset"] == "seed000"]
    assert {c["batch_size"] for c in seed_cells} == {32} and {c["monitor"] for c in seed_cells} == {"loss"}
    # 4 train episodes of the synthetic release hold 44 frames: one epoch is one step at batch 32.
    assert {c["val_every"] for c in seed_cells} == {1} and {c["budget_steps"] for c in seed_cells} == {12}
    md = (tiny.ws.reports / out["study_id"] / "study.md").read_text()
    for text in ("| W | MLP BC · ilgate |", "latent forecast · seed000", "gripper (raw)", "80/10/10",
                 "Seed 000's Square claim, here", "Not run (--episodes 0)", "Wall time per cell"):
        assert text in md, text
    assert (tiny.ws.reports / out["study_id"] / "study.png").read_bytes()[:4] == b"\x89PNG"
    saved = json.loads((tiny.ws.reports / out["study_id"] / "study.json").read_text())
    assert saved["study_id"] == out["study_id"] and len(saved["timings"]) == len(out["cells"])


def test_the_cli_runs_the_default_columns_and_the_same_inputs_give_the_same_id(tiny, monkeypatch):
    monkeypatch.chdir(tiny.ws.root)
    args = ["study", "window", "--release", tiny.release.release_id, "--windows", "1,2", "--steps", "6",
            "--seeds", "0", "--episodes", "0", "--json"]
    res = cli.invoke(app, args)
    assert res.exit_code == 0, res.output
    out = json.loads(res.output.strip().splitlines()[-1])
    assert out["processor_id"] == tiny.proc.processor_id
    assert out["columns"] == [f"ilgate/{s}" for s in STAGES]
    assert json.loads(cli.invoke(app, args).output.strip().splitlines()[-1])["study_id"] == out["study_id"]


def test_an_empty_val_split_is_a_one_line_error(tiny, monkeypatch):
    no_val = freeze_dataset(
        tiny.ws,
        tiny.root / "src",
        FreezeOptions(split=SplitRequest(split_by=("operator",), test={"operator": ("op_c",)})),
    )
    assert not no_val.split_episodes("val")
    freeze_processor(tiny.ws, no_val.release_id)
    monkeypatch.chdir(tiny.ws.root)
    res = cli.invoke(app, ["study", "window", "--release", no_val.release_id, "--steps", "2", "--seeds", "0"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        f"Error: release {no_val.release_id} has an empty val split, and the window study's val split "
        "chooses "
        "every cell's weights; freeze the release with one (freeze-dataset --val/--test)"
    ]


def test_unknown_stage_and_preset_are_usage_errors(tiny, monkeypatch):
    monkeypatch.chdir(tiny.ws.root)
    res = cli.invoke(app, ["study", "window", "--release", tiny.release.release_id, "--stages", "act"])
    assert res.exit_code == 2 and "unknown study stage(s) act" in res.output
    res = cli.invoke(app, ["study", "window", "--release", tiny.release.release_id, "--preset", "seed001"])
    assert res.exit_code == 2 and "Error: unknown preset 'seed001'; choose from ilgate, seed000" in res.output
