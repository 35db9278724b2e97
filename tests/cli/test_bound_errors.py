"""Bad bounds in a gate file are refused when it is loaded, before any checkpoint is read: a
bound on a metric the gate does not produce, a change bound on a metric it does not pair."""

from __future__ import annotations

from .test_errors import _edited_gate_file, assert_error


def _run(cli, gates):
    return cli("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", gates)


def test_bound_on_a_metric_the_gate_does_not_produce(cli, ws):
    gates = _edited_gate_file(ws, 'metric = "success_rate.ci_low"', 'metric = "success_rate.ci_lo"')
    res = _run(cli, gates)
    assert res.exit_code == 1 and res.stdout == "" and res.stderr.count("\n") == 1, res.output
    assert res.stderr.startswith("Error: bad.toml: gate[2] (simulation): threshold[0] names metric "
                                 "'success_rate.ci_lo', which gate simulation does not report (patterns: ")


def test_change_bound_without_paired_data(cli, ws):
    gates = _edited_gate_file(
        ws,
        '''  metric = "success_loss.in_budget"''',
        '''  metric = "success_rate.nominal"
  direction = "higher_is_better"
  absolute = -0.1
  note = "no paired data"

  [[gate.threshold]]
  metric = "success_loss.in_budget"''',
    )
    assert_error(
        _run(cli, gates),
        1,
        "bad.toml: gate[3] (delay_drop): threshold[1] is a change bound on 'success_rate.nominal', for "
        "which gate delay_drop reports no paired per-episode or per-frame values, so no paired test can "
        "judge it (paired: none); bound its value instead",
    )
    assert not (ws.root / "reports").exists() or not any(
        p.name.startswith("run-") for p in (ws.root / "reports").iterdir()
    )
