"""What the executor records: lifecycle events, the executed-action trail, and their counters.

Events and executed actions are NamedTuples: one is made on every control tick, and a tuple is
the cheapest immutable record Python has. The metrics summary is a frozen pydantic model because
it leaves the process (gate reports).
"""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple

import numpy as np
from pydantic import Field

from ilgate.verdicts import Frozen


class RejectReason(StrEnum):
    """Why a chunk was refused at submission or dropped from the queue before a tick."""

    STALE = "stale"  # its observation is older than the maximum age
    REORDERED = "reordered"  # its sequence is older than the newest accepted chunk's
    DUPLICATE = "duplicate"  # its sequence was already seen (a second delivery)
    PHASE_CHANGED = "phase_changed"  # the task phase changed since it was conditioned
    STATE_DIVERGED = "state_diverged"  # the current state is too far from its conditioning state
    NOT_AUTONOMOUS = "not_autonomous"  # authority is with an operator or a stop
    AUTHORITY_CHANGED = "authority_changed"  # conditioned before the last takeover or handback
    CONTROLLER_MODE = "controller_mode"  # its actions mean something else than the controller expects
    CALIBRATION_EPOCH = "calibration_epoch"  # conditioned under another sensor calibration
    CONFIG_MISMATCH = "config_mismatch"  # produced by another policy configuration
    ACTION_BOUNDS = "action_bounds"  # a non-finite or out-of-bounds action value
    EXHAUSTED = "exhausted"  # at submission, every one of its action times is already past


# Reasons the seed calls "stale-action" rejections (004 §5.2, delay injection): the gate's table.
STALE_REASONS: tuple[RejectReason, ...] = (
    RejectReason.STALE, RejectReason.REORDERED, RejectReason.DUPLICATE, RejectReason.PHASE_CHANGED,
    RejectReason.STATE_DIVERGED, RejectReason.AUTHORITY_CHANGED,
)


class EventKind(StrEnum):
    ACCEPTED = "accepted"  # submitted and queued
    REJECTED = "rejected"  # refused at submission (reason set)
    DROPPED = "dropped"  # removed from the queue by a check before it could run again (reason set)
    EXHAUSTED = "exhausted"  # its last action time has passed: a normal end
    REPLACED = "replaced"  # a newer chunk with the "replace" rule took over
    PURGED = "purged"  # removed because authority changed
    PURGE = "purge"  # one per authority change (chunk fields empty)
    UNDERRUN = "underrun"  # first tick of a run of ticks with no valid action
    FALLBACK = "fallback"  # the phase's fallback started (same tick as UNDERRUN)
    DEADLINE_MISS = "deadline_miss"  # a chunk arrived later than obs_time + deadline


# Events after which a chunk (by id) must never contribute to an executed action again.
TERMINAL_KINDS: frozenset[EventKind] = frozenset(
    {EventKind.DROPPED, EventKind.EXHAUSTED, EventKind.REPLACED, EventKind.PURGED})


class Event(NamedTuple):
    time: float  # executor clock time of the event
    kind: EventKind
    chunk_id: str | None  # None for events not about one chunk (purge, underrun)
    sequence: int | None
    reason: RejectReason | None  # set for REJECTED and DROPPED
    detail: str = ""  # the offending value, for the log reader

    def to_record(self) -> dict:
        return {"time": self.time, "kind": str(self.kind), "chunk_id": self.chunk_id,
                "sequence": self.sequence, "reason": None if self.reason is None else str(self.reason),
                "detail": self.detail}


class ActionSource(StrEnum):
    CHUNK = "chunk"  # one chunk's row
    AGGREGATE = "aggregate"  # exp(-lambda * age) blend of several chunks' rows
    FALLBACK = "fallback"  # autonomous but no valid row: the phase's fallback
    WITHHELD = "withheld"  # authority is not autonomous: the policy sends nothing (fallback values)


class ExecutedAction(NamedTuple):
    """The action for one control tick and where it came from."""

    time: float  # the tick's time
    action: np.ndarray  # (A,) read-only
    source: ActionSource
    chunk_ids: tuple[str, ...]  # contributing chunks, oldest first; empty for fallback
    sequences: tuple[int, ...]  # their sequence numbers
    rows: tuple[int, ...]  # which row of each chunk
    weights: tuple[float, ...]  # normalised aggregation weights (1.0 for a single chunk)
    age: float | None  # oldest contributing observation's age (s): what max_age bounds
    fallback: str | None  # the FallbackKind used, when source is FALLBACK or WITHHELD

    @property
    def is_fallback(self) -> bool:
        return self.source is ActionSource.FALLBACK or self.source is ActionSource.WITHHELD

    def to_record(self) -> dict:
        return {"time": self.time, "action": self.action.tolist(), "source": str(self.source),
                "chunk_ids": list(self.chunk_ids), "sequences": list(self.sequences),
                "rows": list(self.rows), "weights": list(self.weights), "age": self.age,
                "fallback": self.fallback}


class Percentiles(Frozen):
    """p50/p95/max of a sample of seconds: the seed asks for tails and clock provenance, not means."""

    n: int = Field(description="sample size")
    p50: float | None = Field(description="median (s); None for an empty sample")
    p95: float | None = Field(description="95th percentile (s)")
    max: float | None = Field(description="largest value (s)")

    @classmethod
    def of(cls, values: list[float]) -> Percentiles:
        if not values:
            return cls(n=0, p50=None, p95=None, max=None)
        arr = np.asarray(values)
        return cls(n=len(values), p50=float(np.percentile(arr, 50)), p95=float(np.percentile(arr, 95)),
                   max=float(arr.max()))


class ExecutorMetrics(Frozen):
    """Counters of one executor run: the delay/drop gate's table row."""

    clock_domain: str = Field(description="clock all times were on (latency needs clock provenance)")
    ticks: int = Field(description="control ticks served")
    autonomous_ticks: int = Field(description="ticks under autonomous authority")
    chunk_ticks: int = Field(description="ticks served from one chunk's row")
    aggregate_ticks: int = Field(description="ticks served by blending several chunks")
    submitted: int = Field(description="chunks offered to submit()")
    accepted: int = Field(description="chunks queued")
    rejected: dict[str, int] = Field(description="refused at submission, by reason")
    dropped: dict[str, int] = Field(description="removed from the queue before running again, by reason")
    stale_rejections: int = Field(description="rejected + dropped over STALE_REASONS")
    exhausted: int = Field(description="chunks that ran to their last action time")
    replaced: int = Field(description="chunks superseded by a newer 'replace' chunk")
    purges: int = Field(description="authority changes (each purges the queue)")
    purged_chunks: int = Field(description="chunks removed by those purges")
    deadline_misses: int = Field(description="chunks that arrived later than obs_time + deadline")
    underrun_ticks: int = Field(description="autonomous ticks with no valid action (fallback executed)")
    fallback_activations: int = Field(description="runs of such ticks: how often the fallback took over")
    withheld_ticks: int = Field(description="ticks the policy was kept off the controller by authority")
    action_age: Percentiles = Field(description="age of executed chunk actions, tick time - obs_time")
