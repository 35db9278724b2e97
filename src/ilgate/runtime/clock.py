"""Clocks and the fault model: when observations are taken and when their chunks arrive.

Latency is simulated here, in the runner, never inside the policy (STYLE.md, after Diffusion
Policy). A ``FaultProfile`` is plain data loadable from a gate-file table; ``FaultSampler`` turns
it into per-request draws that depend only on the seed and the request's index, so the same seed
gives the same schedule whatever the policy or the executor does with it.
"""

from __future__ import annotations

import math
import platform
import time
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import Field, field_validator

from ilgate.runtime.config import validate_config
from ilgate.verdicts import Frozen

SIM_CLOCK = "sim"  # domain name of simulated time: tick index x control period
# s: slack when an age is compared with max_age or the deadline, and an arrival with a tick.
# Times are built from tick counts (n * period), so an age of exactly L ticks comes out as
# L * period give or take an ulp, above it about half the time; 1 ns is far below any control
# period and far above that error, so "age > limit" means what the limit says.
TIME_EPS = 1e-9


class SimClock:
    """Simulated time: tick ``n`` happens at ``n * period`` seconds on domain ``sim``."""

    def __init__(self, control_hz: float, domain: str = SIM_CLOCK):
        self.period = 1.0 / control_hz
        self.domain = domain

    def time(self, tick: int) -> float:
        return tick * self.period


class MonotonicClock:
    """This host's monotonic clock. Its readings mean nothing on another host, hence the domain."""

    def __init__(self):
        self.domain = f"monotonic@{platform.node() or 'localhost'}"

    def now(self) -> float:
        return time.monotonic()


class ConstantLatency(Frozen):
    kind: Literal["constant"] = "constant"
    seconds: float = Field(0.0, ge=0, description="every inference takes this long")

    def sample(self, rng: np.random.Generator) -> float:
        return self.seconds


class LogNormalLatency(Frozen):
    kind: Literal["lognormal"] = "lognormal"
    median: float = Field(gt=0, description="median inference time (s); exp(mu) of the log-normal")
    sigma: float = Field(ge=0, description="std of log latency: the tail's weight")

    def sample(self, rng: np.random.Generator) -> float:
        return self.median * math.exp(self.sigma * rng.standard_normal())


class SpikeLatency(Frozen):
    kind: Literal["spikes"] = "spikes"
    base: float = Field(ge=0, description="usual inference time (s)")
    spike: float = Field(ge=0, description="extra time (s) of a spike (GC pause, thermal throttling)")
    probability: float = Field(ge=0, le=1, description="chance that one inference spikes")

    def sample(self, rng: np.random.Generator) -> float:
        return self.base + (self.spike if rng.random() < self.probability else 0.0)


class EmpiricalLatency(Frozen):
    kind: Literal["empirical"] = "empirical"
    samples: tuple[float, ...] = Field(
        min_length=1, description="measured inference times (s) of the real policy on this machine")

    @field_validator("samples")
    @classmethod
    def _non_negative(cls, v):
        bad = [s for s in v if not (s >= 0 and math.isfinite(s))]
        if bad:
            raise ValueError(f"latency samples must be finite and >= 0, got {bad[:3]}")
        return v

    def sample(self, rng: np.random.Generator) -> float:
        return self.samples[int(rng.integers(len(self.samples)))]


LatencyModel = Annotated[ConstantLatency | LogNormalLatency | SpikeLatency | EmpiricalLatency,
                         Field(discriminator="kind")]


class FaultProfile(Frozen):
    """Timing and transport of one simulated deployment (004 §4: f_c, request rate, L_o, L_i, L_n)."""

    clock_domain: str = Field(SIM_CLOCK, min_length=1, description="domain stamped on every simulated time")
    control_hz: float = Field(gt=0, description="f_c: controller reference rate")
    request_every: int = Field(ge=1, description="a new inference request every N control ticks")
    obs_delay_ticks: int = Field(
        0, ge=0, description="L_o: the policy is conditioned on the frame this many ticks old"
    )
    latency: LatencyModel = Field(
        default_factory=ConstantLatency, description="L_p + L_i: preprocessing + inference"
    )
    transport: float = Field(0.0, ge=0, description="L_n: fixed network delay (s)")
    jitter: float = Field(0.0, ge=0, description="extra transport delay, uniform in [0, jitter] s")
    drop_prob: float = Field(0.0, ge=0, le=1, description="chance a chunk never arrives")
    reorder_prob: float = Field(
        0.0, ge=0, le=1, description="chance a chunk is held back 1-2 request periods"
    )
    duplicate_prob: float = Field(0.0, ge=0, le=1, description="chance a chunk arrives a second time")
    serial: bool = Field(
        False, description="one inference at a time: requests while the server is busy are skipped"
    )

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_hz

    @property
    def request_period(self) -> float:
        return self.request_every / self.control_hz

    @classmethod
    def from_dict(cls, data: dict) -> FaultProfile:
        """Validate a gate-file table; pydantic's errors become one ConfigError line."""
        return validate_config(cls, data, "fault profile")


class FaultDraw(NamedTuple):
    """What happens to one request's chunk."""

    latency: float  # inference time (s)
    transport: float  # transport delay including jitter (s)
    dropped: bool
    reorder_delay: float  # extra hold-back (s); 0 when not reordered
    duplicate_delay: float | None  # the copy's lag behind the original (s); None when not duplicated


class FaultSampler:
    """Deterministic per-request draws for a profile and a seed.

    Every request consumes the same number of random numbers in the same order whatever the
    outcome, so changing one probability does not shift the draws of later requests.
    """

    def __init__(self, profile: FaultProfile, seed: int):
        self.profile = profile
        self._rng = np.random.default_rng(seed)

    def draw(self) -> FaultDraw:
        p, rng = self.profile, self._rng
        latency = p.latency.sample(rng)
        u = rng.random(6)  # jitter, drop, reorder, reorder amount, duplicate, duplicate lag
        period = p.request_period
        return FaultDraw(
            latency=latency,
            transport=p.transport + p.jitter * u[0],
            dropped=bool(u[1] < p.drop_prob),
            reorder_delay=period * (1.0 + u[3]) if u[2] < p.reorder_prob else 0.0,
            duplicate_delay=period * u[5] if u[4] < p.duplicate_prob else None,
        )
