"""`ilgate ladder run` that promotes nothing: exit 3 with its verdict line, not an `Error:` line."""

from __future__ import annotations

import json

import ilgate.cli.ladder as cli_ladder
from ilgate.ladder import LadderOutcome, RungOutcome

VERDICT = ("reject: no rung promoted; best rung chunked (simulation.success_rate 0.450) missed "
           "simulation: success_rate.ci_low >= 0.5 (0.3)")


def _outcome(approved: str | None) -> LadderOutcome:
    return LadderOutcome(
        ladder_id="ladder-0123456789abcdef", report_path="reports/ladder-0123456789abcdef/ladder.md",
        approved_stage=approved, approved_checkpoint="ckpt-1" if approved else None,
        decision="promote" if approved else "reject", verdict=VERDICT if not approved else "promote: chunked",
        decision_path="reports/run-1/decision.json", html_path="reports/run-1/report.html",
        rungs=(RungOutcome(stage="chunked", promoted=bool(approved), reason="r", representative="ckpt-1"),))


def _fake_ids(ws):
    for kind, ident in (("datasets", "rel-00000000000000aa"), ("processors", "proc-00000000000000bb")):
        path = ws.manifest_path(kind, ident)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("{}")


def test_nothing_promoted_prints_the_verdict_and_exits_3(cli, ws, monkeypatch):
    _fake_ids(ws)
    monkeypatch.setattr(cli_ladder, "run_ladder", lambda *a, **kw: _outcome(None))
    res = cli("ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--episodes", "30")
    assert res.exit_code == 3, res.output
    assert f"verdict: {VERDICT}" in res.stdout
    assert "Error" not in res.stderr
    res = cli(
        "ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--episodes", "30", "--json"
    )
    assert res.exit_code == 3 and json.loads(res.stdout)["verdict"] == VERDICT


def test_too_few_episodes_warns_before_the_run(cli, ws, monkeypatch):
    _fake_ids(ws)
    monkeypatch.setattr(cli_ladder, "run_ladder", lambda *a, **kw: _outcome("chunked"))
    res = cli("ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--episodes", "10")
    assert res.exit_code == 0, res.output
    assert res.stderr.startswith(
        # a ladder's own runs share the value bound's level among its rungs: alpha / 3 needs 10/10
        "Warning: gate simulation runs 10 episode(s): success_rate.ci_low >= 0.5 needs 10/10 successes"
    )


def test_a_preset_fills_what_the_command_line_leaves_out(cli, ws, monkeypatch):
    _fake_ids(ws)
    seen = {}
    monkeypatch.setattr(cli_ladder, "load_release", lambda w, rid: (type("R", (), {"task_card": type(
        "C", (), {"task": "lift"})})(), None))
    monkeypatch.setattr(cli_ladder, "run_ladder", lambda *a, **kw: seen.update(kw) or _outcome("chunked"))
    res = cli("ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--preset", "lift",
              "--seeds", "2", "--workers", "1")
    assert res.exit_code == 0, res.output
    assert (seen["seeds"], seen["stages"], seen["steps"], seen["batch_size"], seen["episodes"]) == (
        2, ["bc", "chunked", "act", "diffusion", "latent_forecast"], 6000, 64, 100)  # --seeds given wins


def test_an_unknown_preset_or_one_for_another_task_is_a_usage_error(cli, ws, monkeypatch):
    _fake_ids(ws)
    res = cli("ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--preset", "stack")
    assert (
        res.exit_code == 2
        and res.stderr.strip() == "Error: unknown preset 'stack'; choose one of lift, square"
    )
    monkeypatch.setattr(cli_ladder, "load_release", lambda w, rid: (type("R", (), {"task_card": type(
        "C", (), {"task": "lift"})})(), None))
    res = cli("ladder", "run", "--release", "rel-0000", "--processor", "proc-0000", "--preset", "square")
    assert res.exit_code == 2
    assert (
        res.stderr.strip()
        == "Error: --preset square is for task square; release rel-00000000000000aa is lift"
    )
