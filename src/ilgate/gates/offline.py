"""Gate ``offline``: do tensors and targets have the intended meaning? (seed 004 §5.2)

On a fixed, seeded sample of the release's TEST-split frames, each arm is judged on what it
would *execute*: from every sampled frame, the ``horizon_steps`` ticks that follow are served by
the chunk executor under the arm's own timing contract (``timing.contract``, the nominal
profile: a chunk predicted from the dataset's observation history every H_e ticks, its first
H_e rows sent, aggregation where the checkpoint aggregates, a new chunk at once after a
rejection or phase change). Candidate and baseline are scored on the same frames and the same
ticks whatever their K, so a chunked rung and one-step BC do the same work; the expert's
actions on those ticks are the target. What the actions are comes from the release's robot card
(``timing.action_space``): metrics are in the card's units (ilgate's own releases: normalised
OSC_POSE, [-1, 1]; ``details.units`` names each), and ``*_std`` ones in train-std units, one scale
for every robot:

- ``action_l1`` / ``action_l2``: mean |executed - expert| and root-mean-square error over every
  *valid* tick of the windows and every dimension; ``.dim.<name>`` per dimension and
  ``.phase.<phase>`` per phase of the target frame. Ticks past the episode's end are excluded
  (``masked_steps`` counts them), never compared against a repeated last action.
- ``first_step_l1``: the error of the action that would be executed now.
- ``action_l1_std`` (train-std units), ``hold_l1_std`` (the same for the fallback run on every tick
  of the window: doing nothing) and ``action_l1_vs_hold``, their ratio: below 1 the policy beats
  holding still, on any robot.
- ``endpoint_error.dim.<name>`` per motion dimension (card units): where the window's executed
  actions leave the robot against the expert's, |Σ_t (â_t − a_t)| for deltas, |â − a| at the
  window's last tick for absolute targets; ``endpoint_error_std`` their RMS in train-std units.
  For OSC pose deltas also ``endpoint_error_m`` (mean) and ``.p95``: |Σ_t (â_t − a_t)[xyz]| ×
  ``position_scale_m``, assuming the OSC tracks each delta (±1 = 5 cm in robosuite's default).
  The same horizon for every arm (``endpoint_horizon``).
- ``predicted_l1``: mean |error| over every valid row of the chunk predicted at the sampled
  frame, executed or not (the prediction's own tail; not comparable across K).
- ``saturation_rate``: fraction of executed motion elements (every dimension but the card's
  grippers, binary by design) at or past the edge: the card's limits where given, else
  |â| ≥ ``saturation_level`` for normalised OSC, else the train split's action range;
  ``expert_saturation_rate`` is the same on the targets. ``fallback_steps``: window ticks the
  executor had no row for.

Before scoring, the gate re-verifies what the numbers rest on: every release file against its
sha256, the processor's statistics and golden batch recomputed from the release, and the
statistics each arm's own processors normalise with in its deployed path
(``LoadedPolicy.normalization``) against the processor's train-split ones — a checkpoint built or
served with another split's statistics is caught here, not by its action error
(``integrity_problems`` counts what differs; any problem fails the gate whatever the thresholds
say, since it is exactly the dataset/processor owner's failure).

The report also gets a time trace of the first test episode (first predicted step against the
expert) for the predicted-vs-expert plot.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from ilgate.errors import DatasetError, IlgateError
from ilgate.gate_file import SEED_LIMIT
from ilgate.gates.base import Gate, GateOptions, GateResult, GateStatus, Metric, Metrics, RunContext
from ilgate.gates.rung import uses_vae
from ilgate.gates.steering import PARTS_KEY, evaluate_parts, parts_table, steered_policy
from ilgate.gates.timing import (
    TimingContract,
    TimingOptions,
    action_space,
    keys,
    motion_dims,
    osc_position,
    timing_contract,
    train_std,
    units_text,
)
from ilgate.policies.adopt import all_episode_stats, normalisation_findings, provenance_problems
from ilgate.policies.base import STATS_RTOL
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.policies.lerobot_folder import lerobot_normalisers, pipelines_of
from ilgate.processor import ProcessorManifest, load_processor, verify_processor
from ilgate.release.frames import read_frames
from ilgate.release.freeze import verify_release
from ilgate.release.manifest import ReleaseManifest
from ilgate.release.robot import OSC_UNIT, RobotCard
from ilgate.report.plots import BASELINE, CANDIDATE, EXPERT, subplots, svg
from ilgate.report.section import Figure, ResultJson, Table
from ilgate.runtime import ChunkPipeline, PlantStep
from ilgate.verdicts import PairedValues
from ilgate.workspace import Workspace

PHASE_COLUMN = "phase"


class OfflineOptions(GateOptions):
    seed: int = Field(0, ge=0, lt=SEED_LIMIT,
                      description="seed of the test-frame sample (same frames for both arms)")
    frames: int = Field(200, ge=1, description="test frames sampled; all of them when fewer exist")
    trace_frames: int = Field(100, ge=0, description="frames of the first test episode in the action trace")
    position_scale_m: float = Field(
        0.05, gt=0, description="metres per unit of position action (OSC output_max)"
    )
    saturation_level: float = Field(1.0, gt=0, description="|a| at or above this counts as saturated")
    horizon_steps: int = Field(
        10,
        ge=1,
        description="ticks of executed actions scored from each sampled frame, "
        "the same for every arm whatever its K and H_e",
    )


# ---- the test split as arrays ---------------------------------------------------------------
class SplitFrames:
    """The test split's frames, sorted by (episode, frame), as numpy arrays."""

    def __init__(self, release: ReleaseManifest, release_path: Path, observation_keys: list[str]):
        card = release.task_card
        test = release.split_episodes("test")
        if not test:
            raise DatasetError(f"release {release.release_id}: the test split has no frames")
        has_phase = PHASE_COLUMN in (release.schema_ or {})
        columns = list(
            dict.fromkeys([card.action_key, *observation_keys, *([PHASE_COLUMN] if has_phase else [])])
        )
        data = read_frames(release_path, columns, test)
        self.episode = data.row_episode  # (N,)
        self.action = data.columns[card.action_key]  # (N, A)
        self.obs = {k: data.columns[k] for k in observation_keys}  # k -> (N, D_k)
        self.phase = (data.columns[PHASE_COLUMN][:, 0].astype(np.int64) if has_phase
                      else np.zeros(len(data), dtype=np.int64))  # (N,)
        # Row of each episode's first frame and its length, for histories and padding.
        self.start = np.repeat(data.starts, data.lengths)  # (N,) first row of the row's episode
        self.end = np.repeat(data.starts + data.lengths, data.lengths)  # (N,) one past its last row

    def __len__(self) -> int:
        return len(self.episode)

    def history(self, row: int, n_obs_steps: int) -> list[dict[str, np.ndarray]]:
        lo = max(self.start[row], row - max(n_obs_steps, 1) + 1)
        return [{k: v[r] for k, v in self.obs.items()} for r in range(lo, row + 1)]

    def target(self, row: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Expert actions (k, A), validity mask (k,) and target phases (k,) from ``row``."""
        idx = row + np.arange(k)
        valid = idx < self.end[row]
        idx = np.minimum(idx, self.end[row] - 1)  # padded steps get a placeholder, masked out
        return self.action[idx], valid, self.phase[idx]


# ---- scoring --------------------------------------------------------------------------------
def _predict(policy: LoadedPolicy, frames: SplitFrames, rows: np.ndarray) -> np.ndarray:
    n_obs = policy.manifest.n_obs_steps
    chunks = []
    for row in rows:
        policy.reset()
        chunks.append(np.asarray(policy.predict_chunk(frames.history(int(row), n_obs)), dtype=np.float64))
    k = {c.shape for c in chunks}
    if len(k) != 1 or len(next(iter(k))) != 2:
        raise DatasetError(f"predict_chunk must return (K, A) arrays of one shape, got {sorted(k)}")
    return np.stack(chunks)  # (F, K, A)


def _safe_ratio(num: float, den: float) -> float | None:
    return float(num / den) if den > 0 else None


class Chunks:
    """One arm's chunks at test rows, predicted once each (the executor asks for a row's chunk again
    after a replan, and the windows of nearby sampled frames share rows)."""

    def __init__(self, policy: LoadedPolicy, frames: SplitFrames):
        self.policy, self.frames = policy, frames
        self.cache: dict[int, np.ndarray] = {}  # row -> its chunk (K, A)

    def __call__(self, history: Sequence[int]) -> np.ndarray:
        # The pipeline's history holds the rows it was shown; the policy's history comes from the
        # dataset, so a window starting mid-episode still sees the frames before it.
        row = int(history[-1])
        if row not in self.cache:
            self.policy.reset()
            self.cache[row] = np.asarray(self.policy.predict_chunk(
                self.frames.history(row, self.policy.manifest.n_obs_steps)), dtype=np.float64)  # (K, A)
        return self.cache[row]


def executed(policy: LoadedPolicy, c: TimingContract, frames: SplitFrames, rows: np.ndarray, horizon: int,
             state_key: str, phases: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the executor sends on the ``horizon`` ticks from each row: actions (F, H, A), whether
    each tick ran a chunk row (F, H) and the chunk predicted at the row itself (F, K, A)."""
    chunks = Chunks(policy, frames)
    a = frames.action.shape[1]
    acts = np.zeros((len(rows), horizon, a))  # (F, H, A); ticks past the episode's end stay 0, masked
    ran = np.zeros((len(rows), horizon), dtype=bool)  # (F, H)
    profile = c.nominal_profile()
    for i, r in enumerate(rows):
        # The command in force when the window opens: the one recorded on the tick before it (an
        # episode's first frame: its own). Absolute modes hold it until a chunk runs.
        start = c.starting_at(frames.action[max(int(r) - 1, int(frames.start[r]))])
        pipe = ChunkPipeline(chunks, profile, start.executor, start.stamp, seed=0, replan=True)
        for j, t in enumerate(range(int(r), min(int(r) + horizon, int(frames.end[r])))):
            state = frames.obs[state_key][t].astype(np.float64)
            out = pipe.step(
                PlantStep(obs=t, state=state, phase=phases[min(int(frames.phase[t]), len(phases) - 1)])
            )
            acts[i, j], ran[i, j] = out.action, not out.is_fallback
    pred = np.stack([chunks([int(r)]) for r in rows])  # (F, K, A)
    return acts, ran, pred


def score(
    policy: LoadedPolicy,
    c: TimingContract,
    frames: SplitFrames,
    rows: np.ndarray,
    opts: OfflineOptions,
    release: ReleaseManifest,
    phases: list[str],
    state_key: str,
) -> tuple[Metrics, dict[str, Any]]:
    """One arm's offline metrics on ``rows``, in the units of the release's robot card (``c.space``)."""
    space = c.space
    dims = list(space.names)
    std, train_range = action_train_stats(release)  # (A,), ((A,), (A,))
    h = opts.horizon_steps
    acts, ran, pred = executed(policy, c, frames, rows, h, state_key, phases)  # (F, H, A), (F, H), (F, K, A)
    f, k, a = pred.shape
    if a != frames.action.shape[1]:
        raise DatasetError(f"policy predicts {a} action dimensions, the release has {frames.action.shape[1]}")
    target, valid, phase = (np.stack(x) for x in zip(*(frames.target(int(r), h) for r in rows), strict=True))
    # target (F, H, A), valid (F, H), phase (F, H): the expert on the window's ticks
    err = acts - target  # (F, H, A)
    m = valid[..., None].astype(np.float64)  # (F, H, 1)
    n_valid = float(valid.sum())
    metrics: Metrics = {"frames": f, "chunk_size": k, "valid_steps": int(n_valid),
                        "masked_steps": int(valid.size - n_valid),
                        "fallback_steps": int((valid & ~ran).sum())}
    per_dim_l1 = (np.abs(err) * m).sum(axis=(0, 1)) / n_valid  # (A,)
    per_dim_l2 = np.sqrt((err ** 2 * m).sum(axis=(0, 1)) / n_valid)  # (A,)
    metrics["action_l1"] = float(per_dim_l1.mean())
    metrics["action_l2"] = float(np.sqrt((err ** 2 * m).sum() / (n_valid * a)))
    for i, name in enumerate(dims):
        metrics[f"action_l1.dim.{name}"] = float(per_dim_l1[i])
        metrics[f"action_l2.dim.{name}"] = float(per_dim_l2[i])
    phase_frames = {}
    for p, name in enumerate(phases):
        sel = (valid & (phase == p))[..., None]  # (F, H, 1)
        n = float(sel.sum())
        phase_frames[name] = int(n)
        metrics[f"action_l1.phase.{name}"] = _safe_ratio((np.abs(err) * sel).sum(), n * a)
        metrics[f"action_l2.phase.{name}"] = (None if n == 0 else
                                             float(np.sqrt((err ** 2 * sel).sum() / (n * a))))
    metrics["first_step_l1"] = float(np.abs(err[:, 0]).mean())
    # The same in train-std units: one scale for every robot, what a robot-independent bound reads.
    nerr = err / std  # (F, H, A)
    l1_std = float((np.abs(nerr) * m).sum() / (n_valid * a))
    metrics["action_l1_std"] = l1_std
    # Against doing nothing: the executor's own fallback on every tick of the window (hold the
    # command in force for absolute targets; zero motion, grippers held, for deltas). A policy
    # that does not beat it has learnt nothing the robot needs: a robot-independent yardstick.
    held = hold_actions(frames, rows, h, c)  # (F, H, A)
    hold_l1 = float((np.abs((held - target) / std) * m).sum() / (n_valid * a))
    metrics["hold_l1_std"] = hold_l1
    metrics["action_l1_vs_hold"] = _safe_ratio(l1_std, hold_l1)
    motion = motion_dims(space)
    per_frame: dict[str, list[float]] = {}
    # Endpoint: open-loop error after the window's executed actions (the same H for every arm). A
    # delta is summed over the window (the drift it leaves); an absolute target is its last
    # valid command's error (where the window leaves the robot).
    if space.absolute:
        last = np.maximum(valid.sum(axis=1) - 1, 0)  # (F,) last valid tick
        end = err[np.arange(f), last]  # (F, A)
    else:
        end = (err * m).sum(axis=1)  # (F, A)
    for i in motion:
        metrics[f"endpoint_error.dim.{space.names[i]}"] = float(np.abs(end[:, i]).mean())
    end_std = np.sqrt(((end[:, motion] / std[motion]) ** 2).mean(axis=1))  # (F,) RMS over motion dims
    metrics["endpoint_error_std"] = float(end_std.mean())
    per_frame["endpoint_error_std"] = end_std.tolist()
    if osc_position(space):
        pos = [space.names.index(n) for n in ("dx", "dy", "dz")]
        # ilgate's OSC deltas: metres, assuming the controller tracks each delta.
        endpoint = np.linalg.norm(end[:, pos] * opts.position_scale_m, axis=1)  # (F,)
        metrics["endpoint_error_m"] = float(endpoint.mean())
        metrics["endpoint_error_m.p95"] = float(np.percentile(endpoint, 95))
        per_frame["endpoint_error_m"] = endpoint.tolist()
    metrics["endpoint_horizon"] = h
    # The chunk predicted at the sampled frame, every valid row: what the prediction itself is worth.
    p_target, p_valid, _ = (
        np.stack(x) for x in zip(*(frames.target(int(r), k) for r in rows), strict=True)
    )  # (F, K, ·)
    metrics["predicted_l1"] = float(
        (np.abs(pred - p_target) * p_valid[..., None]).sum() / (p_valid.sum() * a)
    )
    # Saturation: executed motion elements at the edge of what the robot may be commanded (the
    # gripper's open/close is binary by design): the card's limits where it gives them, else
    # |a| >= saturation_level for normalised OSC, else the train split's own action range.
    lo, hi = saturation_band(space, train_range, opts.saturation_level)
    arm_mask = np.broadcast_to(m, err.shape)[..., motion]  # (F, H, arm)
    n_arm = float(arm_mask.sum())

    def saturated(x: np.ndarray) -> np.ndarray:
        x = x[..., motion]
        return (x >= hi[motion]) | (x <= lo[motion])

    metrics["saturation_rate"] = _safe_ratio((saturated(acts) * arm_mask).sum(), n_arm)
    metrics["expert_saturation_rate"] = _safe_ratio((saturated(target) * arm_mask).sum(), n_arm)
    # Per frame, for the paired tests of change bounds: the same frames for both arms.
    frame_l1 = (np.abs(err) * m).sum(axis=(1, 2)) / (np.maximum(valid.sum(axis=1), 1) * a)  # (F,)
    frame_nl1 = (np.abs(nerr) * m).sum(axis=(1, 2)) / (np.maximum(valid.sum(axis=1), 1) * a)  # (F,)
    per_frame |= {"action_l1": frame_l1.tolist(), "action_l1_std": frame_nl1.tolist(),
                  "first_step_l1": np.abs(err[:, 0]).mean(axis=1).tolist()}
    return metrics, {"phase_frames": phase_frames, "per_frame": per_frame}


def hold_actions(frames: SplitFrames, rows: np.ndarray, horizon: int, c: TimingContract) -> np.ndarray:
    """(F, H, A): what the fallback sends on every tick of each window, from the command in force
    when it opens (the tick before it; an episode's first frame: its own)."""
    before = np.stack([frames.action[max(int(r) - 1, int(frames.start[r]))] for r in rows]).astype(np.float64)
    held = np.repeat(before[:, None, :], horizon, axis=1)  # (F, H, A)
    if not c.executor.absolute:
        motion = [i for i in range(held.shape[2]) if i not in c.executor.grippers]
        held[..., motion] = 0.0
    return held


def action_train_stats(release: ReleaseManifest) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The train split's action std and (min, max), per dimension."""
    stats = release.stats.features[release.task_card.action_key]
    return train_std(release, release.task_card.action_key), (np.asarray(stats.min, dtype=np.float64),
                                                             np.asarray(stats.max, dtype=np.float64))


def saturation_band(space: RobotCard, train_range: tuple[np.ndarray, np.ndarray],
                    level: float) -> tuple[np.ndarray, np.ndarray]:
    """Per action dimension, the (lo, hi) at or past which a command counts as saturated."""
    lo, hi = (np.array(x, dtype=np.float64) for x in train_range)
    if space.units and set(space.units[i] for i in motion_dims(space)) == {OSC_UNIT}:
        lo[:], hi[:] = -level, level
    for name, (a, b) in space.limits.items():
        i = space.names.index(name)
        lo[i], hi[i] = a, b
    return lo, hi


def units_of(space: RobotCard, metrics: Metrics) -> dict[str, str]:
    """The unit of every action metric this run reported, as the report shows it."""
    every = units_text(space)
    out = {"action_l1": every, "action_l2": every, "first_step_l1": every, "predicted_l1": every,
           "action_l1_std": "train std", "endpoint_error_std": "train std (RMS over motion dims)",
           "hold_l1_std": "train std", "action_l1_vs_hold": "ratio"}
    for i, name in enumerate(space.names):
        for key in (f"action_l1.dim.{name}", f"action_l2.dim.{name}", f"endpoint_error.dim.{name}"):
            if key in metrics:
                out[key] = space.units[i]
    if "endpoint_error_m" in metrics:
        out["endpoint_error_m"] = "m (assuming the controller tracks each delta)"
    return out


def verify_inputs(ctx: RunContext) -> list[str]:
    """Release files re-hashed; processor statistics and golden batch recomputed (round trip); and
    each arm normalises with its *own* processor's (train-split) statistics in its deployed path.

    A baseline may have been trained on another release — the parent of a DAgger round's child
    release, say — so its normaliser is held to the processor its manifest names, not to the
    candidate's (whose statistics include data the baseline never saw)."""
    problems = ([f"release {ctx.release.release_id}: {p}"
                 for p in verify_release(ctx.workspace, ctx.release.release_id)]
                + [f"processor {ctx.processor.processor_id}: {p}"
                   for p in verify_processor(ctx.workspace, ctx.processor.processor_id)]
                + normalization_problems(ctx.candidate, ctx.processor, ctx.workspace))
    if ctx.baseline is not None:
        own = ctx.baseline.manifest.processor_id
        if own == ctx.processor.processor_id:
            problems += normalization_problems(ctx.baseline, ctx.processor, ctx.workspace)
        else:
            try:
                problems += [f"processor {own}: {p}" for p in verify_processor(ctx.workspace, own)]
                problems += normalization_problems(ctx.baseline, load_processor(ctx.workspace, own),
                                                   ctx.workspace)
            except IlgateError as exc:
                problems.append(f"baseline {ctx.baseline.manifest.checkpoint_id}'s processor {own}: {exc}")
    return problems




def normalization_problems(policy: Any, proc: ProcessorManifest, ws: Workspace | None = None) -> list[str]:
    """Where the statistics ``policy`` really normalises with differ from ``proc``'s train-split ones
    (a checkpoint whose processor was built from the wrong split, or replaced after freezing)."""
    manifest = getattr(policy, "manifest", None)
    if manifest is not None and manifest.origin is not None:
        if ws is None:
            raise IlgateError(f"checkpoint {manifest.checkpoint_id} is adopted: its normalisation is checked "
                              "against its release's files, which needs the workspace")
        return _adopted_problems(policy, proc, ws)
    have = policy.normalization() if hasattr(policy, "normalization") else None
    if have is None:
        return []
    ckpt = policy.manifest.checkpoint_id
    out = []
    for key, st in sorted(proc.stats.items()):
        got = have.get(key)
        if got is None or "mean" not in got or "std" not in got:
            out.append(f"checkpoint {ckpt} does not normalise {key} (processor {proc.processor_id} does)")
            continue
        for name in ("mean", "std"):
            want = np.asarray(getattr(st, name), dtype=np.float64)
            g = got[name]
            if g.shape != want.shape or not np.allclose(g, want, rtol=STATS_RTOL, atol=STATS_RTOL * float(
                    np.max(np.abs(want), initial=1.0))):
                diff = float(np.max(np.abs(g - want))) if g.shape == want.shape else float("nan")
                out.append(f"checkpoint {ckpt} normalises {key} with a {name} that is not processor "
                           f"{proc.processor_id}'s train-split statistics (max difference {diff:.4g})")
    return out


def _adopted_problems(policy: LoadedPolicy, proc: ProcessorManifest, ws: Workspace) -> list[str]:
    """A checkpoint trained elsewhere: whose statistics its normalisers apply, re-derived from the
    loaded pipelines (not the manifest's record), and the episodes its origin says it read. A
    feature it does not normalise uses no statistics, so it cannot leak any (adopt reports it)."""
    m = policy.manifest
    assert m.origin is not None
    keys = [*m.features.observation_keys, m.features.action_key]
    findings = normalisation_findings(lerobot_normalisers(pipelines_of(policy.policy)), proc,
                                      all_episode_stats(ws, proc.release_id), keys)
    return provenance_problems(m.checkpoint_id, proc.release_id, findings, m.origin.episodes_seen)


class OfflineGate(Gate):
    name = "offline"
    owner = "dataset/processors"
    Options = OfflineOptions
    metrics = (
        Metric(
            "action_l1",
            "card units",
            "mean |executed - expert| over the valid window ticks and dimensions",
            paired=True,
        ),
        Metric("action_l2", "card units", "root-mean-square error over the same"),
        Metric("action_l1.dim.*", "card units", "action_l1 per action dimension"),
        Metric("action_l2.dim.*", "card units", "action_l2 per action dimension"),
        Metric("action_l1.phase.*", "card units", "action_l1 per phase of the target frame"),
        Metric("action_l2.phase.*", "card units", "action_l2 per phase of the target frame"),
        Metric("first_step_l1", "card units", "error of the action that would run now", paired=True),
        Metric(
            "endpoint_error_m",
            "m",
            "open-loop eef position error after the window's executed actions "
            "(endpoint_horizon ticks, every arm)",
            paired=True,
        ),
        Metric("endpoint_error_m.p95", "m", "its 95th percentile"),
        Metric("endpoint_error.dim.*", "card units", "per motion dimension: |drift| of a delta summed over "
                                                     "the window, |error| of an absolute target at its end"),
        Metric("endpoint_error_std", "train std", "RMS over motion dimensions of that endpoint error in "
                                                  "train-std units (every robot)", paired=True),
        Metric("action_l1_std", "train std", "action_l1 with each dimension in train-std units: one "
                                             "scale for every robot", paired=True),
        Metric("hold_l1_std", "train std", "action_l1_std of doing nothing: the fallback on every tick"),
        Metric("action_l1_vs_hold", "ratio", "action_l1_std / hold_l1_std: below 1 beats doing nothing"),
        Metric("saturation_rate", "fraction", "executed arm elements at or above saturation_level"),
        Metric("expert_saturation_rate", "fraction", "the same on the expert's actions"),
        Metric("frames", "count", "test frames scored"),
        Metric("valid_steps", "count", "window ticks inside their episode"),
        Metric("masked_steps", "count", "window ticks past the episode's end (not scored)"),
        Metric("fallback_steps", "count", "window ticks the executor served with the fallback"),
        Metric(
            "predicted_l1",
            "card units",
            "mean |error| over every valid row of the chunk predicted "
            "at the sampled frame (not comparable across K)",
        ),
        Metric("chunk_size", "steps", "K of the policy's chunks"),
        Metric("endpoint_horizon", "steps", "ticks summed for endpoint_error_m (horizon_steps)"),
        Metric("integrity_problems", "count", "release or processor checks that failed (fails the gate)"),
        Metric("steering.*", "mixed", "a steered checkpoint's parts on the test split: world_model_mse.h<j> "
                                      "and copy_mse.h<j> (normalised units), value_ranking_accuracy"),
    )
    headline = ("action_l1", "action_l2", "endpoint_error_m", "saturation_rate", "frames")
    checklist = ("golden_batch",)
    supports = ("act_gain_separated",)  # the closed-loop comparison (simulation) is the main evidence
    ladder_metric = "action_l1"

    def cannot_report(self, metric: str, space: RobotCard) -> str | None:
        if metric.startswith("endpoint_error_m") and not osc_position(space):
            return (f"endpoint_error_m is metres of OSC pose-delta drift, and this robot's actions are "
                    f"{space.action_kind} (bound endpoint_error_std or endpoint_error.dim.<name>)")
        return super().cannot_report(metric, space)

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(OfflineOptions)
        card = ctx.release.task_card
        problems = verify_inputs(ctx)
        state_key = keys(ctx)[0]
        obs_keys = list(ctx.processor.observation_keys
                        or [k for k in (card.state_key, card.env_state_key) if k])
        frames = SplitFrames(ctx.release, ctx.release_path, list(dict.fromkeys([*obs_keys, state_key])))
        space = action_space(ctx.release)
        dims = list(space.names)
        phases = list(card.phases) or ["all"]
        rng = np.random.default_rng(opts.seed)
        n = min(opts.frames, len(frames))
        rows = np.sort(rng.choice(len(frames), size=n, replace=False))  # (F,)
        arms = [("candidate", ctx.candidate)] + ([("baseline", ctx.baseline)] if ctx.baseline else [])
        # Each arm under its own timing contract, with the timing gates' defaults.
        contracts = {arm: timing_contract(ctx, TimingOptions(), policy) for arm, policy in arms}
        trace_rows = self._trace_rows(frames, opts.trace_frames)
        scored: dict[str, Metrics] = {}
        traces: dict[str, list] = {}
        extra: dict[str, Any] = {}
        per_frame: dict[str, dict[str, list[float]]] = {}
        with ctx.progress("offline: scoring test frames", len(arms) * (n + len(trace_rows))) as advance:
            for arm, policy in arms:
                scored[arm], extra = score(
                    policy, contracts[arm], frames, rows, opts, ctx.release, phases, state_key
                )
                per_frame[arm] = extra["per_frame"]
                advance(n)
                if len(trace_rows):
                    traces[arm] = _predict(policy, frames, trace_rows)[:, 0].tolist()  # (T, A)
                    advance(len(trace_rows))
        test_eps = sorted(set(frames.episode.tolist()))
        details = {
            "dims": dims,
            "units": units_of(space, scored["candidate"]),
            "action_kind": space.action_kind,
            "phases": phases,
            "phase_frames": extra["phase_frames"],
            "sample": {"seed": opts.seed, "frames": n, "available": len(frames), "episodes": len(test_eps)},
            "executed": {
                "horizon_steps": opts.horizon_steps,
                "profile": "nominal: latency 0, drop 0, replan on",
                "contract": {arm: c.record() for arm, c in contracts.items()},
            },
            "trace": (
                {
                    "episode": int(frames.episode[trace_rows[0]]),
                    "frame_index": [int(r - frames.start[r]) for r in trace_rows],
                    "expert": frames.action[trace_rows].tolist(),
                    "candidate": traces.get("candidate"),
                    "baseline": traces.get("baseline"),
                }
                if len(trace_rows)
                else None
            ),
        }
        artifact = ctx.write_artifact(
            "sample",
            {
                "rows": rows.tolist(),
                "episode": frames.episode[rows].tolist(),
                "frame_index": (rows - frames.start[rows]).tolist(),
            },
        )
        for arm_metrics in scored.values():
            arm_metrics["integrity_problems"] = len(problems)
        details["integrity_problems"] = problems
        steered = steered_policy(ctx.candidate)
        if steered is not None:  # seed 002's parts, judged on the held-out frames they never saw
            parts_m, details[PARTS_KEY] = evaluate_parts(steered, ctx.release, ctx.release_path, opts.seed)
            scored["candidate"].update(parts_m)
        paired = (
            {
                k: PairedValues(
                    unit="frame", keys=rows.tolist(), candidate=v, baseline=per_frame["baseline"][k]
                )
                for k, v in per_frame["candidate"].items()
            }
            if "baseline" in per_frame
            else None
        )
        result = self.result(
            ctx,
            scored["candidate"],
            scored.get("baseline"),
            details=details,
            artifacts=[artifact],
            evidence=self._evidence(ctx, scored, problems),
            paired=paired,
        )
        if problems:
            why = f"{len(problems)} integrity problem(s): {problems[0]}"
            result = result.model_copy(update={"status": GateStatus.FAIL,
                                               "reason": "; ".join(filter(None, [why, result.reason]))})
        return result

    @staticmethod
    def _trace_rows(frames: SplitFrames, limit: int) -> np.ndarray:
        if limit == 0:
            return np.zeros(0, dtype=np.int64)
        first = int(frames.start[0])
        length = int(frames.end[0] - first)
        step = max(1, int(np.ceil(length / limit)))
        return np.arange(first, first + length, step)[:limit]

    @staticmethod
    def _evidence(ctx: RunContext, scored: dict[str, Metrics], problems: list[str]) -> dict[str, str]:
        proc, rel = ctx.processor, ctx.release
        m = scored["candidate"]
        n_golden = len(proc.golden.frames)
        check = (
            f"open: {len(problems)} problem(s) re-verifying release and processor: {problems[0]}"
            if problems
            else f"release {rel.release_id} files re-hashed and processor {proc.processor_id}'s train-only "
            f"statistics and golden batch ({n_golden} frames) recomputed: all match"
        )
        evidence = {"golden_batch": (f"{check}; {m['frames']} test frames scored with {m['masked_steps']} "
                                     "padded chunk steps masked out")}
        stage = ctx.candidate_manifest.stage  # named in the evidence; the rung's facts decide
        bm = ctx.baseline_manifest
        if uses_vae(ctx.candidate_manifest) and bm is not None:
            b = scored["baseline"]
            evidence["act_gain_separated"] = (
                f"baseline {bm.checkpoint_id} (stage {bm.stage}, chunk_size {bm.chunk_size}) "
                f"{'on the same release' if bm.release_id == rel.release_id else 'on ANOTHER release'}; "
                f"offline action L1 {m['action_l1']:.4g} vs {b['action_l1']:.4g} on the same frames")
        elif uses_vae(ctx.candidate_manifest):
            evidence["act_gain_separated"] = "open: no baseline, so the gain is not separated from anything"
        else:
            evidence["act_gain_separated"] = f"not applicable: candidate stage {stage}"
        return evidence

    def tables(self, result: ResultJson) -> list[Table]:
        parts = parts_table((result.get("details") or {}).get(PARTS_KEY) or {})
        return [parts] if parts is not None else []

    def figures(self, result: ResultJson) -> list[Figure]:
        figs: list[Figure] = []
        details = result.get("details") or {}
        phases = details.get("phases") or []
        if phases:
            m, b = result.get("metrics") or {}, result.get("baseline_metrics")
            fig, ax = subplots(6.4, 2.6)
            ax = ax[0, 0]
            x = np.arange(len(phases))
            width = 0.38 if b else 0.7
            cand = [m.get(f"action_l1.phase.{p}") or 0.0 for p in phases]
            ax.bar(x - (width / 2 if b else 0), cand, width, color=CANDIDATE, label="candidate")
            if b:
                ax.bar(x + width / 2, [b.get(f"action_l1.phase.{p}") or 0.0 for p in phases], width,
                       color=BASELINE, label="baseline")
            frames = details.get("phase_frames", {})
            ax.set_xticks(x, [f"{p}\n(n={frames.get(p, 0)})" for p in phases])
            ax.set_ylabel(f"action L1 ({(details.get('units') or {}).get('action_l1', 'action units')})")
            ax.legend(fontsize=7)
            figs.append(("Offline action error per phase (test split)", svg(fig)))
        trace = details.get("trace")
        if trace and trace.get("expert"):
            names = details.get("dims") or [f"a{i}" for i in range(len(trace["expert"][0]))]
            t = trace["frame_index"]
            expert_actions = np.asarray(trace["expert"])  # (T, A)
            cand_actions = np.asarray(trace["candidate"])  # (T, A)
            base = np.asarray(trace["baseline"]) if trace.get("baseline") else None
            ncols = 4
            nrows = int(np.ceil(len(names) / ncols))
            fig, axes = subplots(8.0, 1.9 * nrows, nrows, ncols, sharex=True, layout="constrained")
            for i, ax in enumerate(axes.flat):
                if i >= len(names):
                    ax.axis("off")
                    continue
                ax.plot(t, expert_actions[:, i], color=EXPERT, lw=1.2, label="expert")
                ax.plot(t, cand_actions[:, i], color=CANDIDATE, lw=1.0, label="candidate")
                if base is not None:
                    ax.plot(t, base[:, i], color=BASELINE, lw=1.0, ls="--", label="baseline")
                ax.set_title(names[i])
            axes.flat[0].legend(fontsize=6)
            figs.append((f"Predicted vs expert actions, test episode {trace.get('episode')} "
                         "(first predicted step)", svg(fig)))
        return figs
