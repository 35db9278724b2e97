"""The ladder's timing table: each rung's contract beside delay_drop's measured inference time."""

from __future__ import annotations

import json
from types import SimpleNamespace

from ilgate.gates.delay_drop import MEASURED_FILE
from ilgate.ladder.timing import markdown, timing_row

METRICS = {"delay_drop.deadline_miss_rate.nominal": 0.0, "delay_drop.deadline_miss_rate.max": 0.5}


def _manifest(k, h_e):
    return SimpleNamespace(chunk_size=k, n_action_steps=h_e, controller_rate_hz=20.0)


def test_a_row_reads_the_measured_times_beside_the_artifacts(tmp_path):
    folder = tmp_path / "artifacts" / "delay_drop"
    folder.mkdir(parents=True)
    (folder / MEASURED_FILE).write_text(json.dumps(
        {"control_period_s": 0.05, "summary": {"n": 40, "p50_s": 0.0557, "p95_s": 0.0662, "p95_steps": 1}}))
    row = timing_row("diffusion", _manifest(15, 5), tmp_path, METRICS)
    assert (row.chunk_size, row.n_action_steps, row.deadline_ms) == (15, 5, 250.0)
    assert (row.inference_p50_ms, row.inference_p95_ms, row.inference_p95_ticks) == (55.7, 66.2, 1)
    assert (row.deadline_miss_rate_nominal, row.deadline_miss_rate_max) == (0.0, 0.5)
    lines = markdown([row.model_dump(mode="json")])
    assert lines[-1] == "| diffusion | 15 | 5 | 250 | 55.7 / 66.2 | 1 | 0.000 / 0.500 |"


def test_a_run_that_did_not_measure_shows_dashes(tmp_path):
    row = timing_row("act", _manifest(10, 5), tmp_path, {})
    assert row.inference_p50_ms is None and row.deadline_miss_rate_nominal is None
    assert markdown([row.model_dump(mode="json")])[-1] == "| act | 10 | 5 | 250 | — / — | — | — / — |"
    assert markdown([]) == []
