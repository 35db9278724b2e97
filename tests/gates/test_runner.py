"""The runner with scripted gates: order, stop-at-first-failure, skip reasons, --keep-going,
--only, --episodes, held-out seeds, and a report digest that survives a re-run."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ilgate.errors import ConfigError, IlgateError, IntegrityError, UsageError
from ilgate.fsio import staging_prefix
from ilgate.gates import runner
from ilgate.gates.base import Metric
from ilgate.gates.runner import held_out_seeds, run_gates
from ilgate.report.build import report_digest
from ilgate.verdicts import GateStatus

from .fakes import add_release, ladder_text, make_inputs, make_workspace, read_json, registry


@pytest.fixture
def ws(tmp_path):
    return make_workspace(tmp_path / "ws")


def run(ws, text, calls=None, baseline=False, **kw):
    reg = registry(calls)
    return run_gates(make_inputs(ws, text, reg, baseline=baseline), registry=reg, **kw), reg


def test_all_pass_runs_in_order_and_promotes(ws):
    calls: list[str] = []
    out, _ = run(ws, ladder_text(), calls)
    assert calls == ["offline", "sequence_replay", "simulation"]
    assert [r.status for r in out.results] == [GateStatus.PASS] * 3
    assert out.decision == "promote" and out.first_approval  # no baseline
    assert out.decision_path == ws.reports / out.run_id / "decision.json"
    assert out.report_path.is_file() and (out.report_dir / "report.html").is_file()
    assert (out.report_dir / "report.md").is_file() and (out.report_dir / "ladder.toml").is_file()
    assert not list(ws.reports.glob(".staging-*"))


def test_stops_at_first_failure_and_records_the_rest_as_skipped(ws):
    calls: list[str] = []
    out, _ = run(ws, ladder_text(offline=0.2), calls)
    assert calls == ["offline"]
    assert [r.status for r in out.results] == [GateStatus.FAIL, GateStatus.SKIPPED, GateStatus.SKIPPED]
    for skipped in out.results[1:]:
        assert skipped.reason == "not run: gate 'offline' failed first (--keep-going runs every gate)"
    assert "score = 0.2 violates score >= 0.5" in out.results[0].reason
    assert out.decision == "reject"


def test_keep_going_runs_every_gate_and_still_rejects(ws):
    calls: list[str] = []
    out, _ = run(ws, ladder_text(replay=0.1), calls, keep_going=True)
    assert calls == ["offline", "sequence_replay", "simulation"]
    assert [r.status for r in out.results] == [GateStatus.PASS, GateStatus.FAIL, GateStatus.PASS]
    assert out.decision == "reject"


def test_only_runs_the_named_gates_and_blocks_promotion(ws):
    calls: list[str] = []
    out, _ = run(ws, ladder_text(), calls, only=["simulation"])
    assert calls == ["simulation"]
    assert out.results[0].status == GateStatus.SKIPPED and "not selected" in out.results[0].reason
    assert out.decision == "reject"
    with pytest.raises(UsageError, match="not in the gate file: hardware"):
        run(ws, ladder_text(), only=["hardware"])


def test_episodes_override_and_held_out_seeds(ws):
    out, reg = run(ws, ladder_text(), episodes=5)
    ctx = reg["simulation"].contexts[0]
    assert ctx.episodes == 5 and ctx.options.episodes == 5
    assert ctx.seeds == (3, 4, 6, 7, 8)  # the fake release used seeds 0, 1, 2, 5
    assert reg["offline"].contexts[0].seeds == (0,)  # a gate without episodes gets its seed
    assert reg["sequence_replay"].contexts[0].earlier["offline"].status == GateStatus.PASS
    with pytest.raises(UsageError, match="--episodes must be >= 1, got 0"):
        run(ws, ladder_text(), episodes=0)


def test_held_out_seeds_skip_release_seeds(ws):
    release = add_release(ws)
    assert held_out_seeds(release, 0, 3) == (3, 4, 6)
    assert set(held_out_seeds(release, 0, 50)).isdisjoint({e.seed for e in release.episodes})


def test_change_bound_with_baseline(ws):
    out, _ = run(ws, ladder_text(replay=0.8), baseline=True)  # baseline scores 1.0: drop of 0.2
    replay = out.results[1]
    assert replay.status == GateStatus.FAIL
    assert [t.verdict for t in replay.thresholds] == ["pass", "fail"]
    assert out.decision == "reject" and not out.first_approval


def test_rerun_gives_the_same_digest_and_identical_files(ws):
    first, _ = run(ws, ladder_text())
    report1 = read_json(first.report_path)
    files1 = {p.name: p.read_bytes() for p in first.report_dir.rglob("*") if p.is_file()}
    second, _ = run(ws, ladder_text())
    report2 = read_json(second.report_path)
    assert second.run_id == first.run_id
    assert report2["digest"] == report1["digest"] == report_digest(report2)
    assert "timings" in report2["unhashed"]  # timings exist, outside the hashed content
    files2 = {p.name: p.read_bytes() for p in second.report_dir.rglob("*") if p.is_file()}
    assert files2.keys() == files1.keys()
    for name in files1:
        if name != "report.json":  # report.json differs only in its unhashed part
            assert files2[name] == files1[name], name
    assert read_json(second.decision_path)["digest"] == read_json(first.decision_path)["digest"]


def test_different_inputs_give_a_different_run(ws):
    a, _ = run(ws, ladder_text())
    b, _ = run(ws, ladder_text(sim=0.9))  # another gate file
    c, _ = run(ws, ladder_text(), keep_going=True)  # another run option
    assert len({a.run_id, b.run_id, c.run_id}) == 3


def test_a_gate_returning_something_else_is_an_error(ws):
    reg = registry()
    reg["offline"].run = lambda ctx: {"score": 1}
    with pytest.raises(IlgateError, match="broke the gate interface"):
        run_gates(make_inputs(ws, ladder_text(), reg), registry=reg)
    assert not list(ws.reports.glob("run-*")) and not list(ws.reports.glob(".staging-*"))


def test_unknown_metric_reported_at_run_time(ws):
    reg = registry()
    inputs = make_inputs(ws, ladder_text(), reg)
    reg["offline"].metrics = (Metric("*", "1", "anything"),)
    original = reg["offline"].run
    reg["offline"].run = lambda ctx: reg["offline"].result(ctx, {"other": 1.0})
    with pytest.raises(ConfigError, match="threshold on metric 'score', which this run did not report"):
        run_gates(inputs, registry=reg)
    reg["offline"].run = original


def test_a_broken_ledger_stops_the_run_before_any_gate(ws):
    ws.ledger.write_text('{"seq": 0}\n')
    calls: list[str] = []
    with pytest.raises(IntegrityError, match="ledger"):
        run(ws, ladder_text(), calls)
    assert calls == []


def test_a_killed_runs_staging_is_swept_by_the_next_run(ws):
    """SIGKILL leaves reports/.staging-<host>-<pid>-<run> (and .old-… mid-swap); the next run removes
    this machine's dead ones and leaves a live process's and another host's alone."""
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    dead_pid = int(gone.stdout)
    dead = ws.reports / f"{staging_prefix(runner.STAGING)}{dead_pid}-run-0000000000000000"
    (dead / "artifacts").mkdir(parents=True)
    dead_old = ws.reports / f"{staging_prefix(runner.SWAPPED)}{dead_pid}-run-0000000000000000"
    dead_old.mkdir()
    live = ws.reports / f"{staging_prefix(runner.STAGING)}{os.getpid()}-run-1111111111111111"
    live.mkdir()
    other_host = ws.reports / ".staging-elsewhere-1-run-2222222222222222"
    other_host.mkdir()
    out, _ = run(ws, ladder_text())
    assert out.decision == "promote"
    assert not dead.exists() and not dead_old.exists()
    assert live.is_dir() and other_host.is_dir()
