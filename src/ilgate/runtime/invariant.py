"""The hard invariant, checked from the outside: no executed action comes from an expired or
rejected chunk.

The monitor does not reuse the executor's checks. It reads only the executor's public record
(its event log and the provenance of each executed action) and the chunks' own metadata
(obs_time, max_age, action_times, actions), so a bug in the executor's bookkeeping shows up as a
violation instead of agreeing with itself.
"""

from __future__ import annotations

import math

import numpy as np

from ilgate.runtime.chunk import Chunk
from ilgate.runtime.clock import TIME_EPS
from ilgate.runtime.events import TERMINAL_KINDS, ActionSource, EventKind, ExecutedAction
from ilgate.runtime.executor import ChunkExecutor


class InvariantMonitor:
    """Call ``register`` for every chunk made (delivered or not) and ``check`` after every tick."""

    def __init__(self, executor: ChunkExecutor):
        self._ex = executor
        cap = executor.config.max_age
        self._cap = math.inf if cap is None else cap
        self._half = executor.config.control_period / 2
        self._chunks: dict[str, Chunk] = {}
        self._accepted: set[str] = set()
        self._dead: dict[str, tuple[float, str]] = {}  # chunk id -> (time, why) after which it must not run
        self._seen_events = 0
        self.checked_ticks = 0
        self.violations: list[str] = []
        # Absolute modes: the command a fallback must repeat (the last one executed).
        self._held = tuple(executor.config.initial_command or ())

    def register(self, chunk: Chunk) -> None:
        self._chunks[chunk.chunk_id] = chunk

    def _scan(self) -> None:
        events = self._ex.events
        for ev in events[self._seen_events:]:
            cid = ev.chunk_id
            if cid is None:  # fallback and authority events name no chunk
                continue
            if ev.kind is EventKind.ACCEPTED:
                self._accepted.add(cid)
            elif ev.kind is EventKind.REJECTED:
                # A rejected *copy* of an accepted chunk (duplicate delivery) leaves the original alone;
                # a chunk rejected before any acceptance must never run.
                if cid not in self._accepted:
                    self._dead.setdefault(cid, (ev.time, f"rejected ({ev.reason})"))
            elif ev.kind in TERMINAL_KINDS:
                self._dead.setdefault(cid, (ev.time, f"{ev.kind}" + (f" ({ev.reason})" if ev.reason else "")))
        self._seen_events = len(events)

    def check(self, executed: ExecutedAction) -> list[str]:
        """Violations of this tick (also appended to ``violations``)."""
        self._scan()
        self.checked_ticks += 1
        found: list[str] = []
        t = executed.time
        if executed.source is ActionSource.FALLBACK or executed.source is ActionSource.WITHHELD:
            if executed.chunk_ids:
                found.append(f"t={t}: a fallback action claims chunks {executed.chunk_ids}")
            config = self._ex.config
            if config.absolute:
                if executed.action.tolist() != list(self._held):
                    found.append(f"t={t}: fallback does not hold the last command {list(self._held)}: "
                                 f"{executed.action.tolist()}")
            else:
                motion = [v for i, v in enumerate(executed.action.tolist()) if i not in config.grippers]
                if any(v != 0.0 for v in motion):
                    found.append(f"t={t}: fallback is not zero motion: {executed.action.tolist()}")
        elif not executed.chunk_ids:
            found.append(f"t={t}: a {executed.source} action without provenance")
        oldest = -math.inf
        expected = None
        for cid, row, w in zip(executed.chunk_ids, executed.rows, executed.weights, strict=True):
            chunk = self._chunks.get(cid)
            if chunk is None:
                found.append(f"t={t}: executed chunk {cid!r} was never registered")
                continue
            intended = float(chunk.action_times[row])
            if not intended - self._half - 1e-9 <= t < intended + self._half + 1e-9:
                found.append(f"t={t}: chunk {cid!r} row {row} was intended for t={intended}")
            expected = chunk.actions[row] * w if expected is None else expected + chunk.actions[row] * w
            if chunk.clock_domain != self._ex.config.clock_domain:
                found.append(f"t={t}: chunk {cid!r} is on clock {chunk.clock_domain!r}")
            if cid not in self._accepted:
                found.append(f"t={t}: chunk {cid!r} executed without being accepted")
            if cid in self._dead:
                when, why = self._dead[cid]
                found.append(f"t={t}: chunk {cid!r} executed after it was {why} at t={when}")
            age = t - chunk.obs_time
            limit = min(chunk.max_age, self._cap)
            if age > limit + TIME_EPS:  # the same float slack the executor allows, no more
                found.append(f"t={t}: chunk {cid!r} executed at age {age:.6f}s > max_age {limit}s")
            oldest = max(oldest, age)
        if executed.chunk_ids and (executed.age is None or abs(executed.age - oldest) > 1e-9):
            found.append(f"t={t}: reported age {executed.age} != oldest contributor's {oldest}")
        if executed.chunk_ids and abs(sum(executed.weights) - 1.0) > 1e-9:
            found.append(f"t={t}: aggregation weights {executed.weights} do not sum to 1")
        if expected is not None and not np.allclose(expected, executed.action, rtol=1e-9, atol=1e-12):
            found.append(f"t={t}: action {executed.action.tolist()} is not what its provenance gives "
                         f"({expected.tolist()})")
        if executed.chunk_ids and self._ex.config.absolute:
            self._held = tuple(executed.action.tolist())
        self.violations.extend(found)
        return found
