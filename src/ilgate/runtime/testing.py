"""A toy plant, a toy policy and random fault schedules: for tests, the soak, and gate unit tests.

Nothing here is used at run time. ``Schedule`` is one point of the fault space the invariant is
tried against; the hypothesis strategy (tests) and ``random_schedule`` (the soak) both sample it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ilgate.runtime.clock import FaultProfile
from ilgate.runtime.config import ExecutorConfig
from ilgate.runtime.pipeline import ChunkStamp, PlantStep, SimulationResult, simulate

TOY_ACTION_DIM = 3  # two motion dims + gripper (index 2)


class ToyPlant:
    """A point in the plane driven by the two motion dims; phases and kicks follow a script.

    ``phases``: tick -> phase from that tick on; ``kicks``: tick -> displacement added then (a
    bump that makes the current state diverge from a chunk's conditioning state).
    """

    def __init__(
        self,
        phases: dict[int, str] | None = None,
        kicks: dict[int, tuple[float, float]] | None = None,
        gain: float = 0.05,
    ):
        self.phases = phases or {0: "a"}
        self.kicks = kicks or {}
        self.gain = gain

    def _view(self) -> PlantStep:
        return PlantStep(obs=self.x.copy(), state=self.x.copy(), phase=self.phase)

    def reset(self) -> PlantStep:
        self.n, self.x, self.phase = 0, np.zeros(2), self.phases.get(0, "a")
        return self._view()

    def step(self, action: np.ndarray) -> PlantStep:
        self.n += 1
        self.x = self.x + self.gain * np.asarray(action[:2])
        if self.n in self.kicks:
            self.x = self.x + np.asarray(self.kicks[self.n])
        self.phase = self.phases.get(self.n, self.phase)
        return self._view()


def toy_policy(chunk_size: int, nan_every: int | None = None):
    """Deterministic in the history: rows head back to the origin with a small ramp over the chunk.

    With ``nan_every`` = m, every m-th call (by history length) returns a NaN row: a broken policy.
    """

    def policy(history):
        x = np.asarray(history[-1])
        rows = np.array([np.concatenate([np.tanh(-x + 0.3) * (1 + 0.05 * j), [np.tanh(x.sum())]])
                         for j in range(chunk_size)])  # (K, 3)
        if nan_every is not None and len(history) % nan_every == 0:
            rows[-1, 0] = np.nan
        return rows

    return policy


@dataclass(frozen=True)
class Schedule:
    """One random deployment: faults, executor contract, plant script and takeovers."""

    profile: dict  # FaultProfile table
    executor: dict  # ExecutorConfig table (clock_domain and control_period are filled in)
    stamp: dict  # ChunkStamp table
    chunk_size: int
    n_ticks: int
    seed: int
    phases: dict[int, str] = field(default_factory=dict)
    kicks: dict[int, tuple[float, float]] = field(default_factory=dict)
    takeovers: tuple[tuple[int, int], ...] = ()  # [start, end) tick ranges under operator authority
    nan_every: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def run_schedule(s: Schedule) -> SimulationResult:
    profile = FaultProfile.from_dict(s.profile)
    cfg = ExecutorConfig.from_dict(
        {
            "clock_domain": profile.clock_domain,
            "control_period": profile.control_period,
            "action_dim": TOY_ACTION_DIM,
            "grippers": [2],
            **s.executor,
        }
    )
    stamp = ChunkStamp.model_validate(s.stamp)

    def authority(n: int) -> str:
        return "operator" if any(a <= n < b for a, b in s.takeovers) else "autonomous"

    plant = ToyPlant(phases={0: "a", **s.phases}, kicks=s.kicks)
    return simulate(toy_policy(s.chunk_size, s.nan_every), plant, profile, cfg, stamp, s.n_ticks, s.seed,
                    authority_fn=authority)


def _latency(rng: np.random.Generator, scale: float) -> dict:
    """A latency model; ``scale`` is in seconds (a control period times a severity)."""
    kind = rng.choice(["constant", "lognormal", "spikes", "empirical"])
    if kind == "constant":
        return {"kind": "constant", "seconds": float(rng.integers(0, 9)) * scale}  # 0-8 control steps
    if kind == "lognormal":
        return {
            "kind": "lognormal",
            "median": float(rng.uniform(0.1, 4)) * scale,
            "sigma": float(rng.uniform(0, 1.5)),
        }
    if kind == "spikes":
        return {
            "kind": "spikes",
            "base": float(rng.uniform(0, 2)) * scale,
            "spike": float(rng.uniform(0, 20)) * scale,
            "probability": float(rng.uniform(0, 0.3)),
        }
    return {
        "kind": "empirical",
        "samples": (rng.exponential(2 * scale, size=int(rng.integers(1, 8)))).tolist(),
    }


def _maybe(rng: np.random.Generator, p: float, value):
    return value if rng.random() < p else None


def random_schedule(rng: np.random.Generator, n_ticks: int = 80) -> Schedule:
    """A schedule drawn from the same space as the unit suite's hypothesis strategy."""
    hz = float(rng.choice([10.0, 20.0, 50.0, 100.0]))
    period = 1.0 / hz
    k = int(rng.integers(1, 51))
    severity = float(rng.uniform(0, 1))  # from a clean link to a bad one, so that both regimes are covered
    prob = lambda: float(rng.choice([0.0, rng.uniform(0, 0.6 * severity)]))  # noqa: E731 (zero half the time)
    profile = {
        "control_hz": hz,
        "request_every": int(rng.integers(1, 9)),
        "obs_delay_ticks": int(rng.integers(0, 4)),
        "latency": _latency(rng, period * (0.2 + severity)),
        "transport": float(rng.uniform(0, 2 * severity)) * period,
        "jitter": float(rng.uniform(0, 3 * severity)) * period,
        "drop_prob": prob(),
        "reorder_prob": prob(),
        "duplicate_prob": prob(),
        "serial": bool(rng.random() < 0.3),
    }
    executor = {
        "max_age": _maybe(rng, 0.5, float(rng.uniform(1, 20)) * period),
        "state_threshold": _maybe(rng, 0.5, float(rng.uniform(0.05, 2.0))),
        "aggregate": bool(rng.random() < 0.8), "aggregation_lambda": float(rng.uniform(0, 50)),
        "deadline": _maybe(rng, 0.5, float(rng.uniform(1, 10)) * period),
        "action_bound": _maybe(rng, 0.3, 1.0),
        "fallback": {"b": "zero_velocity"} if rng.random() < 0.5 else {},
    }
    stamp = {
        "checkpoint_id": "ckpt-soak", "config_hash": "cfg", "max_age": float(rng.uniform(0.5, 40)) * period,
        "replacement": "replace" if rng.random() < 0.3 else "aggregate",
        "aggregation_eligible": bool(rng.random() < 0.9),
        "n_action_steps": _maybe(rng, 0.3, int(rng.integers(1, k + 1))),
    }
    switch = sorted(set(rng.integers(1, n_ticks, size=int(rng.integers(0, 4))).tolist()))
    phases = {t: str(rng.choice(["a", "b", "c"])) for t in switch}
    kicks = {int(t): (float(rng.normal(0, 0.5)), float(rng.normal(0, 0.5)))
             for t in rng.integers(1, n_ticks, size=int(rng.integers(0, 3)))}
    takeovers = []
    for _ in range(int(rng.integers(0, 3))):
        a = int(rng.integers(0, n_ticks))
        takeovers.append((a, a + int(rng.integers(1, 15))))
    return Schedule(profile=profile, executor=executor, stamp=stamp, chunk_size=k, n_ticks=n_ticks,
                    seed=int(rng.integers(0, 2**31)), phases=phases, kicks=kicks, takeovers=tuple(takeovers),
                    nan_every=_maybe(rng, 0.2, int(rng.integers(2, 6))))
