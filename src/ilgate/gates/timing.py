"""The simulated deployment the timing gates share (sequence_replay, delay_drop, shadow).

One place derives, from the checkpoint manifest and the gate file, the client contract a
checkpoint is run under: how often a chunk is requested (H_e), how old a chunk may get, the
decision deadline, the state-divergence check, aggregation, and the chunk stamp. The simulator
the contract runs against is ``gates.plant.SimPlant``.

Every quantity here is in control steps or derived from them, so the hashed metrics are a
function of the seeds and the weights alone; wall-clock measurements are kept apart
(:class:`LatencyTimer`).

The limits, in whole ticks (the executor compares ages with a 1 ns slack, ``runtime.clock.TIME_EPS``,
so "n ticks" means at most n ticks, not n ticks unless float error says otherwise):

- request_every: H_e, the checkpoint's n_action_steps;
- deadline: request_every ticks: a chunk arriving later than that after its observation is a miss;
- max age: max(K - 1, request_every) ticks. Rows run up to K - 1 ticks after the observation, and
  with a request every H_e ticks an action may run up to H_e ticks after its observation by
  construction, so a chunk arriving within its deadline is never stale on arrival. (K - 1 alone
  gave plain BC, K = 1, a max age of 0: every chunk with any latency was stale.)
- in budget (delay_drop's ``success_loss.in_budget``): latency <= the deadline.

The state check: a chunk is refused when the current state is further from its conditioning
state than ``state_threshold + state_step x (its age in ticks)`` (RMS distance in train-std
units). The robot executing a chunk moves away from where the chunk was conditioned by about one
frame of motion per tick, and that is not divergence; ``state_step`` is, unless the gate file
gives one, the train split's 99th percentile of that per-frame motion in the same units
(:func:`state_motion`), recorded with the contract. A jump beyond it (a kick, a slip, a
teleport) still invalidates the chunk.

Rows stay time-aligned: row j is for obs_time + j ticks, and a late chunk skips its past rows.
``absorbable_latency`` (recorded beside the limits) is the latency after which a chunk still has
rows for every tick until the next one arrives; it can be below the deadline. Plain BC's one row
is for its observation's own tick, so BC absorbs no latency: inside its deadline a late chunk is
refused as exhausted and the tick runs the fallback, which delay_drop counts in budget.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from ilgate.errors import ConfigError
from ilgate.gates.base import GateOptions, GateResult, GateStatus, RunContext
from ilgate.hashing import digest
from ilgate.policies.checkpoint import CheckpointManifest, LoadedPolicy
from ilgate.release.frames import read_frames
from ilgate.release.manifest import ReleaseManifest, SplitName, TaskCard
from ilgate.release.robot import OSC_NAMES, OSC_UNIT, RobotCard, is_osc, osc_pose_card
from ilgate.runtime import (
    SIM_CLOCK,
    ChunkStamp,
    ConstantLatency,
    ControllerMode,
    ExecutorConfig,
    FallbackKind,
    FaultProfile,
    ReplacementRule,
)

# ilgate's own OSC_POSE action space; the gates read the release's robot card (action_space), and
# these name it only for releases frozen before cards and for gate efficacy's OSC perturbations.
GRIPPER = 6  # index of the gripper in ilgate's OSC_POSE action
OSC_POSE_DIM = 7  # six pose deltas and the gripper
EXECUTABLE_CONTROLLER = "OSC_POSE"  # the task card's controller whose actions the executor runs
POSE = slice(0, 6)  # the motion part: what "zero motion" and the jump metrics are about
OPEN = -1.0  # robosuite gripper command: -1 open (the start until an episode says: starting_at)


class TimingOptions(GateOptions):
    """The client contract, in control steps; ``None`` takes the checkpoint's own timing."""

    request_every: int | None = Field(
        None, ge=1, description="a new chunk every N ticks; None = the checkpoint's n_action_steps (H_e)")
    # ge=1 on both limits: the runtime takes only limits > 0 s, and a max age of 0 ticks would run
    # row 0 alone.
    max_age_steps: int | None = Field(
        None, ge=1, description="oldest a row may be when it runs, in ticks after its observation; "
                                "None = max(K - 1, request_every)")
    deadline_steps: int | None = Field(
        None, ge=1, description="a chunk arriving more than this many ticks after its observation is a miss; "
                                "None = request_every")
    state_threshold: float | None = Field(
        1.0, gt=0, description="RMS distance (train-std units) between current and conditioning state beyond "
                               "which a chunk is dropped, at age 0; None = off")
    state_step: float | None = Field(
        None, ge=0, description="allowance added to state_threshold per tick of a chunk's age (same units); "
                                "None = the train split's p99 per-frame state change; 0 = a fixed threshold")
    action_bound: float | None = Field(
        1.5,
        gt=0,
        description="largest |action| a chunk may hold, for ilgate's normalised OSC actions (the projection "
                    "clips above 1); any other robot is bounded per dimension (action_range_margin)",
    )
    action_range_margin: float | None = Field(
        0.25, ge=0, description="robots other than normalised OSC: a chunk is refused when a command "
                                "leaves the train split's range widened by this fraction of it on each side, "
                                "or the robot card's limits widened alike where it gives them "
                                "(timing.action_box); None = the card's limits alone")
    aggregation_lambda: float | None = Field(
        None,
        ge=0,
        description="1/s in exp(-lambda*age) when aggregating; None = the checkpoint's coefficient x fps",
    )


@dataclass(frozen=True)
class TimingContract:
    """What one gate run executes under; recorded in every timing gate's details."""

    control_hz: float
    chunk_size: int  # K
    n_obs_steps: int  # H_o
    n_action_steps: int  # H_e of the checkpoint
    request_every: int  # ticks between requests
    max_age_steps: int
    deadline_steps: int
    aggregate: bool
    calibration_epoch: str | None
    executor: ExecutorConfig
    stamp: ChunkStamp
    motion: StateMotion | None = None  # the train split's per-frame state change (None: no state check)
    state_step_source: str = "none"  # where executor.state_step came from
    space: RobotCard = field(default_factory=osc_pose_card)  # what the action numbers mean

    def starting_at(self, command: np.ndarray | Sequence[float]) -> TimingContract:
        """The contract for an episode (or window) whose command in force before its first chunk is
        ``command`` (A,): absolute modes hold it until a chunk runs; delta modes hold its gripper."""
        cmd = tuple(float(v) for v in np.asarray(command, dtype=np.float64).reshape(-1))
        update: dict[str, Any] = {}
        if self.executor.absolute:
            update["initial_command"] = cmd
        elif self.executor.grippers:
            update["initial_gripper"] = cmd[self.executor.grippers[0]]
        return replace(self, executor=self.executor.model_copy(update=update)) if update else self

    @property
    def period(self) -> float:
        return 1.0 / self.control_hz

    @property
    def max_age_s(self) -> float:
        return self.max_age_steps * self.period

    @property
    def deadline_s(self) -> float:
        return self.deadline_steps * self.period

    def in_budget(self, latency_steps: int) -> bool:
        """Whether an injected latency is inside the design budget: at most the deadline."""
        return latency_steps <= self.deadline_steps

    @property
    def absorbable_latency(self) -> int:
        """Most ticks of latency after which a chunk still covers the ticks until the next one
        arrives: rows L .. request_every + L - 1 must exist (K) and be young enough (max_age)."""
        return max(0, min(self.chunk_size, self.max_age_steps + 1) - self.request_every)

    def for_epoch(self, epoch: str | None) -> TimingContract:
        """The same contract for observations taken under calibration ``epoch`` (None: unchecked)."""
        if epoch == self.calibration_epoch:
            return self
        return replace(self, calibration_epoch=epoch,
                       executor=self.executor.model_copy(update={"calibration_epoch": epoch}),
                       stamp=self.stamp.model_copy(update={"calibration_epoch": epoch or "default"}))

    def nominal_profile(self) -> FaultProfile:
        """The fault-free profile (latency 0, nothing dropped) at the task's control rate."""
        return FaultProfile(control_hz=self.control_hz, request_every=self.request_every,
                            latency=ConstantLatency(seconds=0.0))

    def record(self) -> dict[str, Any]:
        thr = self.executor.state_threshold
        step = self.executor.state_step  # per control period of age, and one period is one tick
        return {"control_hz": self.control_hz, "chunk_size": self.chunk_size, "n_obs_steps": self.n_obs_steps,
                "n_action_steps": self.n_action_steps, "request_every": self.request_every,
                "max_age_steps": self.max_age_steps, "deadline_steps": self.deadline_steps,
                "aggregate": self.aggregate, "aggregation_lambda": self.executor.aggregation_lambda,
                "state_threshold": thr, "state_step": step if thr is not None else None,
                "state_step_source": self.state_step_source,
                "state_threshold_at_max_age": thr + step * self.max_age_steps if thr is not None else None,
                "state_motion": self.motion.record() if self.motion is not None else None,
                "action_bound": self.executor.action_bound,
                "action_range": ([list(r) for r in self.executor.action_range]
                                 if self.executor.action_range is not None else None), "replan": True,
                "calibration_epoch": self.calibration_epoch, "clock_domain": self.executor.clock_domain,
                "absorbable_latency_steps": self.absorbable_latency,
                "fallback": str(self.executor.default_fallback),
                "controller_mode": str(self.executor.controller_mode),
                "action_names": list(self.space.names), "action_units": list(self.space.units),
                "grippers": list(self.space.grippers)}


@dataclass(frozen=True)
class StateMotion:
    """How far the state moves in one frame on the train split, in the executor's scaled units
    (RMS over dimensions of the change divided by the train std)."""

    frames: int  # frame-to-frame changes measured (within episodes)
    episodes: int
    p50: float
    p99: float
    max: float

    def record(self) -> dict[str, Any]:
        return {"split": "train", "frames": self.frames, "episodes": self.episodes, "p50": self.p50,
                "p99": self.p99, "max": self.max, "units": "RMS train-std per tick"}


# ---- what the release and the checkpoint say ---------------------------------------------
def keys(ctx: RunContext) -> tuple[str, str | None, str]:
    """(state_key, env_state_key, action_key) as the processor fed the policy."""
    card, proc = ctx.release.task_card, ctx.processor
    if proc is None:
        return card.state_key, card.env_state_key, card.action_key
    return proc.state_key, proc.env_state_key, proc.action_key


def held_out(release: ReleaseManifest, split: SplitName, key: str) -> str | None:
    """The first value of group ``key`` the split holds out, else the first of its episodes'."""
    values = (release.splits.held_out.get(split) or {}).get(key) or []
    if values:
        return sorted(values)[0]
    wanted = set(release.split_episodes(split))
    for ep in release.episodes:
        if ep.episode_index in wanted and key in ep.groups:
            return ep.groups[key]
    return None


def held_out_epoch(release: ReleaseManifest) -> str | None:
    """The calibration epoch of the test split, if the task card knows its bias."""
    epoch = held_out(release, "test", "calibration_epoch")
    return epoch if epoch in release.task_card.calibration_bias else None


def held_out_epochs(release: ReleaseManifest) -> list[str]:
    """The calibration epochs held out for the test split (else those its episodes carry).

    Closed-loop gates cycle them over their episodes (``closed_loop.episode_epoch``), so the
    simulation gate and delay_drop's nominal profile bias the same seed the same way.
    """
    held = release.splits.held_out.get("test", {}).get("calibration_epoch")
    if held:
        return sorted(held)
    test = set(release.split_episodes("test"))
    return sorted({ep.groups["calibration_epoch"] for ep in release.episodes
                   if ep.episode_index in test and "calibration_epoch" in ep.groups})


def check_epochs(gate: str, epochs: Sequence[str], card: TaskCard) -> None:
    unknown = [e for e in epochs if e not in card.calibration_bias]
    if unknown:
        raise ConfigError(f"gate {gate}: calibration epoch(s) {', '.join(unknown)} are not in the "
                          f"task card (has {', '.join(sorted(card.calibration_bias)) or 'none'})")


def train_std(release: ReleaseManifest, key: str) -> np.ndarray:
    stats = release.stats.features.get(key)
    if stats is None:
        raise ConfigError(
            f"the release has no train statistics for {key!r}; it has {sorted(release.stats.features)}"
        )
    return np.asarray(stats.std, dtype=np.float64)


def timing(m: CheckpointManifest) -> tuple[int, int, int, bool, float | None]:
    """(n_obs_steps, chunk_size, n_action_steps, aggregates, coefficient per step) of a checkpoint."""
    return m.n_obs_steps, m.chunk_size, m.n_action_steps, m.aggregation != "none", m.aggregation_weight


def state_scale(release: ReleaseManifest, state_key: str) -> tuple[float, ...]:
    """The executor's per-dimension divisor: train std x sqrt(D), so its L2 reads as an RMS in std units."""
    std = train_std(release, state_key)
    return tuple(float(s) * math.sqrt(len(std)) for s in std)


def state_motion(release: ReleaseManifest, release_path: Path, state_key: str) -> StateMotion:
    """Per-frame state change on the train split, in the executor's scaled units."""
    return _state_motion(release.release_id, str(release_path), state_key,
                         tuple(release.split_episodes("train")), state_scale(release, state_key))


@functools.lru_cache(maxsize=8)
def _state_motion(release_id: str, release_path: str, state_key: str, train: tuple[int, ...],
                  scale: tuple[float, ...]) -> StateMotion:
    # Cached per release (content-addressed, so the frames under one id never change): every
    # timing gate of a run derives the same contract.
    if not train:
        raise ConfigError(f"release {release_id} has no train split to measure the state's motion on")
    data = read_frames(Path(release_path), [state_key], train)
    x = data.columns[state_key].astype(np.float64) / np.asarray(scale)  # (N, S)
    step = np.linalg.norm(np.diff(x, axis=0), axis=1)  # (N-1,) consecutive rows
    inside = np.ones(len(step), dtype=bool)
    inside[(data.starts[1:] - 1)] = False  # a row pair straddling two episodes is not motion
    step = step[inside]
    if not len(step):
        raise ConfigError(f"release {release_id}: train episodes are one frame long, no motion to measure")
    return StateMotion(frames=int(len(step)), episodes=len(train), p50=float(np.percentile(step, 50)),
                       p99=float(np.percentile(step, 99)), max=float(step.max()))


def timing_contract(
    ctx: RunContext, opts: TimingOptions, policy: LoadedPolicy | None = None
) -> TimingContract:
    """The contract ``policy`` (default: the candidate) runs under in this gate run."""
    manifest = (policy or ctx.candidate).manifest
    return derive_contract(manifest, ctx.release, ctx.release_path, keys(ctx)[0], opts)


# What each robot card action kind means to the executor.
CONTROLLER_MODES: dict[str, ControllerMode] = {
    "ee_pose_delta": ControllerMode.OSC_POSE_DELTA,
    "joint_delta": ControllerMode.JOINT_DELTA,
    "joint_position": ControllerMode.JOINT_POSITION,
    "ee_pose": ControllerMode.EE_POSE,
}


def action_space(release: ReleaseManifest) -> RobotCard:
    """What the release's action numbers mean: its robot card, the one source every gate reads.

    A release frozen before robot cards existed carries none; when its task card says the actions
    are ilgate's own OSC_POSE deltas (7 dimensions) the card is :func:`osc_pose_card`, and any other
    release without a card is refused (ConfigError) before a gate executes a chunk: the fallback,
    the bounds and every per-dimension metric depend on what the numbers are.
    """
    card = release.task_card
    if card.robot_card is not None:
        return card.robot_card
    feature = release.schema_.get(card.action_key)
    dim = int(np.prod(feature.shape)) if feature is not None else (len(card.action_names) or None)
    if card.controller == EXECUTABLE_CONTROLLER and dim == OSC_POSE_DIM:
        names = card.action_names if len(set(card.action_names)) == OSC_POSE_DIM else OSC_NAMES
        return osc_pose_card(names)
    raise ConfigError(
        f"release {release.release_id}: its actions ({card.action_key}, {dim} dimensions, controller "
        f"{card.controller!r}) carry no robot card, so nothing says what they are (joint targets or deltas, "
        "units, which dimension is a gripper); freeze the dataset again with --robot-card FILE "
        "(README: Your own robot)")


@dataclass(frozen=True)
class MotionScale:
    """How the motion dimensions are put on one scale before a norm across them (a jump, a drift):
    in their own unit when the card gives them one (normalised OSC, deg, rad), else each divided by
    its train-split std."""

    dims: tuple[int, ...]  # the motion dimensions (every action dimension but the grippers)
    divisor: np.ndarray  # (len(dims),) 1 in a common unit, else the train std
    unit: str

    def norm(self, actions: np.ndarray) -> np.ndarray:
        """|x| over the motion dimensions of ``actions`` (..., A) -> (...)."""
        return np.linalg.norm(np.asarray(actions)[..., list(self.dims)] / self.divisor, axis=-1)


def motion_scale(release: ReleaseManifest, space: RobotCard, *, in_std: bool = False) -> MotionScale:
    """``in_std``: train-std units unless the motion is ilgate's normalised OSC (a threshold that
    must mean the same on every robot, such as shadow's divergence)."""
    dims = tuple(motion_dims(space))
    units = {space.units[i] for i in dims}
    if len(units) == 1 and (not in_std or units == {OSC_UNIT}):
        return MotionScale(dims, np.ones(len(dims)), units.pop())
    std = train_std(release, release.task_card.action_key)
    return MotionScale(dims, std[list(dims)], "train std")


def gripper_midpoints(release: ReleaseManifest, space: RobotCard) -> np.ndarray:
    """(G,) the middle of each gripper's command range: above it is closing, below opening
    (ilgate's OSC gripper: 0, between -1 open and +1 closed)."""
    grip = list(space.gripper_indices)
    if not grip or is_osc(space):
        return np.zeros(len(grip))
    st = release.stats.features[release.task_card.action_key]
    return (np.asarray(st.min, dtype=np.float64)[grip] + np.asarray(st.max, dtype=np.float64)[grip]) / 2


def units_text(space: RobotCard, dims: Sequence[int] | None = None) -> str:
    """The unit(s) of ``dims`` (default all) as one string: 'deg', or 'normalised OSC, command'."""
    chosen = range(space.dim) if dims is None else dims
    return ", ".join(dict.fromkeys(space.units[i] for i in chosen))


def osc_position(space: RobotCard) -> bool:
    """Whether the actions hold OSC position deltas (dx, dy, dz) that an end-effector drift in metres
    can be read from (0.05 m a unit: robosuite's OSC output range)."""
    return space.action_kind == "ee_pose_delta" and all(n in space.names for n in ("dx", "dy", "dz"))


def controller_mode(space: RobotCard) -> ControllerMode:
    return CONTROLLER_MODES[space.action_kind]


def motion_dims(space: RobotCard) -> list[int]:
    """The action dimensions that move the robot (every one but the grippers)."""
    grip = set(space.gripper_indices)
    return [i for i in range(space.dim) if i not in grip]


def derive_contract(m: CheckpointManifest, release: ReleaseManifest, release_path: Path, state_key: str,
                    opts: TimingOptions) -> TimingContract:
    """What a checkpoint of ``release`` executes under, from its manifest and the timing options.

    Usable without a gate run (DAgger rollouts, studies): everything comes from the manifests,
    the release's train split and ``opts`` (``TimingOptions()`` for the defaults).
    """
    card = release.task_card
    space = action_space(release)
    mode = controller_mode(space)
    hz = float(card.fps)
    h_o, k, h_e, aggregate, coeff = timing(m)
    every = opts.request_every or h_e
    max_age = opts.max_age_steps if opts.max_age_steps is not None else max(k - 1, every)
    deadline = opts.deadline_steps if opts.deadline_steps is not None else every
    lam = opts.aggregation_lambda
    if lam is None:
        # ACT's coefficient is per step of the chunk; the executor's lambda is per second.
        lam = float(coeff) * hz if coeff is not None else 0.5
    period = 1.0 / hz
    scale = motion = None
    step, source = 0.0, "none"
    if opts.state_threshold is not None:
        scale = state_scale(release, state_key)
        motion = state_motion(release, release_path, state_key)
        if opts.state_step is None:
            step, source = motion.p99, "train split: p99 of the per-frame state change"
        else:
            step, source = float(opts.state_step), "gate file"
    epoch = held_out_epoch(release)
    age_limit, deadline_s = max_age * period, deadline * period
    bound, box = (opts.action_bound, None) if is_osc(space) else (
        None, action_box(release, space, opts.action_range_margin, limits_win=True))
    fallback = {p: FallbackKind.HOLD for p in card.phases}
    cfg_hash = config_hash(m)
    executor = ExecutorConfig(
        clock_domain=SIM_CLOCK, control_period=period, controller_mode=mode,
        action_dim=space.dim, grippers=space.gripper_indices, initial_gripper=OPEN,
        max_age=age_limit, state_threshold=opts.state_threshold if scale else None, state_scale=scale,
        # ExecutorConfig.state_step is per control period of age; here one period is one tick.
        state_step=step, aggregate=aggregate, aggregation_lambda=lam, deadline=deadline_s,
        action_bound=bound, action_range=box, config_hash=cfg_hash, calibration_epoch=epoch,
        fallback=fallback)
    stamp = ChunkStamp(
        checkpoint_id=m.checkpoint_id, config_hash=cfg_hash, max_age=age_limit,
        # With no known epoch the executor checks none, so the placeholder cannot be refused.
        controller_mode=mode, calibration_epoch=epoch or "default",
        replacement=ReplacementRule.AGGREGATE if aggregate else ReplacementRule.REPLACE,
        aggregation_eligible=aggregate, fallback=fallback)
    return TimingContract(
        control_hz=hz,
        chunk_size=k,
        n_obs_steps=h_o,
        n_action_steps=h_e,
        request_every=every,
        max_age_steps=max_age,
        deadline_steps=deadline,
        aggregate=aggregate,
        calibration_epoch=epoch,
        executor=executor,
        stamp=stamp,
        motion=motion,
        state_step_source=source if scale else "none",
        space=space,
    )


def action_box(release: ReleaseManifest, space: RobotCard, margin: float | None, *,
               limits_win: bool = False) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """(lo, hi) per action dimension a chunk must stay inside: the train split's [min, max] widened
    on each side by ``margin`` x the dimension's scale, inside the card's limits (None margin: the
    limits alone; no limits either: unchecked). ``limits_win``: where the card gives a dimension
    limits, they widened by ``margin`` x their width are its box (the executor's bound against
    garbage: a command the robot could never be given), not their intersection with the train range
    (shadow's envelope: what the data did).

    A dimension's scale is its own train range, or the median range of the motion dimensions that
    share its unit when that is larger: a joint the demonstrations barely moved would otherwise get
    a box a regression's error leaves on every chunk."""
    if margin is None and not space.limits:
        return None
    st = release.stats.features[release.task_card.action_key]
    lo, hi = np.asarray(st.min, dtype=np.float64), np.asarray(st.max, dtype=np.float64)
    if margin is None:
        lo, hi = np.full(space.dim, -np.finfo(np.float64).max), np.full(space.dim, np.finfo(np.float64).max)
    else:
        width = hi - lo
        peers: dict[str, list[float]] = {}
        for i in motion_dims(space):
            peers.setdefault(space.units[i], []).append(float(width[i]))
        scale = np.array([max(float(width[i]), float(np.median(peers.get(space.units[i], [width[i]]))), 1e-9)
                          for i in range(space.dim)])
        lo, hi = lo - margin * scale, hi + margin * scale
    for name, (a, b) in space.limits.items():
        i = space.names.index(name)
        if limits_win:
            # The executor refuses garbage (wrong units, a scaled head), as |a| <= 1.5 does for
            # OSC's [-1, 1]: a regression's overshoot of a limit is the projection's to clip.
            widen = (margin or 0.0) * (b - a)
            lo[i], hi[i] = a - widen, b + widen
        else:
            lo[i], hi[i] = max(lo[i], a), min(hi[i], b)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


def config_hash(m: CheckpointManifest) -> str:
    """The policy + processor identity a chunk must carry (a chunk of another config is refused)."""
    return digest({"checkpoint_id": m.checkpoint_id, "processor_id": m.processor_id})[:16]


def state_vector(obs: dict[str, np.ndarray], state_key: str) -> np.ndarray:
    return np.asarray(obs[state_key], dtype=np.float64).reshape(-1)  # (S,)


# ---- wall-clock latency, kept out of the hash ---------------------------------------------
@dataclass
class LatencyTimer:
    """Wraps a policy call and records its wall time; the samples never enter a hashed metric."""

    samples: list[float] = field(default_factory=list)

    def wrap(self, fn: Callable[[Sequence[Any]], np.ndarray]) -> Callable[[Sequence[Any]], np.ndarray]:
        def timed(history):
            t0 = time.perf_counter()
            out = fn(history)
            self.samples.append(time.perf_counter() - t0)
            return out
        return timed

    def summary(self, period: float) -> dict[str, Any]:
        if not self.samples:
            return {"n": 0}
        s = np.asarray(self.samples)
        steps = np.floor(s / period).astype(int)  # a call shorter than one period is on time
        return {
            "n": int(len(s)),
            "p50_s": float(np.percentile(s, 50)),
            "p95_s": float(np.percentile(s, 95)),
            "max_s": float(s.max()),
            "p50_steps": int(np.percentile(steps, 50)),
            "p95_steps": int(np.ceil(np.percentile(steps, 95))),
            "max_steps": int(steps.max()),
            "steps_histogram": {
                str(k): int(v) for k, v in zip(*np.unique(steps, return_counts=True), strict=True)
            },
        }


def policy_fn(policy: LoadedPolicy) -> Callable[[Sequence[Any]], np.ndarray]:
    def predict(history):
        return np.asarray(policy.predict_chunk(list(history)), dtype=np.float64)  # (K, A)
    return predict


def histogram(values: Sequence[float] | np.ndarray, edges: Sequence[float] | np.ndarray) -> dict[str, list]:
    """Counts of ``values`` in ``edges`` bins (for the report's histograms; deterministic)."""
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=np.asarray(edges, dtype=np.float64))
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def age_metrics(ages: Sequence[float], suffix: str = "") -> dict[str, float | None]:
    """``action_age_p50_s{suffix}`` etc.: the seed asks for p50/p95/max, not a mean."""
    if len(ages) == 0:
        return {f"action_age_{q}_s{suffix}": None for q in ("p50", "p95", "max")}
    a = np.asarray(ages, dtype=np.float64)
    return {
        f"action_age_p50_s{suffix}": float(np.percentile(a, 50)),
        f"action_age_p95_s{suffix}": float(np.percentile(a, 95)),
        f"action_age_max_s{suffix}": float(a.max()),
    }


def fail_on_violations(result: GateResult, violations: int) -> GateResult:
    """The hard invariant fails the gate whatever the thresholds say."""
    if not violations:
        return result
    why = f"hard invariant: {violations} executed action(s) came from an expired or rejected chunk"
    return result.model_copy(update={"status": GateStatus.FAIL,
                                     "reason": "; ".join(filter(None, [why, result.reason]))})
