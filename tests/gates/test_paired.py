"""Change bounds judged by the runner as paired tests on what the gate hands over."""

from __future__ import annotations

import pytest

from ilgate.errors import ConfigError
from ilgate.gates.runner import run_gates
from ilgate.verdicts import Verdict

from .fakes import ScriptedGate, ladder_text, make_inputs, make_workspace, registry


class _Unpaired(ScriptedGate):
    """Declares ``score`` paired but reports no per-unit values: a gate bug the runner refuses."""

    def run(self, ctx):
        return self.result(ctx, {"score": ctx.options.value, "episodes": ctx.episodes},
                           {"score": self.baseline_value, "episodes": ctx.episodes} if ctx.baseline else None)


def test_change_bound_is_judged_on_the_pairs(tmp_path):
    ws = make_workspace(tmp_path)
    reg = registry(baseline_value=1.0)
    out = run_gates(make_inputs(ws, ladder_text(replay=0.95), reg, baseline=True), registry=reg)
    replay = next(r for r in out.results if r.gate == "sequence_replay")
    change = next(t for t in replay.thresholds if t.kind == "change")
    assert change.verdict == Verdict.PASS and change.gain == pytest.approx(-0.05)
    assert change.gain_lower == pytest.approx(-0.05) and change.required == -0.1
    assert change.pairs == 1 and "paired bootstrap" in change.test
    assert replay.paired["score"].baseline == [1.0]


def test_change_bound_with_no_paired_data_is_an_error_and_writes_nothing(tmp_path):
    ws = make_workspace(tmp_path)
    reg = registry()
    reg["sequence_replay"] = _Unpaired("sequence_replay")
    inputs = make_inputs(ws, ladder_text(), reg, baseline=True)
    with pytest.raises(
        ConfigError, match="gate sequence_replay: change bound score - baseline >= -0.1 has no paired data"
    ):
        run_gates(inputs, registry=reg)
    assert not any(p.name.startswith("run-") for p in ws.reports.iterdir())
    # without a baseline nothing is compared, so the same gate runs
    ws2 = make_workspace(tmp_path / "b")
    assert run_gates(make_inputs(ws2, ladder_text(), reg), registry=reg).results
