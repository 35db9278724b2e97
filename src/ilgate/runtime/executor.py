"""The chunk executor: the client that stands between a policy and a controller (004 §4.2).

It does not execute a chunk merely because it is newest. ``observe`` tells it the tick's phase,
state and authority; ``submit`` refuses a chunk whose provenance does not fit them (clock,
sequence, config, authority, freshness, phase, state, bounds); ``tick`` re-checks every queued
chunk against the current time, phase and state before any of its rows may run, blends the
survivors that cover the tick (exp(-lambda * age), 004 §3.2), and on underrun sends the phase's
validated fallback, never the last action. Ages meet max_age and the deadline with
``clock.TIME_EPS`` of slack, so float error in tick-built times never decides.

Everything in ``tick`` runs every control period, so the loop uses plain floats, tuples and
bisect; numpy only touches the (A,) action rows and the (S,) state differences.
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_right
from collections import Counter, deque
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from ilgate.errors import ConfigError, IlgateError
from ilgate.runtime.chunk import Authority, Chunk, FallbackKind, ReplacementRule
from ilgate.runtime.clock import TIME_EPS
from ilgate.runtime.config import ExecutorConfig
from ilgate.runtime.events import (
    STALE_REASONS,
    ActionSource,
    Event,
    EventKind,
    ExecutedAction,
    ExecutorMetrics,
    Percentiles,
    RejectReason,
)

_log = logging.getLogger(__name__)
_SEEN_WINDOW = 4096  # sequence numbers remembered for duplicate detection (older ones count as reordered)


class Submission(NamedTuple):
    accepted: bool
    reason: RejectReason | None  # None when accepted
    detail: str = ""  # the offending value


class ChunkExecutor:
    """Queue of accepted chunks, checked again on every control tick.

    Usage, once per control period: ``observe(now, state, phase, authority)``, then
    ``submit(chunk, now)`` for each chunk that arrived, then ``tick(now, state, phase, authority)``,
    sending ``.action`` of the result to the controller. Without ``observe`` a chunk is checked
    against the previous tick's phase and state, so one conditioned in a phase entered this very
    tick would be refused as phase_changed.
    """

    def __init__(self, config: ExecutorConfig):
        self.config = config
        self._half = config.control_period / 2
        self._cap = math.inf if config.max_age is None else config.max_age
        self._deadline = math.inf if config.deadline is None else config.deadline
        self._lam = config.aggregation_lambda
        thr = config.state_threshold
        self._state_check = thr is not None  # off: no state distance is computed, so none is judged
        self._thr = math.inf if thr is None else thr
        self._thr2 = self._thr * self._thr
        # Allowance per control period of age (see _invalid): 0 keeps a fixed threshold.
        self._step_allow = config.state_step / config.control_period if thr is not None else 0.0
        self._inv_scale = None if config.state_scale is None else 1.0 / np.asarray(config.state_scale)
        self._state_dim: int | None = None if config.state_scale is None else len(config.state_scale)
        self._queue: list[Chunk] = []
        self._now = -math.inf
        self._authority: Authority | None = None
        self._authority_changed_at = -math.inf
        self._phase: str | None = None
        self._phase_changed_at = -math.inf
        self._state: np.ndarray | None = None  # the last tick's state, pre-scaled by 1/state_scale
        self._qstates: np.ndarray | None = None  # (n, S) scaled states of the queue; None = rebuild
        self._newest_seq = -1
        self._seen: set[int] = set()
        self._seen_order: deque[int] = deque()
        # What the fallback holds: the grippers' last values (delta modes), or the whole last
        # command (absolute modes, where zero would be a command to go to 0).
        if config.absolute and config.initial_command is None:
            raise ConfigError(f"controller mode {config.controller_mode} is absolute: the executor needs "
                              "initial_command, the command in force before any chunk runs (holding zero "
                              "would command every joint to 0)")
        self._grippers = {g: config.initial_gripper for g in config.grippers}
        self._range: tuple[np.ndarray, np.ndarray] | None = (
            (np.asarray(config.action_range[0], dtype=np.float64),
             np.asarray(config.action_range[1], dtype=np.float64))
            if config.action_range is not None else None)  # (A,), (A,)
        held = np.asarray(config.initial_command if config.absolute else (), dtype=np.float64)
        held.setflags(write=False)
        self._held: np.ndarray = held
        self._chunk_fallback: Mapping[str, FallbackKind] = {}
        self._in_fallback = False
        self.events: list[Event] = []  # lifecycle log, in time order; read, do not mutate
        self.trail: list[ExecutedAction] = []  # one record per tick: the provenance of what was sent
        self._ages: list[float] = []
        self._rejected: Counter[str] = Counter()
        self._dropped: Counter[str] = Counter()
        self._n: Counter[str] = Counter()  # plain counters: ticks, submitted, accepted, ...

    # ---- inspection -------------------------------------------------------------------------

    @property
    def queue(self) -> tuple[Chunk, ...]:
        return tuple(self._queue)

    @property
    def authority(self) -> Authority | None:
        return self._authority

    # ---- submission -------------------------------------------------------------------------

    def submit(self, chunk: Chunk, now: float) -> Submission:
        """Queue ``chunk`` if it passes every check; otherwise log and return the reason."""
        if chunk.clock_domain != self.config.clock_domain:
            raise IlgateError(
                f"chunk {chunk.chunk_id!r} is on clock {chunk.clock_domain!r} but the executor runs "
                f"on {self.config.clock_domain!r}: refusing to mix clock domains"
            )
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
                _log.debug(
                    "rejected chunk %s (seq %d): %s %s", chunk.chunk_id, chunk.sequence, reason, detail
                )
            return Submission(False, reason, detail)
        self._newest_seq = chunk.sequence
        self._chunk_fallback = chunk.fallback
        self._queue.append(chunk)  # sequence only grows, so the queue stays oldest-first
        self._qstates = None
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
        if age > self._deadline + TIME_EPS:
            self._n["deadline_misses"] += 1
            self.events.append(
                Event(
                    now,
                    EventKind.DEADLINE_MISS,
                    c.chunk_id,
                    seq,
                    None,
                    f"arrived {age:.4f}s after its observation > deadline {self.config.deadline}",
                )
            )
        cfg = self.config
        if cfg.config_hash is not None and c.config_hash != cfg.config_hash:
            return RejectReason.CONFIG_MISMATCH, f"config {c.config_hash!r} != {cfg.config_hash!r}"
        if c.controller_mode != cfg.controller_mode:
            return RejectReason.CONTROLLER_MODE, f"mode {c.controller_mode} != {cfg.controller_mode}"
        if cfg.calibration_epoch is not None and c.calibration_epoch != cfg.calibration_epoch:
            return (
                RejectReason.CALIBRATION_EPOCH,
                f"epoch {c.calibration_epoch!r} != {cfg.calibration_epoch!r}",
            )
        if self._authority is not None and self._authority != Authority.AUTONOMOUS:
            return RejectReason.NOT_AUTONOMOUS, f"authority is {self._authority}"
        if c.obs_time < self._authority_changed_at:
            return RejectReason.AUTHORITY_CHANGED, (f"observed at {c.obs_time} before the authority change "
                                                    f"at {self._authority_changed_at}")
        limit = min(c.max_age, self._cap)
        if age > limit + TIME_EPS:
            return RejectReason.STALE, f"age {age:.4f}s > max_age {limit}s"
        if now >= c._times[-1] + self._half:
            return RejectReason.EXHAUSTED, f"last action time {c._times[-1]} already past at {now}"
        if self._phase is not None:  # phase and state as last observed (none before the first tick)
            if c.obs_time < self._phase_changed_at:
                return RejectReason.PHASE_CHANGED, (f"observed at {c.obs_time} before the phase change "
                                                    f"at {self._phase_changed_at}")
            d2 = None if not self._state_check or self._state is None else self._dist2(c.state, self._state)
            bad = self._invalid(c, age, self._phase, d2)
            if bad is not None:
                return bad
        a = c.actions
        if not np.isfinite(a).all():
            return RejectReason.ACTION_BOUNDS, "non-finite action value"
        if cfg.action_bound is not None and np.abs(a).max() > cfg.action_bound:
            return RejectReason.ACTION_BOUNDS, f"|action| {np.abs(a).max():.4g} > bound {cfg.action_bound}"
        if self._range is not None:
            lo, hi = self._range
            out = (a < lo) | (a > hi)  # (K, A)
            if out.any():
                row, dim = (int(v) for v in np.argwhere(out)[0])
                return RejectReason.ACTION_BOUNDS, (f"action[{row}, {dim}] = {a[row, dim]:.4g} outside "
                                                    f"[{lo[dim]:.4g}, {hi[dim]:.4g}]")
        return None, ""

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._seen_order.append(seq)
        if len(self._seen_order) > _SEEN_WINDOW:
            self._seen.discard(self._seen_order.popleft())

    # ---- the control tick -------------------------------------------------------------------

    def observe(self, now: float, current_state, current_phase: str, authority: Authority | str) -> None:
        """Learn the phase, state and authority in force at ``now``, before that tick's arrivals.

        A phase change here marks ``now``: a chunk observed earlier is refused even if the phase
        comes back, one observed at ``now`` in the new phase is admitted. An authority change
        purges the queue. ``tick`` observes too, so calling this is only needed before ``submit``.
        """
        self._advance(now)
        if type(current_state) is not np.ndarray:
            current_state = np.asarray(current_state, dtype=np.float64)
        if current_state.shape != (self._state_dim,):
            self._check_state_dim(current_state, "current_state")
        if authority != self._authority:
            try:
                authority = Authority(authority)
            except ValueError:
                raise IlgateError(f"unknown authority {authority!r}; expected one of "
                                  f"{[a.value for a in Authority]}") from None
            if self._authority is not None:
                self._purge(now, authority)
            self._authority = authority
        if current_phase != self._phase:
            if self._phase is not None:
                self._phase_changed_at = now
            self._phase = current_phase
        if self._inv_scale is not None:
            current_state = current_state * self._inv_scale
        self._state = current_state

    def tick(
        self, now: float, current_state, current_phase: str, authority: Authority | str
    ) -> ExecutedAction:
        """The action to send at ``now``, with its provenance. Call once per control period."""
        self.observe(now, current_state, current_phase, authority)
        self._n["ticks"] += 1
        current_state = self._state
        if self._authority != Authority.AUTONOMOUS:
            self._n["withheld_ticks"] += 1
            self._in_fallback = False  # after handback, an empty queue is a fresh fallback activation
            return self._fallback(now, ActionSource.WITHHELD)
        self._n["autonomous_ticks"] += 1

        half, queue = self._half, self._queue
        dist2 = self._queue_dist2(current_state)
        keep: list[Chunk] = []
        cands: list[tuple[Chunk, int, float]] = []  # (chunk, row, age), oldest first
        for i, c in enumerate(queue):
            times = c._times
            if now >= times[-1] + half:
                self._remove(c, now, EventKind.EXHAUSTED, None, "")
                continue
            age = now - c.obs_time
            bad = self._invalid(c, age, current_phase, None if dist2 is None else dist2[i])
            if bad is not None:
                self._remove(c, now, EventKind.DROPPED, *bad)
                continue
            keep.append(c)
            k = bisect_right(times, now + half) - 1  # the row whose slot [t_k - T/2, t_k + T/2) holds now
            if k >= 0 and now < times[k] + half:
                cands.append((c, k, age))
        if len(keep) != len(queue):
            self._queue, self._qstates = keep, None
        if not cands:
            return self._underrun(now)

        newest, k, age = cands[-1]
        alone = newest.replacement is ReplacementRule.REPLACE or not newest.aggregation_eligible
        if alone or not self.config.aggregate:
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
        rows = np.array([c.actions[row] for c, row, _ in contrib])  # (n, A)
        action = np.dot(weights, rows)  # (A,): one BLAS call beats n numpy ops
        action.setflags(write=False)
        return self._executed(now, action, ActionSource.AGGREGATE, tuple(t[0] for t in contrib),
                              tuple(t[1] for t in contrib), weights, max(ages))

    def covers(self, now: float) -> bool:
        """Whether ``tick(now, …)`` would send a chunk row, judged on what ``observe`` saw; no side effects.

        A client uses it to request a new chunk at once when the queue cannot serve this tick (a
        rejection or a phase change emptied it) instead of waiting for the next scheduled request.
        """
        if self._authority is not None and self._authority != Authority.AUTONOMOUS:
            return True  # nothing runs while authority is elsewhere: no reason to replan
        half = self._half
        dist2 = None if self._state is None else self._queue_dist2(self._state)
        for i, c in enumerate(self._queue):
            times = c._times
            if now >= times[-1] + half:
                continue
            if self._phase is not None and self._invalid(c, now - c.obs_time, self._phase,
                                                         None if dist2 is None else dist2[i]) is not None:
                continue
            k = bisect_right(times, now + half) - 1
            if k >= 0 and now < times[k] + half:
                return True
        return False

    def _invalid(self, c: Chunk, age: float, phase: str, d2: float | None) -> tuple[RejectReason, str] | None:
        """Freshness, phase and state checks of a chunk (None: valid). ``d2``: its squared state distance."""
        if age > c.max_age + TIME_EPS or age > self._cap + TIME_EPS:
            return RejectReason.STALE, f"age {age:.4f}s > max_age {min(c.max_age, self._cap)}s"
        if c.phase != phase:
            return RejectReason.PHASE_CHANGED, f"conditioned in {c.phase!r}, phase is {phase!r}"
        if d2 is not None:
            # The robot executing the chunk moves away from the chunk's conditioning state by
            # about one step of motion per period; divergence is moving *more* than that.
            thr2 = self._thr2 if not self._step_allow else (self._thr + self._step_allow * max(age, 0.0)) ** 2
            if not d2 <= thr2:  # written this way so that a NaN distance is refused
                limit = f"{math.sqrt(thr2):.4g}" if self._step_allow else f"{self._thr}"
                return RejectReason.STATE_DIVERGED, f"state distance {math.sqrt(d2):.4g} > {limit}"
        return None

    def _queue_dist2(self, state: np.ndarray) -> list[float] | None:
        """Squared scaled distance of every queued chunk's state to ``state`` (already scaled)."""
        if not self._state_check or not self._queue:
            return None
        if (
            self._qstates is None
        ):  # the queue changes about once per inference, ticks come K/H_e times as often
            q = np.stack([c.state for c in self._queue])  # (n, S)
            self._qstates = q if self._inv_scale is None else q * self._inv_scale
        d = self._qstates - state  # (n, S)
        return np.einsum("ij,ij->i", d, d).tolist()  # (n,)

    def _executed(self, now, action, source, chunks, rows, weights, age) -> ExecutedAction:
        self._in_fallback = False
        if self.config.absolute:
            self._held = action
        else:
            for g in self._grippers:
                self._grippers[g] = float(action[g])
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
        if phase is None:  # nothing observed yet: no phase to look up
            return self.config.default_fallback
        return (self.config.fallback.get(phase) or self._chunk_fallback.get(phase)
                or self.config.default_fallback)

    def _fallback(self, now: float, source: ActionSource) -> ExecutedAction:
        # Delta modes: zero motion, grippers held — never a replay of the last action (004 §4.2).
        # Absolute modes: the last command again, which is what holding still means there.
        if self.config.absolute:
            action = self._held
        else:
            action = np.zeros(self.config.action_dim)
            for g, value in self._grippers.items():
                action[g] = value
            action.setflags(write=False)
        rec = ExecutedAction(now, action, source, (), (), (), (), None, str(self._fallback_kind()))
        self.trail.append(rec)
        return rec

    # ---- queue maintenance ------------------------------------------------------------------

    def _remove(
        self, c: Chunk, now: float, kind: EventKind, reason: RejectReason | None, detail: str
    ) -> None:
        if reason is not None:
            self._dropped[reason] += 1
            if _log.isEnabledFor(logging.DEBUG):
                _log.debug(
                    "dropped chunk %s (seq %d) at %s: %s %s", c.chunk_id, c.sequence, now, reason, detail
                )
        else:
            self._n[str(kind)] += 1
        self.events.append(Event(now, kind, c.chunk_id, c.sequence, reason, detail))

    def _replace_older(self, newest: Chunk, now: float) -> None:
        i = self._queue.index(newest)
        for c in self._queue[:i]:
            self._remove(c, now, EventKind.REPLACED, None, f"by {newest.chunk_id}")
        if i:
            del self._queue[:i]
            self._qstates = None

    def _purge(self, now: float, new: Authority) -> None:
        self._n["purges"] += 1
        self.events.append(Event(now, EventKind.PURGE, None, None, None, f"{self._authority} -> {new}"))
        for c in self._queue:
            self._n["purged_chunks"] += 1
            self.events.append(Event(now, EventKind.PURGED, c.chunk_id, c.sequence, None, f"-> {new}"))
        self._queue, self._qstates = [], None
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

    def _dist2(self, chunk_state: np.ndarray, state: np.ndarray) -> float:
        """Squared scaled distance of one (unscaled) chunk state to ``state`` (already scaled)."""
        d = chunk_state - state if self._inv_scale is None else chunk_state * self._inv_scale - state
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
