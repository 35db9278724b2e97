"""Aggregation on/off: the ACT rung's own checkpoint, rolled out with and without temporal aggregation.

Seed 004 asks that ACT's gain be separated from aggregation. The rung trains without it
(``aggregation = none``: a chunk every H_e steps); the ablation rolls the *same weights* out
with it on — a chunk every step, overlapping chunks blended with ACT's weights exp(-λ·age)
(λ = lerobot's default ``temporal_ensemble_coeff`` 0.01 per step) by the chunk executor — on the
simulation gate's own held-out seeds, and pairs the episodes with the rung's own (aggregation
off) rollouts of those seeds. Only the timing contract changes; the checkpoint's files do not,
so "on" is the checkpoint's manifest with H_e = 1 and the coefficient set, never a new id.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

from pydantic import Field

from ilgate.errors import IlgateError
from ilgate.gates.base import RunContext
from ilgate.gates.runner import RunInputs, held_out_seeds
from ilgate.gates.simulation import SimulationGate, SimulationSummary
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.statistics import paired_difference
from ilgate.verdicts import Frozen

COEFF = 0.01  # lerobot ACTConfig.temporal_ensemble_coeff default (ACT's m)
GATE = "simulation"


class Ablation(Frozen):
    stage: str
    checkpoint_id: str
    coefficient: float = Field(
        description="temporal_ensemble_coeff: weights exp(-coefficient * age in steps)"
    )
    episodes: int
    success_off: float = Field(description="as trained: no aggregation, a chunk every H_e steps")
    success_on: float = Field(description="aggregation on: a chunk every step, overlaps blended")
    gain: float = Field(description="on - off, paired on the same seeds")
    gain_lower: float = Field(description="one-sided 95 % lower bound (paired bootstrap)")
    p_value: float | None = Field(description="exact McNemar, one-sided (on better than off)")
    p_value_off_better: float | None = Field(description="exact McNemar, one-sided (off better than on)")
    note: str = ""


def aggregated(policy: LoadedPolicy, coefficient: float = COEFF) -> LoadedPolicy:
    """The same weights under ACT's temporal-aggregation contract (H_e = 1, exp(-λ·age) blend)."""
    m = policy.manifest.model_copy(update={"n_action_steps": 1, "aggregation": "temporal_ensemble",
                                           "aggregation_weight": coefficient,
                                           "request_rate_hz": policy.manifest.controller_rate_hz})
    return LoadedPolicy(m, policy.folder, policy.policy)


def _rollouts(inputs: RunInputs, policy: LoadedPolicy, episodes: int | None, scratch: Path
              ) -> SimulationSummary | None:
    cfg = inputs.ladder.gate(GATE).model_copy(update={"thresholds": ()})  # measurements only
    opts = cfg.options
    if episodes is not None:
        opts = opts.model_copy(update={"episodes": episodes})
        cfg = cfg.model_copy(update={"options": opts})
    seeds = held_out_seeds(inputs.release, opts.seed, opts.episodes)
    ctx = RunContext(
        workspace=inputs.workspace,
        candidate=policy,
        baseline=None,
        release=inputs.release,
        release_path=inputs.release_path,
        processor=inputs.processor,
        config=cfg,
        seeds=seeds,
        episodes=len(seeds),
        artifacts_dir=scratch / policy.manifest.checkpoint_id,
        report_dir=scratch,
    )
    run = SimulationGate().measure(ctx)
    return run.summary if isinstance(run.summary, SimulationSummary) else None


def aggregation_ablation(
    inputs: RunInputs, stage: str, off: Sequence[bool], episodes: int | None
) -> Ablation:
    """``inputs``: the rung's representative as candidate; ``off``: its own simulation outcomes
    (empty when its gate run stopped before simulation: then they are rolled out here too)."""
    policy = inputs.candidate
    root = Path(tempfile.mkdtemp(prefix="ablation-", dir=inputs.workspace.scratch()))
    try:
        on = _rollouts(inputs, aggregated(policy), episodes, root)
        note = ""
        if not off:
            own = _rollouts(inputs, policy, episodes, root)
            off = own.successes if own else []
            note = "the rung's own gate run stopped before simulation: the off arm was rolled out here"
    finally:
        shutil.rmtree(root, ignore_errors=True)
    if on is None or not off:
        raise IlgateError(f"the simulation gate cannot roll out {stage} here (no simulator for the task)")
    n = min(len(on.successes), len(off))
    on_s, off_s = [float(x) for x in on.successes[:n]], [float(x) for x in off[:n]]
    d = paired_difference(on_s, off_s, binary=True)
    reverse = paired_difference(off_s, on_s, binary=True)
    return Ablation(stage=stage, checkpoint_id=policy.manifest.checkpoint_id, coefficient=COEFF, episodes=n,
                    success_off=sum(off_s) / n, success_on=sum(on_s) / n, gain=d.mean, gain_lower=d.lower,
                    p_value=d.p_value, p_value_off_better=reverse.p_value, note=note)
