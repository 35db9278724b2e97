"""The ladder's timing table: each rung's chunk contract beside what its inference costs here.

Rungs differ in what a chunk costs to compute (ACT: one forward pass; diffusion: a denoising
step per `num_inference_steps`) and in how long the executor waits for one (the deadline, H_e
control ticks by default). delay_drop times every `predict_chunk` of the candidate and writes the
times beside its artifacts (`measured_latency.unhashed.json`); its hashed deadline-miss rates come
from the injected latency grid. Per rung, from its representative seed's gate run, the table puts
K, H_e and the deadline next to the measured p50 / p95 and the deadline-miss rates of the nominal
profile and the grid's worst. Measured times vary from run to run: the rows go in ladder.json's
``unhashed`` part, never into the ladder's digest.
"""

from __future__ import annotations

import json
from pathlib import Path

from ilgate.gates.delay_drop import MEASURED_FILE
from ilgate.policies.checkpoint import CheckpointManifest
from ilgate.verdicts import Frozen

GATE = "delay_drop"


class TimingRow(Frozen):
    stage: str
    chunk_size: int  # K
    n_action_steps: int  # H_e
    deadline_ms: float  # H_e control ticks (the timing contract's default deadline)
    inference_p50_ms: float | None  # None: delay_drop did not run or measure
    inference_p95_ms: float | None
    inference_p95_ticks: int | None  # floor(p95 / control period): what latency grid it needs
    deadline_miss_rate_nominal: float | None
    deadline_miss_rate_max: float | None


def timing_row(stage: str, manifest: CheckpointManifest, report_dir: Path,
               metrics: dict[str, float]) -> TimingRow:
    """``stage``'s row from its representative's manifest, gate-run folder and metrics."""
    summary = _measured(report_dir / "artifacts" / GATE / MEASURED_FILE)

    def ms(key: str) -> float | None:
        return round(summary[key] * 1000, 3) if key in summary else None

    return TimingRow(
        stage=stage, chunk_size=manifest.chunk_size, n_action_steps=manifest.n_action_steps,
        deadline_ms=round(1000 * manifest.n_action_steps / manifest.controller_rate_hz, 3),
        inference_p50_ms=ms("p50_s"), inference_p95_ms=ms("p95_s"),
        inference_p95_ticks=summary.get("p95_steps"),
        deadline_miss_rate_nominal=metrics.get(f"{GATE}.deadline_miss_rate.nominal"),
        deadline_miss_rate_max=metrics.get(f"{GATE}.deadline_miss_rate.max"))


def _measured(path: Path) -> dict:
    """The measured file's summary; empty when the gate did not measure (or the file is unreadable)."""
    try:
        summary = json.loads(path.read_text()).get("summary")
    except (OSError, ValueError, AttributeError):
        return {}
    return summary if isinstance(summary, dict) and summary.get("n") else {}


def markdown(rows: list[dict]) -> list[str]:
    """The table's lines for ladder.md (rows as ladder.json holds them)."""
    if not rows:
        return []

    def f(value, spec: str = ".1f") -> str:
        return "—" if value is None else format(value, spec)

    lines = ["", "## Inference and deadlines (measured here, outside the ladder's digest)", "",
             "predict_chunk wall time on this machine as delay_drop measured it (representative seed), "
             "against the deadline of H_e control ticks; deadline-miss rates from the injected latency grid.",
             "", "| rung | K | H_e | deadline (ms) | inference p50 / p95 (ms) | p95 in ticks | "
             "deadline misses nominal / worst |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['stage']} | {r['chunk_size']} | {r['n_action_steps']} | {f(r['deadline_ms'], '.0f')} | "
            f"{f(r['inference_p50_ms'])} / {f(r['inference_p95_ms'])} | {f(r['inference_p95_ticks'], 'd')} | "
            f"{f(r['deadline_miss_rate_nominal'], '.3f')} / {f(r['deadline_miss_rate_max'], '.3f')} |")
    return lines
