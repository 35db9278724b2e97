"""The simulated deployment loop: observation -> (latency, transport faults) -> executor -> plant.

Per control tick n (time n / f_c on the profile's clock):
  1. the plant's current step is appended to the observation history;
  2. on a request tick (n % request_every == 0) the policy is called on the history up to the frame
     ``obs_delay_ticks`` old, *synchronously*; the fault draw decides when (or whether, or twice)
     its chunk arrives: inference end + transport + jitter (+ a hold-back when reordered);
  3. the executor observes the tick's phase, state and authority, so that what arrives now is
     judged against them (a chunk conditioned on this tick, in a phase entered on this tick, runs);
  4. every chunk whose arrival time has come is submitted, in arrival order;
  5. the executor ticks; the invariant monitor checks what it returned.
The policy never sleeps: its latency exists only as arrival times here.

``ChunkPipeline.step`` is the unit a gate drives itself (shadow mode moves the plant with another
action); ``simulate`` is the closed loop for a policy and a plant.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
from pydantic import Field

from ilgate.errors import ConfigError
from ilgate.runtime.chunk import Authority, Chunk, ControllerMode, FallbackKind, ReplacementRule
from ilgate.runtime.clock import TIME_EPS, FaultProfile, FaultSampler, SimClock
from ilgate.runtime.config import ExecutorConfig
from ilgate.runtime.events import Event, ExecutedAction, ExecutorMetrics, Percentiles
from ilgate.runtime.executor import ChunkExecutor
from ilgate.runtime.invariant import InvariantMonitor
from ilgate.verdicts import Frozen

PolicyFn = Callable[[Sequence[Any]], np.ndarray]  # observation history (oldest first) -> (K, A)


class PlantStep(NamedTuple):
    """What the plant shows after a reset or a step."""

    obs: Any  # what the policy is given (in a history list), e.g. the env's feature dict
    state: np.ndarray  # (S,) vector for the state fingerprint and the divergence check
    phase: str  # task phase now (from the task's phase owner, not from the policy)
    done: bool = False
    success: bool = False


class Plant(Protocol):
    def reset(self) -> PlantStep: ...

    def step(self, action: np.ndarray) -> PlantStep: ...


class ChunkStamp(Frozen):
    """The policy side's metadata put on every chunk it produces."""

    checkpoint_id: str = Field(description="provenance: which checkpoint made the chunks")
    config_hash: str = Field(description="digest of the policy + processor config")
    max_age: float = Field(gt=0, description="s after the observation past which no row may run")
    controller_mode: ControllerMode = Field(
        ControllerMode.OSC_POSE_DELTA, description="meaning of the actions"
    )
    calibration_epoch: str = Field("default", description="calibration the observations were taken under")
    replacement: ReplacementRule = Field(ReplacementRule.AGGREGATE, description="how chunks meet older ones")
    aggregation_eligible: bool = Field(True, description="False: never blended")
    fallback: dict[str, FallbackKind] = Field(
        default_factory=dict, description="phase -> fallback it declares"
    )
    n_action_steps: int | None = Field(
        None, ge=1, description="H_e: keep only the first H_e of the K rows (None: all of them)")


class PipelineStats(Frozen):
    """What the transport did, next to the executor's metrics."""

    requests: int = Field(description="inference requests made")
    skipped_busy: int = Field(description="request ticks skipped because a serial server was busy")
    dropped: int = Field(description="chunks lost in transport")
    reordered: int = Field(description="chunks held back past later ones")
    duplicated: int = Field(description="chunks delivered twice")
    delivered: int = Field(description="deliveries submitted to the executor (copies included)")
    undelivered: int = Field(description="still in flight when the run ended")
    inference_latency: Percentiles = Field(description="inference_end - inference_start (s)")
    decision_age: Percentiles = Field(description="L_decision: submission time - obs_time (s) per delivery")


@dataclass
class SimulationResult:
    """One run: the executor's metrics and record, the transport's, and the invariant's verdict."""

    metrics: ExecutorMetrics
    pipeline: PipelineStats
    violations: list[str]  # empty when the hard invariant held at every tick
    ticks: int  # control ticks run
    done: bool  # the plant ended the episode
    success: bool  # the plant's success flag at the end
    trail: list[ExecutedAction] = field(repr=False)
    events: list[Event] = field(repr=False)
    chunks: dict[str, Chunk] = field(repr=False)
    latencies: list[float] = field(repr=False)  # per request, for histograms
    decision_ages: list[float] = field(repr=False)  # per delivery


class ChunkPipeline:
    """One policy stream through a fault profile into a ChunkExecutor; call ``step`` every tick."""

    def __init__(self, policy_fn: PolicyFn, profile: FaultProfile, executor_config: ExecutorConfig,
                 stamp: ChunkStamp, seed: int, *, history_len: int | None = None, replan: bool = False):
        if executor_config.clock_domain != profile.clock_domain:
            raise ConfigError(f"executor clock {executor_config.clock_domain!r} != profile clock "
                              f"{profile.clock_domain!r}")
        if abs(executor_config.control_period - profile.control_period) > 1e-12:
            raise ConfigError(f"executor control_period {executor_config.control_period} != 1/control_hz "
                              f"{profile.control_period} of the profile")
        if history_len is not None and history_len < 1:
            raise ConfigError(f"history_len must be >= 1 or None, got {history_len}")
        self.policy_fn = policy_fn
        self.profile = profile
        # replan: when nothing in the queue can serve a tick and nothing is in flight (a chunk was
        # rejected, a phase change invalidated the queue), request at once instead of waiting for
        # the next request tick. At zero latency the executor then never runs dry.
        self.replan = replan
        self.replans = 0
        self.stamp = stamp
        self.executor = ChunkExecutor(executor_config)
        self.monitor = InvariantMonitor(self.executor)
        self._sampler = FaultSampler(profile, seed)
        self._history_len = history_len
        self.clock = SimClock(profile.control_hz, profile.clock_domain)
        self._dt = self.clock.period
        self._history: list[Any] = []
        self._states: list[PlantStep] = []
        self._tick = 0
        self._seq = 0
        self._order = 0
        self._busy_until = -np.inf
        self._in_flight: list[tuple[float, int, Chunk]] = []  # heap of (arrival, order, chunk)
        self.chunks: dict[str, Chunk] = {}
        self._n = dict(requests=0, skipped_busy=0, dropped=0, reordered=0, duplicated=0, delivered=0)
        self.latencies: list[float] = []
        self.decision_ages: list[float] = []

    def now(self) -> float:
        return self.clock.time(self._tick)

    def step(self, current: PlantStep, authority: Authority | str = Authority.AUTONOMOUS) -> ExecutedAction:
        """Advance one control tick with the plant showing ``current``; returns what to send."""
        n, now = self._tick, self.now()
        self._history.append(current.obs)
        self._states.append(current)
        if n % self.profile.request_every == 0:
            self._request(n, now)
        self.executor.observe(now, current.state, current.phase, authority)
        self._deliver(now)
        if self.replan and not self._in_flight and not self.executor.covers(now):
            self.replans += 1
            self._request(n, now)
            self._deliver(now)
        out = self.executor.tick(now, current.state, current.phase, authority)
        self.monitor.check(out)
        self._tick += 1
        return out

    def _deliver(self, now: float) -> None:
        while (
            self._in_flight and self._in_flight[0][0] <= now + TIME_EPS
        ):  # due at this tick, up to float error
            _, _, chunk = heapq.heappop(self._in_flight)
            self._n["delivered"] += 1
            self.decision_ages.append(now - chunk.obs_time)
            self.executor.submit(chunk, now)

    def _request(self, n: int, now: float) -> None:
        draw = self._sampler.draw()  # drawn even when skipped: the schedule depends on the seed alone
        if self.profile.serial and now < self._busy_until:
            self._n["skipped_busy"] += 1
            return
        self._n["requests"] += 1
        i = max(0, n - self.profile.obs_delay_ticks)  # index of the conditioning frame
        lo = 0 if self._history_len is None else max(0, i + 1 - self._history_len)
        actions = np.asarray(self.policy_fn(self._history[lo:i + 1]), dtype=np.float64)  # (K, A)
        if actions.ndim != 2:
            raise ConfigError(f"policy_fn must return (K, A) actions, got shape {actions.shape}")
        if self.stamp.n_action_steps is not None:
            actions = actions[:self.stamp.n_action_steps]  # (H_e, A)
        obs_time, dt = self.clock.time(i), self._dt
        end = now + draw.latency
        self._busy_until = end
        self.latencies.append(draw.latency)
        cond, s = self._states[i], self.stamp
        chunk = Chunk(
            checkpoint_id=s.checkpoint_id,
            config_hash=s.config_hash,
            chunk_id=f"{s.checkpoint_id}#{self._seq}",
            sequence=self._seq,
            obs_time=obs_time,
            clock_domain=self.profile.clock_domain,
            inference_start=now,
            inference_end=end,
            action_times=obs_time + dt * np.arange(len(actions)),
            max_age=s.max_age,
            phase=cond.phase,
            controller_mode=s.controller_mode,
            calibration_epoch=s.calibration_epoch,
            state=cond.state,
            actions=actions,
            aggregation_eligible=s.aggregation_eligible,
            replacement=s.replacement,
            fallback=s.fallback,
        )
        self._seq += 1
        self.chunks[chunk.chunk_id] = chunk
        self.monitor.register(chunk)
        if draw.dropped:
            self._n["dropped"] += 1
            return
        arrival = end + draw.transport + draw.reorder_delay
        self._n["reordered"] += draw.reorder_delay > 0
        self._push(arrival, chunk)
        if draw.duplicate_delay is not None:
            self._n["duplicated"] += 1
            self._push(arrival + draw.duplicate_delay, chunk)

    def _push(self, arrival: float, chunk: Chunk) -> None:
        heapq.heappush(self._in_flight, (arrival, self._order, chunk))
        self._order += 1

    def stats(self) -> PipelineStats:
        return PipelineStats(**self._n, undelivered=len(self._in_flight),
                             inference_latency=Percentiles.of(self.latencies),
                             decision_age=Percentiles.of(self.decision_ages))

    def result(self, *, done: bool = False, success: bool = False) -> SimulationResult:
        return SimulationResult(
            metrics=self.executor.metrics(), pipeline=self.stats(), violations=list(self.monitor.violations),
            ticks=self._tick, done=done, success=success, trail=self.executor.trail,
            events=self.executor.events, chunks=self.chunks, latencies=self.latencies,
            decision_ages=self.decision_ages)


def simulate(policy_fn: PolicyFn, plant: Plant, profile: FaultProfile, executor_config: ExecutorConfig,
             stamp: ChunkStamp, n_ticks: int, seed: int, *,
             authority_fn: Callable[[int], Authority | str] | None = None,
             history_len: int | None = None, replan: bool = False) -> SimulationResult:
    """Closed loop for up to ``n_ticks`` control ticks (fewer if the plant says done).

    ``authority_fn(tick)`` scripts takeovers and handbacks (default: always autonomous); while
    authority is not autonomous the plant receives the executor's withheld (fallback) action.
    """
    if n_ticks < 0:
        raise ConfigError(f"n_ticks must be >= 0, got {n_ticks}")
    pipe = ChunkPipeline(
        policy_fn, profile, executor_config, stamp, seed, history_len=history_len, replan=replan
    )
    current = plant.reset()
    for n in range(n_ticks):
        authority = Authority.AUTONOMOUS if authority_fn is None else authority_fn(n)
        out = pipe.step(current, authority)
        current = plant.step(out.action)
        if current.done:
            break
    return pipe.result(done=current.done, success=current.success)
