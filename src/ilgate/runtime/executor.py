"""The chunk executor: the client that stands between a policy and a controller (004 §4.2).

It does not execute a chunk merely because it is newest. ``submit`` refuses a chunk whose
provenance does not fit (clock, sequence, config, authority, freshness, phase, state, bounds);
``tick`` re-checks every queued chunk against the current time, phase and state before any of
its rows may run, blends the survivors that cover the tick (exp(-lambda * age), 004 §3.2), and on
underrun sends the phase's validated fallback, never the last action.

Everything here is on the per-tick path, so the loop is written with plain floats, tuples and
bisect; numpy only touches the (A,) action rows and the (S,) state difference.
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_right
from collections import Counter, deque
from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ilgate.errors import ConfigError, IlgateError
from ilgate.runtime.chunk import Authority, Chunk, ControllerMode, FallbackKind, ReplacementRule
from ilgate.runtime.events import (
    STALE_REASONS, ActionSource, Percentiles, Event, EventKind, ExecutedAction, ExecutorMetrics, RejectReason,
)

_log = logging.getLogger(__name__)
_SEEN_WINDOW = 4096  # sequence numbers remembered for duplicate detection (older ones count as reordered)


class ExecutorConfig(BaseModel):
    """The controller side's contract. All times in seconds on ``clock_domain``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    clock_domain: str = Field(min_length=1, description="the one clock chunks and ticks must share")
    control_period: float = Field(gt=0, description="1/f_c (s): each action row owns one period around its time")
    controller_mode: ControllerMode = Field(
        ControllerMode.OSC_POSE_DELTA, description="what action numbers mean; chunks for another mode are refused")
    action_dim: int = Field(7, ge=1, description="A; ilgate's OSC_POSE action is 6 pose deltas + gripper")
    gripper_index: int | None = Field(6, description="action dimension held at its last value on fallback")
    initial_gripper: float = Field(-1.0, description="gripper value held before any command (robosuite: -1 open)")
    max_age: float | None = Field(
        None, gt=0, description="the controller's own cap (s) on a chunk's max_age: the policy cannot extend it")
    state_threshold: float | None = Field(
        None, gt=0, description="largest scaled L2 distance current vs conditioning state; None = no check")
    state_scale: tuple[float, ...] | None = Field(
        None, description="per-dimension divisor before the distance (e.g. train-split std)")
    aggregate: bool = Field(True, description="False: the newest valid chunk replaces the queue (no blending)")
    aggregation_lambda: float = Field(
        0.5, ge=0, description="lambda in exp(-lambda * age), 1/s; 0.5 ~ ACT's m=0.01 per step at 50 Hz")
    deadline: float | None = Field(
        None, gt=0, description="decision budget (s): a chunk arriving after obs_time + deadline is a miss")
    action_bound: float | None = Field(
        None, gt=0, description="largest |action| accepted in any dimension (1.0 for normalised OSC)")
    config_hash: str | None = Field(None, description="the policy config expected; None = not checked")
    calibration_epoch: str | None = Field(None, description="the calibration in force; None = not checked")
    fallback: dict[str, FallbackKind] = Field(
        default_factory=dict, description="phase -> controller-validated fallback; wins over the chunk's own")
    default_fallback: FallbackKind = Field(FallbackKind.HOLD, description="fallback for a phase nobody named")

    @model_validator(mode="after")
    def _check(self):
        if self.gripper_index is not None and not -self.action_dim <= self.gripper_index < self.action_dim:
            raise ValueError(f"gripper_index must index an action of dim {self.action_dim}, got {self.gripper_index}")
        if self.state_scale is not None and not all(s > 0 and math.isfinite(s) for s in self.state_scale):
            raise ValueError(f"state_scale entries must be finite and > 0, got {list(self.state_scale)}")
        if self.state_scale is not None and self.state_threshold is None:
            raise ValueError("state_scale is set but state_threshold is None: the scale would be unused")
        return self

    @classmethod
    def from_dict(cls, data: dict) -> ExecutorConfig:
        """Validate a gate-file table; pydantic's errors become one ConfigError line."""
        try:
            return cls.model_validate(data)
        except ValidationError as e:
            raise ConfigError(f"bad executor config: {_one_line(e)}") from None


def _one_line(e: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, err['loc'])) or 'config'}: {err['msg']} (got {err.get('input')!r})"
                     for err in e.errors())


class Submission(NamedTuple):
    accepted: bool
    reason: RejectReason | None  # None when accepted
    detail: str = ""  # the offending value


class ChunkExecutor:
    """Queue of accepted chunks, checked again on every control tick.

    Usage: ``submit(chunk, now)`` when a chunk arrives; ``tick(now, state, phase, authority)`` once
    per control period, sending ``.action`` of the result to the controller.
    """

    def __init__(self, config: ExecutorConfig):
        self.config = config
        self._half = config.control_period / 2
        self._cap = math.inf if config.max_age is None else config.max_age
        self._lam = config.aggregation_lambda
        thr = config.state_threshold
        self._thr2 = None if thr is None else thr * thr
        self._inv_scale = None if config.state_scale is None else 1.0 / np.asarray(config.state_scale)
        self._state_dim: int | None = None if config.state_scale is None else len(config.state_scale)
        self._queue: list[Chunk] = []
        self._now = -math.inf
        self._authority: Authority | None = None
        self._authority_changed_at = -math.inf
        self._phase: str | None = None
        self._phase_changed_at = -math.inf
        self._state: np.ndarray | None = None
        self._newest_seq = -1
        self._seen: set[int] = set()
        self._seen_order: deque[int] = deque()
        self._gripper = config.initial_gripper
        self._chunk_fallback: dict = {}
        self._in_fallback = False
        self.events: list[Event] = []  # lifecycle log, in time order; read, do not mutate
        self.trail: list[ExecutedAction] = []  # one record per tick: the provenance of what was sent
        self._ages: list[float] = []
        self._rejected: Counter[str] = Counter()
        self._dropped: Counter[str] = Counter()
        self._n = Counter()  # plain counters: ticks, submitted, accepted, ...

    # ---- inspection -------------------------------------------------------------------------

    @property
    def queue(self) -> tuple[Chunk, ...]:
        return tuple(self._queue)

    @property
    def authority(self) -> Authority | None:
        return self._authority

    def effective_max_age(self, chunk: Chunk) -> float:
        return min(chunk.max_age, self._cap)

    # ---- submission -------------------------------------------------------------------------

    def submit(self, chunk: Chunk, now: float) -> Submission:
        """Queue ``chunk`` if it passes every check; otherwise log and return the reason."""
        if chunk.clock_domain != self.config.clock_domain:
            raise IlgateError(f"chunk {chunk.chunk_id!r} is on clock {chunk.clock_domain!r} but the executor runs "
                              f"on {self.config.clock_domain!r}: refusing to mix clock domains")
        if chunk.actions.shape[1] != self.config.action_dim:
            raise ConfigError(f"chunk {chunk.chunk_id!r} has action dim {chunk.actions.shape[1]}, "
                              f"the executor expects {self.config.action_dim}")
        self._check_state_dim(chunk.state, f"chunk {chunk.chunk_id!r} state")
        self._advance(now)
        self._n["submitted"] += 1
        reason, detail = self._admission(chunk, now)
        if reason is not None:
            self._rejected[reason] += 1
            self.events.append(Event(now, EventKind.REJECTED, chunk.chunk_id, chunk.sequence, reason, detail))
            if _log.isEnabledFor(logging.DEBUG):
                _log.debug("rejected chunk %s (seq %d): %s %s", chunk.chunk_id, chunk.sequence, reason, detail)
            return Submission(False, reason, detail)
        self._newest_seq = chunk.sequence
        self._chunk_fallback = chunk.fallback
        self._queue.append(chunk)  # sequence only grows, so the queue stays oldest-first
        self._n["accepted"] += 1
        self.events.append(Event(now, EventKind.ACCEPTED, chunk.chunk_id, chunk.sequence, None))
        return Submission(True, None)

    def _admission(self, c: Chunk, now: float) -> tuple[RejectReason | None, str]:
        seq = c.sequence
        if seq in self._seen:
            return RejectReason.DUPLICATE, f"sequence {seq} already seen"
        if seq < self._newest_seq:
            return RejectReason.REORDERED, f"sequence {seq} < newest accepted {self._newest_seq}"
        self._remember(seq)
        age = now - c.obs_time
        if self.config.deadline is not None and age > self.config.deadline:
            self._n["deadline_misses"] += 1
            self.events.append(Event(now, EventKind.DEADLINE_MISS, c.chunk_id, seq, None,
                                     f"arrived {age:.4f}s after its observation > deadline {self.config.deadline}"))
        cfg = self.config
        if cfg.config_hash is not None and c.config_hash != cfg.config_hash:
            return RejectReason.CONFIG_MISMATCH, f"config {c.config_hash!r} != {cfg.config_hash!r}"
        if c.controller_mode != cfg.controller_mode:
            return RejectReason.CONTROLLER_MODE, f"mode {c.controller_mode} != {cfg.controller_mode}"
        if cfg.calibration_epoch is not None and c.calibration_epoch != cfg.calibration_epoch:
            return RejectReason.CALIBRATION_EPOCH, f"epoch {c.calibration_epoch!r} != {cfg.calibration_epoch!r}"
        if self._authority is not None and self._authority != Authority.AUTONOMOUS:
            return RejectReason.NOT_AUTONOMOUS, f"authority is {self._authority}"
        if c.obs_time < self._authority_changed_at:
            return RejectReason.AUTHORITY_CHANGED, (f"observed at {c.obs_time} before the authority change "
                                                    f"at {self._authority_changed_at}")
        limit = min(c.max_age, self._cap)
        if age > limit:
            return RejectReason.STALE, f"age {age:.4f}s > max_age {limit}s"
        if now >= c._times[-1] + self._half:
            return RejectReason.EXHAUSTED, f"last action time {c._times[-1]} already past at {now}"
        if self._phase is not None and (c.phase != self._phase or c.obs_time < self._phase_changed_at):
            return RejectReason.PHASE_CHANGED, f"conditioned in {c.phase!r}, phase is {self._phase!r}"
        if self._state is not None and self._thr2 is not None:
            d2 = self._dist2(c.state, self._state)
            if not d2 <= self._thr2:  # written this way so that a NaN distance is refused
                return RejectReason.STATE_DIVERGED, f"state distance {math.sqrt(d2):.4g} > {cfg.state_threshold}"
        a = c.actions
        if not np.isfinite(a).all():
            return RejectReason.ACTION_BOUNDS, "non-finite action value"
        if cfg.action_bound is not None and np.abs(a).max() > cfg.action_bound:
            return RejectReason.ACTION_BOUNDS, f"|action| {np.abs(a).max():.4g} > bound {cfg.action_bound}"
        return None, ""

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._seen_order.append(seq)
        if len(self._seen_order) > _SEEN_WINDOW:
            self._seen.discard(self._seen_order.popleft())

    # ---- the control tick -------------------------------------------------------------------

    def tick(self, now: float, current_state, current_phase: str, authority: Authority | str) -> ExecutedAction:
        """The action to send at ``now``, with its provenance. Call once per control period."""
        self._advance(now)
        self._n["ticks"] += 1
        if type(current_state) is not np.ndarray:
            current_state = np.asarray(current_state, dtype=np.float64)
        if current_state.shape != (self._state_dim,):
            self._check_state_dim(current_state, "current_state")
        if authority != self._authority:
            authority = Authority(authority)
            if self._authority is not None:
                self._purge(now, authority)
            self._authority = authority
        if current_phase != self._phase:
            if self._phase is not None:
                self._phase_changed_at = now
            self._phase = current_phase
        self._state = current_state
        if authority != Authority.AUTONOMOUS:
            self._n["withheld_ticks"] += 1
            self._in_fallback = False  # after handback, an empty queue is a fresh fallback activation
            return self._fallback(now, ActionSource.WITHHELD)
        self._n["autonomous_ticks"] += 1

        half, thr2 = self._half, self._thr2
        keep: list[Chunk] = []
        cands: list[tuple[Chunk, int, float]] = []  # (chunk, row, age), oldest first
        for c in self._queue:
            times = c._times
            if now >= times[-1] + half:
                self._remove(c, now, EventKind.EXHAUSTED, None, "")
                continue
            age = now - c.obs_time
            if age > c.max_age or age > self._cap:
                self._remove(c, now, EventKind.DROPPED, RejectReason.STALE, f"age {age:.4f}s")
            elif c.phase != current_phase:
                self._remove(c, now, EventKind.DROPPED, RejectReason.PHASE_CHANGED, f"phase is {current_phase!r}")
            elif thr2 is not None and not (d2 := self._dist2(c.state, current_state)) <= thr2:
                self._remove(c, now, EventKind.DROPPED, RejectReason.STATE_DIVERGED, f"distance {math.sqrt(d2):.4g}")
            else:
                keep.append(c)
                k = bisect_right(times, now + half) - 1
                if k >= 0 and now < times[k] + half:
                    cands.append((c, k, age))
        self._queue = keep
        if not cands:
            return self._underrun(now)

        newest, k, age = cands[-1]
        if not self.config.aggregate or newest.replacement is ReplacementRule.REPLACE or not newest.aggregation_eligible:
            self._replace_older(newest, now)
            return self._executed(now, newest.actions[k], ActionSource.CHUNK, (newest,), (k,), (1.0,), age)
        contrib = [t for t in cands if t[0].aggregation_eligible]
        if len(contrib) == 1:
            return self._executed(now, newest.actions[k], ActionSource.CHUNK, (newest,), (k,), (1.0,), age)
        ages = [t[2] for t in contrib]
        youngest, lam = min(ages), self._lam
        # Relative to the youngest: the normalised weights are the same and exp never underflows.
        raw = [math.exp(-lam * (a - youngest)) for a in ages]
        total = sum(raw)
        weights = tuple(w / total for w in raw)
        action = contrib[0][0].actions[contrib[0][1]] * weights[0]
        for (c, row, _), w in zip(contrib[1:], weights[1:]):
            action += c.actions[row] * w
        action.setflags(write=False)
        return self._executed(now, action, ActionSource.AGGREGATE, tuple(t[0] for t in contrib),
                              tuple(t[1] for t in contrib), weights, max(ages))

    def _executed(self, now, action, source, chunks, rows, weights, age) -> ExecutedAction:
        self._in_fallback = False
        gi = self.config.gripper_index
        if gi is not None:
            self._gripper = float(action[gi])
        self._n["aggregate_ticks" if source is ActionSource.AGGREGATE else "chunk_ticks"] += 1
        self._ages.append(age)
        rec = ExecutedAction(now, action, source, tuple(c.chunk_id for c in chunks),
                             tuple(c.sequence for c in chunks), rows, weights, age, None)
        self.trail.append(rec)
        return rec

    def _underrun(self, now: float) -> ExecutedAction:
        self._n["underrun_ticks"] += 1
        if not self._in_fallback:
            self._in_fallback = True
            self._n["fallback_activations"] += 1
            self.events.append(Event(now, EventKind.UNDERRUN, None, None, None, f"phase {self._phase!r}"))
            self.events.append(Event(now, EventKind.FALLBACK, None, None, None, str(self._fallback_kind())))
        return self._fallback(now, ActionSource.FALLBACK)

    def _fallback_kind(self) -> FallbackKind:
        # The controller's validated table first: the learned policy does not own the watchdog.
        phase = self._phase
        return (self.config.fallback.get(phase) or self._chunk_fallback.get(phase)
                or self.config.default_fallback)

    def _fallback(self, now: float, source: ActionSource) -> ExecutedAction:
        # Zero motion, gripper held: never a replay of the last action (004 §4.2).
        action = np.zeros(self.config.action_dim)
        gi = self.config.gripper_index
        if gi is not None:
            action[gi] = self._gripper
        action.setflags(write=False)
        rec = ExecutedAction(now, action, source, (), (), (), (), None, str(self._fallback_kind()))
        self.trail.append(rec)
        return rec

    # ---- queue maintenance ------------------------------------------------------------------

    def _remove(self, c: Chunk, now: float, kind: EventKind, reason: RejectReason | None, detail: str) -> None:
        if reason is not None:
            self._dropped[reason] += 1
        else:
            self._n[str(kind)] += 1
        self.events.append(Event(now, kind, c.chunk_id, c.sequence, reason, detail))

    def _replace_older(self, newest: Chunk, now: float) -> None:
        i = self._queue.index(newest)
        for c in self._queue[:i]:
            self._remove(c, now, EventKind.REPLACED, None, f"by {newest.chunk_id}")
        del self._queue[:i]

    def _purge(self, now: float, new: Authority) -> None:
        self._n["purges"] += 1
        self.events.append(Event(now, EventKind.PURGE, None, None, None, f"{self._authority} -> {new}"))
        for c in self._queue:
            self._n["purged_chunks"] += 1
            self.events.append(Event(now, EventKind.PURGED, c.chunk_id, c.sequence, None, f"-> {new}"))
        self._queue = []
        self._authority_changed_at = now

    # ---- helpers ----------------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        if not now >= self._now:
            raise IlgateError(f"time must be monotonic on clock {self.config.clock_domain!r}: "
                              f"got {now!r} after {self._now!r}")
        self._now = now

    def _check_state_dim(self, state: np.ndarray, what: str) -> None:
        if state.ndim != 1:
            raise ConfigError(f"{what} must be a vector, got shape {state.shape}")
        if self._state_dim is None:
            self._state_dim = state.shape[0]
        elif state.shape[0] != self._state_dim:
            raise ConfigError(f"{what} has {state.shape[0]} dims, expected {self._state_dim}")

    def _dist2(self, a: np.ndarray, b: np.ndarray) -> float:
        d = a - b
        if self._inv_scale is not None:
            d *= self._inv_scale
        return float(np.dot(d, d))

    def metrics(self) -> ExecutorMetrics:
        n = self._n
        stale = sum(self._rejected[r] + self._dropped[r] for r in STALE_REASONS)
        return ExecutorMetrics(
            clock_domain=self.config.clock_domain, ticks=n["ticks"], autonomous_ticks=n["autonomous_ticks"],
            chunk_ticks=n["chunk_ticks"], aggregate_ticks=n["aggregate_ticks"], submitted=n["submitted"],
            accepted=n["accepted"], rejected={str(k): v for k, v in sorted(self._rejected.items())},
            dropped={str(k): v for k, v in sorted(self._dropped.items())}, stale_rejections=stale,
            exhausted=n[str(EventKind.EXHAUSTED)], replaced=n[str(EventKind.REPLACED)], purges=n["purges"],
            purged_chunks=n["purged_chunks"], deadline_misses=n["deadline_misses"],
            underrun_ticks=n["underrun_ticks"], fallback_activations=n["fallback_activations"],
            withheld_ticks=n["withheld_ticks"], action_age=Percentiles.of(self._ages))
