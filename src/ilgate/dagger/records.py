"""What a DAgger run is asked to do (its hashed options) and what each finished round leaves in
``reports/<dagger_id>/dagger.json``."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from ilgate.verdicts import Frozen

__all__ = ["DaggerOptions", "PairedGain", "RECOVERY", "POLICY", "RoundRecord", "StopSignals", "TAKEOVER"]

POLICY, TAKEOVER, RECOVERY = "query", "takeover", "recovery"  # who holds authority, by label source


class DaggerOptions(Frozen):
    """What a DAgger run does besides its rounds; every field is hashed into its id."""

    rounds: int = Field(ge=1, description="correction rounds")
    episodes: int = Field(ge=1, description="rollouts per round")
    beta: float = Field(0.0, ge=0.0, le=1.0, description="fraction of ticks the expert's action is executed")
    finetune: bool = Field(False, description="continue from the previous weights instead of retraining")
    gate_episodes: int | None = Field(None, ge=1, description="rollouts per gate arm (None: the gate file's)")
    horizon: int | None = Field(None, ge=1, description="control steps per rollout (None: the task card's)")
    ood_threshold: float = Field(
        2.0, gt=0, description="the bound: OOD score (1 = held-out p95) a state may have"
    )
    request_ticks: int = Field(
        3, ge=1, description="consecutive out-of-bound ticks that request an intervention"
    )
    response_ticks: int = Field(2, ge=0, description="ticks from the request until the expert has authority")
    recovery_ticks: int = Field(
        5, ge=0, description="ticks the expert keeps driving once back inside the bound"
    )
    response_budget_s: float = Field(0.5, gt=0, description="the task's response budget for a takeover (s)")
    min_novel_fraction: float = Field(
        0.05,
        ge=0,
        le=1,
        description="coverage widens when at least this fraction of visited states is beyond "
        "the held-out p95 distance to the train frames",
    )
    max_train_states: int = Field(
        4000, ge=10, description="train frames kept for the nearest-neighbour bound"
    )


class StopSignals(Frozen):
    """004 §2.3 after one round; ``reasons`` names each that fired."""

    takeovers: int
    takeover_latency_p95_s: float | None
    response_budget_s: float
    stale_actions_after_transition: int
    success_rate: float | None  # the new checkpoint, simulation gate (unassisted, held out)
    success_rate_baseline: float | None  # the previous checkpoint, same seeds
    safety_events: int | None  # contact-force events, simulation gate, new checkpoint
    safety_events_baseline: int | None
    visited_ood_p50: float | None  # the round's visited states vs the parent's train frames
    visited_ood_p95: float | None
    novel_fraction: float | None  # visited states beyond the held-out p95 distance
    reasons: tuple[str, ...]


class PairedGain(Frozen):
    """The simulation gate's paired success difference, new checkpoint minus previous (same seeds)."""

    gain: float
    gain_lower: float | None  # one-sided 95 % lower bound
    p_value: float | None  # exact McNemar, one-sided (new better)
    pairs: int | None


class RoundRecord(Frozen):
    """One finished round of dagger.json."""

    round: int
    parent_release_id: str
    release_id: str
    processor_id: str
    checkpoint_id: str
    run_id: str
    decision: str
    success_rate: float | None
    ci_low: float | None
    seeds: tuple[int, ...]
    frames: dict[str, int]  # label source -> frames added this round
    rollout_success_assisted: float  # the round's rollouts, interventions and β mixing included
    rollout_success_unassisted: float | None  # rollouts the expert never drove, over all rollouts
    signals: StopSignals
    gain: PairedGain | None = None  # over the previous checkpoint, from the simulation gate
    wall_s: dict[str, float]  # rollout, labelling, write, freeze, train, gates (unhashed timing)
    episodes: int | None = None  # simulation gate rollouts per arm (None in journals written before it)

    def brief(self) -> dict[str, Any]:
        """The `--json` row."""
        return {"release_id": self.release_id, "checkpoint_id": self.checkpoint_id, "run_id": self.run_id,
                "decision": self.decision, "success_rate": self.success_rate, "ci_low": self.ci_low}
