"""A closed-loop study cell on a real (tiny) Lift release: every column's checkpoints are ordinary,
loadable checkpoints, rolled out by the simulation gate on the same held-out seeds."""

import pytest

from ilgate.policies.checkpoint import load_checkpoint
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.sim.collect import collect
from ilgate.study import STAGES, run_window_study
from ilgate.workspace import init_workspace

from .conftest import TINY

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_one_closed_loop_cell_per_column(tmp_path):
    ws = init_workspace(tmp_path / "ws")
    collect("lift", 9, 0, tmp_path / "lift", progress=False)
    split = SplitRequest(val={"calibration_epoch": ("cal1",)}, test={"calibration_epoch": ("cal2",)})
    release = freeze_dataset(ws, tmp_path / "lift", FreezeOptions(split=split))
    freeze_processor(ws, release.release_id)
    out = run_window_study(ws, release.release_id, [2], presets=["ilgate"], steps=8, seeds=[0], model=TINY,
                           episodes=1, horizon=15)
    assert out["closed_loop"]["episodes"] == 1 and out["closed_loop"]["horizon"] == 15
    assert out["closed_loop"]["epochs"] == ["cal2"] and out["closed_loop"]["held_out"]
    used = {ep.seed for ep in release.episodes}
    eval_seeds = set()
    for cell in out["cells"]:
        run = cell["closed_loop"]
        assert run["skipped"] is None and len(run["successes"]) == 1
        assert not set(run["seeds"]) & used  # held out: no seed that produced the release
        eval_seeds.add(tuple(run["seeds"]))
        policy = load_checkpoint(ws, run["checkpoint_id"])  # verified and loaded like any checkpoint
        m = policy.manifest
        assert (m.stage, m.n_obs_steps, m.release_id) == (cell["stage"], 2, release.release_id)
        assert "ilgate study window" in m.limitations[0] and m.steps == cell["steps_run"]
    assert len(eval_seeds) == 1  # every column on the same held-out seeds
    entries = out["table"][0]["cells"]
    assert set(entries) == {f"ilgate/{s}" for s in STAGES}
    for e in entries.values():
        s = e["success"]
        assert s["episodes"] == 1 and s["ci_low"] <= (s["rate"] or 0.0) <= s["ci_high"]
    md = (ws.reports / out["study_id"] / "study.md").read_text()
    assert "## Closed-loop success (the simulation gate)" in md and "/1 = " in md
