"""Mode averaging: does a rung's action fall between two operators' actions from matched states?

Plain BC regresses the mean of its targets. Where two operators did different things from
(nearly) the same state, the mean is an action neither took — the failure chunking (and
ACT's latent) is meant to fix. Measured at held-out states (the test split, so that no rung
has fitted the anchor's own label): each anchor of a seeded sample is matched with its nearest
*training* frame of each operator (observation features standardised by the train split's
spread, RMS distance in standard deviations). The anchor is a **matched state** when its two
nearest operators' frames both lie within the data's own resolution — the median distance from
a training frame to the nearest frame of the *same* operator in *another* episode: two
operators' labels that close conflict as much as one operator's own episodes do (a fixed
tolerance finds no pair in a small release and too many in a big one) — and their arm actions
a1, a2 differ by at least ``ACTION_SPREAD`` (normalised OSC units). Each rung predicts from the
anchor's observation history; its first (executed) action â is projected on the segment a1 → a2
(arm dimensions, gripper excluded):

    t = (â − a1)·(a2 − a1) / |a2 − a1|²,   d = distance of â from that line

and is **between** when 0.25 ≤ t ≤ 0.75 and d ≤ |a2 − a1| / 2 (the middle half of the
segment, not far off it); **at an operator** when it is that close to either end instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from pydantic import Field

from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.release.frames import EpisodeArrays, read_frames
from ilgate.release.manifest import ReleaseManifest
from ilgate.verdicts import Frozen

GROUP = "operator"
ANCHORS = 800  # sampled held-out anchor frames (seeded)
MAX_PAIRS = 300  # matched states scored per rung (the best matched)
ACTION_SPREAD = 0.2  # |a2 - a1| over the arm dimensions, normalised OSC units (1 cm per step)
SEED = 0


class RungModes(Frozen):
    stage: str
    checkpoint_id: str
    between: float = Field(
        description="fraction of matched states where the action falls between the operators'"
    )
    at_operator: float = Field(description="fraction where it sits at one operator's action")
    mean_t: float = Field(description="mean position along a1 -> a2 (0.5 = the average of the two)")


class ModeAveraging(Frozen):
    pairs: int = Field(description="matched held-out states scored (each with two operators' train actions)")
    operators: list[str]
    state_tolerance: float = Field(
        description="RMS distance (train sd) both operators' frames are within: the "
        "median same-operator, other-episode nearest distance in train"
    )
    action_spread: float
    rungs: list[RungModes]
    note: str = ""


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m, N) RMS distance per feature between the rows of a (m, D) and b (N, D)."""
    d2 = (a ** 2).sum(axis=1)[:, None] + (b ** 2).sum(axis=1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(d2, 0.0) / b.shape[1])


def resolution(train: np.ndarray, operator: np.ndarray, episode: np.ndarray) -> float:
    """Median distance from a (sampled) training frame to the same operator's nearest frame of
    another episode; nan when no operator has two episodes."""
    rng = np.random.default_rng(SEED)
    rows = np.sort(rng.choice(len(train), size=min(ANCHORS, len(train)), replace=False))
    near = []
    for start in range(0, len(rows), 100):
        r = rows[start:start + 100]
        d = _distances(train[r], train)  # (m, N)
        other = (operator[r][:, None] == operator[None, :]) & (episode[r][:, None] != episode[None, :])
        near += np.where(other, d, np.inf).min(axis=1).tolist()
    finite = [x for x in near if np.isfinite(x)]
    return float(np.median(finite)) if finite else float("nan")


def matched_states(anchor: np.ndarray, train: np.ndarray, operator: np.ndarray, action: np.ndarray,
                   arm: list[int], tolerance: float) -> list[tuple[int, int, int]]:
    """(anchor row, train row of one operator, train row of another) for the best-matched anchors
    whose two nearest operators are both within ``tolerance`` and acted differently. ``anchor``
    and ``train`` are standardised alike: (M, D) and (N, D)."""
    names = sorted(set(operator.tolist()))
    nearest: dict[str, list[tuple[float, int]]] = {o: [] for o in names}  # per anchor: (distance, row)
    for start in range(0, len(anchor), 100):
        d = _distances(anchor[start:start + 100], train)  # (m, N)
        for o in names:
            masked = np.where(operator[None, :] == o, d, np.inf)  # (m, N)
            rows = masked.argmin(axis=1)  # (m,)
            nearest[o] += list(zip(masked[np.arange(len(d)), rows].tolist(), rows.tolist(), strict=True))
    found = []
    for k in range(len(anchor)):
        (d1, r1), (d2, r2) = sorted((nearest[o][k] for o in names), key=lambda x: x[0])[:2]
        if d2 <= tolerance and float(np.linalg.norm(action[r1, arm] - action[r2, arm])) >= ACTION_SPREAD:
            found.append((d2, k, r1, r2))
    found.sort()
    return [(k, r1, r2) for _, k, r1, r2 in found[:MAX_PAIRS]]


def position(pred: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> tuple[float, float, float]:
    """(t, distance off the line, |a2 - a1|) of ``pred`` against the segment a1 -> a2."""
    seg = a2 - a1
    length = float(np.linalg.norm(seg))
    t = float(np.dot(pred - a1, seg) / (length ** 2))
    off = float(np.linalg.norm(pred - (a1 + t * seg)))
    return t, off, length


def _state(data: EpisodeArrays, keys: list[str]) -> np.ndarray:
    return np.concatenate([data.columns[k] for k in keys], axis=1).astype(np.float64)  # (N, D)


def mode_averaging(release: ReleaseManifest, release_path: Path, observation_keys: list[str],
                   policies: Mapping[str, LoadedPolicy]) -> ModeAveraging:
    """``policies``: stage -> the rung's representative, loaded."""
    card = release.task_card
    train_eps, test_eps = release.split_episodes("train"), release.split_episodes("test")
    operators = {ep.episode_index: ep.groups.get(GROUP) for ep in release.episodes}
    names = sorted({operators[e] for e in train_eps if operators.get(e)})
    empty = dict(operators=names, action_spread=ACTION_SPREAD, state_tolerance=0.0, rungs=[])
    if len(names) < 2:
        return ModeAveraging(
            pairs=0,
            note=f"the train split holds {len(names)} operator(s): no two to average between",
            **empty,
        )
    if not test_eps:
        return ModeAveraging(
            pairs=0, note="the release has no test split to take held-out states from", **empty
        )
    train = read_frames(release_path, [card.action_key, *observation_keys], train_eps)
    test = read_frames(release_path, observation_keys, test_eps)
    action = train.columns[card.action_key].astype(np.float64)  # (N, A)
    x = _state(train, observation_keys)  # (N, D)
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    rng = np.random.default_rng(SEED)
    anchors = np.sort(rng.choice(len(test), size=min(ANCHORS, len(test)), replace=False))  # (M,) test rows
    row_op = np.array([operators[e] or "" for e in train.row_episode.tolist()])  # (N,)
    dims = list(card.action_names) or [f"a{i}" for i in range(action.shape[1])]
    arm = [i for i, n in enumerate(dims) if "gripper" not in n]
    z = (x - mean) / std  # (N, D)
    tolerance = resolution(z, row_op, train.row_episode)
    if tolerance != tolerance:
        return ModeAveraging(
            pairs=0, note="no operator has two training episodes to measure the data's resolution", **empty
        )
    found = matched_states(
        (_state(test, observation_keys)[anchors] - mean) / std, z, row_op, action, arm, tolerance
    )
    if not found:
        return ModeAveraging(pairs=0, **{**empty, "state_tolerance": tolerance},
                             note="no held-out state near two operators whose actions differ")
    start = np.repeat(test.starts, test.lengths)  # (N_test,) first row of each row's episode
    rungs = []
    for stage, policy in policies.items():
        h_o = max(policy.manifest.n_obs_steps, 1)
        between = at_op = 0
        ts = []
        for k, r1, r2 in found:
            row = int(anchors[k])
            lo = max(int(start[row]), row - h_o + 1)
            history = [{key: test.columns[key][r] for key in observation_keys} for r in range(lo, row + 1)]
            policy.reset()
            pred = np.asarray(policy.predict_chunk(history), dtype=np.float64)[0, arm]  # (arm,)
            t, off, length = position(pred, action[r1, arm], action[r2, arm])
            ts.append(t)
            close = off <= length / 2
            between += close and 0.25 <= t <= 0.75
            at_op += close and (abs(t) < 0.25 or abs(t - 1) < 0.25)
        rungs.append(RungModes(stage=stage, checkpoint_id=policy.manifest.checkpoint_id,
                               between=between / len(found), at_operator=at_op / len(found),
                               mean_t=float(np.mean(ts))))
    return ModeAveraging(pairs=len(found), operators=names, state_tolerance=tolerance,
                         action_spread=ACTION_SPREAD, rungs=rungs)
