"""Who labels and who drives in a DAgger rollout: the scripted expert as a labeller of any state
(:class:`Labeller`) and the authority hand-offs tick by tick (:class:`Intervention`)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ilgate.dagger.records import POLICY, RECOVERY, TAKEOVER, DaggerOptions
from ilgate.gates.ood import OodScorer
from ilgate.runtime import ActionSource, Authority
from ilgate.sim import envs
from ilgate.sim.tasks import Task


# ---- the labelling expert -------------------------------------------------------------------
class Labeller:
    """The scripted expert as a labeller of any state (a ``plant.Proposer``).

    Its phase machine normally advances itself; when the task's state-phase rule puts the state
    two or more phases away from the expert's (the learner grasped, carried or dropped the object
    on its own), or the learner has brought the hand down to the object while the expert would
    still approach, the expert re-plans from that phase (``sync``). Its time is measured apart
    from the rollout's (``seconds``)."""

    def __init__(self, task: Task, operator: str, phases: Sequence[str]):
        self.expert = task.make_expert(operator)
        self.rule = task.phase_tracker(phases)
        self.phases = list(phases)
        self.phase = self.phases[0]
        self.syncs = 0
        self.seconds = 0.0

    def reset(self, env: envs.SimEnv) -> None:
        t0 = time.perf_counter()
        self.expert.reset(env)
        self.rule.reset(env)
        self.phase = self.phases[0]
        self.seconds += time.perf_counter() - t0

    def act(self, env: envs.SimEnv) -> tuple[np.ndarray, str]:
        t0 = time.perf_counter()
        seen, mine = self.rule.phase(env), self.expert.phase
        i, j = self._index(seen), self._index(mine)
        if abs(i - j) >= 2 or (j == 0 and i == 1):
            self.expert.sync(env, seen)
            self.syncs += 1
        action, self.phase = self.expert.act(env)
        self.seconds += time.perf_counter() - t0
        return action, self.phase

    def _index(self, phase: str) -> int:
        return self.phases.index(phase) if phase in self.phases else 0


# ---- who drives -----------------------------------------------------------------------------
@dataclass
class Intervention:
    """Authority, tick by tick, and what the plant is sent (``closed_loop.rollout``'s hooks)."""

    scorer: OodScorer
    obs_keys: list[str]
    opts: DaggerOptions
    force_limit: float
    rng: np.random.Generator | None  # β mixture draws (None when β = 0)
    mode: str = POLICY
    run: int = 0  # consecutive out-of-bound ticks while the policy drives
    first_flag: int | None = None
    requested: int | None = None
    back: int = 0
    scores: list[float] = field(default_factory=list)
    modes: list[str] = field(default_factory=list)
    latencies: list[int] = field(default_factory=list)  # ticks from leaving the bound to expert authority
    handbacks: list[int] = field(default_factory=list)
    transfers: list[int] = field(default_factory=list)  # ticks authority went to the expert
    expert_sent: list[bool] = field(default_factory=list)
    executed: list[Any] = field(default_factory=list)  # the executor's ExecutedAction per tick
    labels: list[tuple[dict, np.ndarray, int]] = field(default_factory=list)  # (observed, label, phase index)

    def authority(self, tick: int, current, plant) -> Authority:
        vec = np.concatenate([np.asarray(current.obs[k], np.float64).reshape(-1) for k in self.obs_keys])
        score = float(self.scorer.score(vec[None, :])[0])
        force = plant.records[-1].contact_force if plant.records else 0.0
        out = score > self.opts.ood_threshold or force > self.force_limit
        self.scores.append(score)
        o = self.opts
        if self.mode == POLICY:
            self.run = self.run + 1 if out else 0
            if self.run == 1:
                self.first_flag = tick
            if self.run >= o.request_ticks and self.requested is None:
                self.requested = tick
            if self.requested is not None and tick - self.requested >= o.response_ticks:
                self.mode, self.requested, self.run = TAKEOVER, None, 0
                self.latencies.append(tick - (self.first_flag if self.first_flag is not None else tick))
                self.transfers.append(tick)
        elif self.mode == TAKEOVER:
            if not out:
                self.mode, self.back = RECOVERY, 0
        if self.mode == RECOVERY:
            if out:
                self.mode = TAKEOVER
            else:
                self.back += 1
                if self.back > o.recovery_ticks:
                    self.mode = POLICY
                    self.handbacks.append(tick)
        self.modes.append(self.mode)
        return Authority.AUTONOMOUS if self.mode == POLICY else Authority.OPERATOR

    def send(self, tick: int, current, executed, plant) -> np.ndarray:
        label = np.asarray(plant.expert_action, dtype=np.float64)
        expert = self.mode != POLICY or (self.rng is not None and self.rng.random() < self.opts.beta)
        self.expert_sent.append(expert)
        self.executed.append(executed)
        self.labels.append((current.obs, label.copy(), plant.expert.phases.index(plant.expert.phase)))
        return label if expert else np.asarray(executed.action, dtype=np.float64)

    def stale(self, chunks: dict, period: float) -> int:
        """Policy actions the executor emitted while the expert held authority, or after a handback
        from a chunk conditioned before it (the queue must be purged at every transition)."""
        n, last_handback = 0, None
        handbacks = set(self.handbacks)
        for tick, (mode, out) in enumerate(zip(self.modes, self.executed, strict=True)):
            if tick in handbacks:
                last_handback = tick
            from_chunk = out.source in (ActionSource.CHUNK, ActionSource.AGGREGATE)
            if mode != POLICY and from_chunk:
                n += 1
            elif from_chunk and last_handback is not None:
                oldest = min(chunks[c].obs_time for c in out.chunk_ids) if out.chunk_ids else np.inf
                n += oldest < last_handback * period - 1e-9
        return n
