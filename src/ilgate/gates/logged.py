"""The logged plant: a held-out recorded episode as a ``runtime.Plant`` (issue 20: no simulator).

A team with a robot and no simulator still has its recordings. ``LoggedPlant`` replays one
test-split episode: ``reset`` shows its first frame (the processor's observation keys, the state,
the phase from the release's ``phase`` column, or "all" when it has none), and ``step(action)``
records what the executor sent next to the recorded action, then shows the next recorded frame
whatever the action was. The plant is open loop: the recorded observation stream drives the
clock (frame n at n / fps, checked against the recorded timestamps), so the executor, the
simulated clock, the fault model and the invariant monitor run exactly as in simulation
(``runtime.ChunkPipeline``, :func:`replay`), but nothing the policy does changes what it sees next.
What it cannot give is a closed-loop outcome: no gate on it reports success (:data:`NO_SUCCESS`).

Its users: delay_drop's ``plant = "logged"`` (``gates.logged_delay_drop``) and shadow's
``source = "logged"`` (``gates.logged_shadow``). Every error they report is in the train split's
std of the action (:func:`action_scale`), so one bound means the same on any robot.

Because the stream never depends on the actions, a chunk predicted from the first n frames of an
episode is the same whatever ran before; :class:`EpisodeChunks` predicts each once and shares it
between fault profiles (``predict_chunk`` is a function of the history: lerobot's ACT infers with
its latent at the prior's mean).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.errors import DatasetError
from ilgate.gates.base import RunContext
from ilgate.gates.offline import PHASE_COLUMN, SplitFrames
from ilgate.gates.timing import LatencyTimer, TimingContract, keys
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.release.frames import read_frames
from ilgate.release.manifest import ReleaseManifest
from ilgate.runtime import ChunkPipeline, FaultProfile, PlantStep, SimulationResult

NO_SUCCESS = "no closed-loop success was measured: the plant is the recorded stream"
NO_PHASE = "all"  # the phase of every frame of a release without a phase column
TIMESTAMP = "timestamp"  # LeRobotDataset's per-frame time, s from the episode's start
STD_UNIT = "train std"


# ---- the recorded stream ------------------------------------------------------------------
@dataclass(frozen=True)
class RecordedEpisode:
    """One held-out episode as recorded: what the plant shows and what the operator sent."""

    episode_index: int
    obs: dict[str, np.ndarray]  # key -> (T, D_k), raw units, the processor's observation keys
    state: np.ndarray  # (T, S) float64, the executor's state vector
    action: np.ndarray  # (T, A) float64, the recorded action of every frame
    phases: tuple[str, ...]  # (T,) phase names
    epoch: str | None  # calibration epoch its observations were taken under (None: unknown)

    @property
    def length(self) -> int:
        return len(self.action)


def recorded_episodes(ctx: RunContext, limit: int | None = None) -> list[RecordedEpisode]:
    """The test split's episodes in index order (the first ``limit`` of them), as recorded."""
    release = ctx.release
    card = release.task_card
    state_key, _, _ = keys(ctx)
    obs_keys = list(ctx.processor.observation_keys) if ctx.processor is not None else [state_key]
    frames = SplitFrames(release, ctx.release_path, list(dict.fromkeys([*obs_keys, state_key])))
    has_phase = PHASE_COLUMN in (release.schema_ or {})
    names = list(card.phases)

    def phase(i: int) -> str:
        if not has_phase:
            return NO_PHASE
        return names[min(i, len(names) - 1)] if names else f"phase_{i}"

    groups = {ep.episode_index: ep.groups for ep in release.episodes}
    out = []
    for lo in np.unique(frames.start):
        lo, hi = int(lo), int(frames.end[lo])
        index = int(frames.episode[lo])
        epoch = groups.get(index, {}).get("calibration_epoch")
        out.append(
            RecordedEpisode(
                episode_index=index,
                obs={k: v[lo:hi] for k, v in frames.obs.items() if k in obs_keys},
                state=frames.obs[state_key][lo:hi].astype(np.float64),
                action=frames.action[lo:hi].astype(np.float64),
                phases=tuple(phase(int(p)) for p in frames.phase[lo:hi]),
                epoch=epoch if epoch in card.calibration_bias else None,
            )
        )
        if limit is not None and len(out) == limit:
            break
    check_timestamps(release, ctx.release_path, [e.episode_index for e in out])
    return out


def check_timestamps(release: ReleaseManifest, release_path: Path, episodes: Sequence[int]) -> float | None:
    """Largest gap between a frame's recorded timestamp and the clock's n / fps (None: no timestamps).

    The simulated clock puts frame n at n / fps; a recording whose frames are not evenly spaced (a
    dropped camera frame, a stalled logger) would make every age and deadline a lie, so a gap of half
    a period or more is refused (DatasetError naming the episode and frame).
    """
    if TIMESTAMP not in (release.schema_ or {}) or not episodes:
        return None
    d = read_frames(release_path, [TIMESTAMP], episodes)
    period = 1.0 / release.task_card.fps
    worst = 0.0
    for e, lo, n in zip(d.episode_index, d.starts, d.lengths, strict=True):
        t = d.columns[TIMESTAMP][lo : lo + n, 0].astype(np.float64)  # (T,)
        gap = np.abs(t - t[0] - period * np.arange(n))  # (T,)
        if gap.max() >= period / 2:
            f = int(gap.argmax())
            raise DatasetError(
                f"release {release.release_id}: episode {int(e)} frame {f} is recorded at "
                f"{t[f] - t[0]:.4f} s, "
                f"the {release.task_card.fps} fps clock puts it at {f * period:.4f} s; the logged plant "
                "replays frames at the recorded rate and needs them evenly spaced"
            )
        worst = max(worst, float(gap.max()))
    return worst


@dataclass
class LoggedPlant:
    """A ``runtime.Plant`` over one recorded episode: it ignores the actions it is sent (open loop)
    and records them beside the recorded ones. Done once the last frame's action has been sent."""

    episode: RecordedEpisode
    sent: list[np.ndarray] = field(default_factory=list)  # (A,) per step: what the executor sent
    t: int = 0  # the frame shown

    def _show(self, t: int, done: bool) -> PlantStep:
        ep = self.episode
        return PlantStep(
            obs={k: v[t] for k, v in ep.obs.items()}, state=ep.state[t], phase=ep.phases[t], done=done
        )

    def reset(self) -> PlantStep:
        self.sent, self.t = [], 0
        return self._show(0, self.episode.length == 0)

    def step(self, action: np.ndarray) -> PlantStep:
        if self.t >= self.episode.length:
            raise DatasetError(f"episode {self.episode.episode_index}: stepped past its last frame")
        self.sent.append(np.asarray(action, dtype=np.float64))
        self.t += 1
        done = self.t == self.episode.length
        return self._show(min(self.t, self.episode.length - 1), done)

    @property
    def recorded(self) -> np.ndarray:
        """(n, A) the recorded actions of the frames the plant was sent an action for."""
        return self.episode.action[: len(self.sent)]


class EpisodeChunks:
    """One episode's chunks, predicted once per conditioning frame and shared by every fault profile
    (the stream, so the history, is the same whatever was executed). Times the calls it makes."""

    def __init__(self, policy: LoadedPolicy, timer: LatencyTimer | None):
        self.policy, self.timer = policy, timer
        self.cache: dict[int, np.ndarray] = {}  # frames in the history -> (K, A)

    def __call__(self, history: Sequence[Any]) -> np.ndarray:
        n = len(history)
        if n not in self.cache:
            call = self.timer.wrap(self._predict) if self.timer is not None else self._predict
            self.cache[n] = call(history)
        return self.cache[n]

    def _predict(self, history: Sequence[Any]) -> np.ndarray:
        return np.asarray(self.policy.predict_chunk(list(history)), dtype=np.float64)  # (K, A)


@dataclass(frozen=True)
class Replay:
    """One recorded episode through the chunk pipeline: what the executor did, what the plant kept."""

    run: SimulationResult
    plant: LoggedPlant
    replans: int  # chunks requested at once because nothing queued could serve a tick


def replay(
    episode: RecordedEpisode,
    contract: TimingContract,
    profile: FaultProfile,
    predict: Callable,
    fault_seed: int,
) -> Replay:
    """``episode`` through the chunk pipeline under ``profile``, one tick per recorded frame; what the
    executor sends is kept (``plant.sent``), and the plant shows the next recorded frame regardless."""
    c = contract.for_epoch(episode.epoch).starting_at(episode.action[0])
    plant = LoggedPlant(episode)
    pipe = ChunkPipeline(predict, profile, c.executor, c.stamp, fault_seed, replan=True)
    current = plant.reset()
    while not current.done:
        current = plant.step(pipe.step(current).action)
    return Replay(pipe.result(done=True), plant, pipe.replans)


def action_scale(release: ReleaseManifest) -> np.ndarray:
    """(A,) the train split's std of the action (floored at freeze): the unit of every logged error."""
    return np.asarray(release.stats.features[release.task_card.action_key].std, dtype=np.float64)
