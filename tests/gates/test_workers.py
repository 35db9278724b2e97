"""Rollouts on every core give the same bits: each closed-loop gate's result, its artifacts and
the whole report's digest are identical on one worker and on two (issue 12)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ilgate.gates import GATES
from ilgate.gates.delay_drop import MEASURED_FILE
from ilgate.gates.runner import load_inputs, run_gates
from ilgate.hashing import canonical
from ilgate.parallel import Parallel

from .timing_world import context, gate_text, world

pytestmark = [pytest.mark.sim, pytest.mark.slow]
COMMON = "seed = 5000000\nepisodes = 3\nhorizon = 30"
GATE_OPTIONS = {
    "simulation": COMMON,
    "delay_drop": COMMON + "\nlatency_steps = [0, 3]\ndrop_rates = [0.0, 0.3]\nmeasure_latency = true",
    "shadow": COMMON,
}


def _result_and_artifacts(name: str, workers: int, tmp_path: Path) -> tuple[str, dict[str, bytes]]:
    w = world()
    out = tmp_path / f"{name}-{workers}"
    run = GATES[name].measure(context(name, GATE_OPTIONS[name], candidate=w.chunked,
                                  baseline=w.bc if name == "simulation" else None, out=out,
                                  parallel=Parallel(workers=workers)))
    result = canonical(
        [run.result.model_dump(mode="json"), run.summary and run.summary.model_dump(mode="json")]
    )
    files = {p.name: p.read_bytes() for p in sorted((out / "artifacts" / name).glob("*.json"))
             if p.name != MEASURED_FILE}  # wall clock: outside the hash by design
    return result, files


@pytest.mark.parametrize("name", ["simulation", "delay_drop", "shadow"])
def test_a_gate_gives_the_same_result_on_one_worker_and_on_two(name, tmp_path):
    one, one_files = _result_and_artifacts(name, 1, tmp_path)
    two, two_files = _result_and_artifacts(name, 2, tmp_path)
    assert one_files and one_files == two_files
    assert one == two
    if name == "delay_drop":  # every profile's latency samples came back from the workers
        measured = json.loads((tmp_path / "delay_drop-2/artifacts/delay_drop" / MEASURED_FILE).read_text())
        assert measured["summary"]["n"] > 0


def test_the_report_digest_does_not_depend_on_the_worker_count(tmp_path):
    w = world()
    text = gate_text("simulation", COMMON) + "\n".join(
        f'[[gate]]\nname = "{n}"\n{GATE_OPTIONS[n]}\n' for n in ("delay_drop", "shadow"))
    gates = tmp_path / "gates.toml"
    gates.write_text(text)
    digests, runs = [], []
    for workers in (1, 2):
        inputs = load_inputs(w.ws, w.chunked.manifest.checkpoint_id, w.bc.manifest.checkpoint_id, gates)
        out = run_gates(inputs, keep_going=True, record=False, parallel=Parallel(workers=workers))
        runs.append(out.run_id)
        report = json.loads(out.report_path.read_text())
        assert [g["gate"] for g in report["gates"]] == ["simulation", "delay_drop", "shadow"]
        digests.append(report["digest"])
    assert runs[0] == runs[1] and digests[0] == digests[1]
