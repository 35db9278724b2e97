"""Mode averaging: does a rung's action fall between two operators' actions from matched states?

Plain BC regresses the mean of its targets. Where two operators did different things from
(nearly) the same state, the mean is an action neither took — the failure chunking (and
ACT's latent) is meant to fix. Measured on the training split, where the conflicting labels
are: every frame of a seeded sample of anchors is matched with its nearest frame of *another*
operator (observation features standardised by the train split's own spread); a pair counts
when the two states are within ``STATE_TOLERANCE`` (RMS, in standard deviations) and the two
operators' arm actions differ by at least ``ACTION_SPREAD`` (normalised OSC units). Each
rung predicts from the anchor's observation history; its first (executed) action â is
projected on the segment a1 → a2 (arm dimensions, gripper excluded):

    t = (â − a1)·(a2 − a1) / |a2 − a1|²,   d = distance of â from that line

and is **between** when 0.25 ≤ t ≤ 0.75 and d ≤ |a2 − a1| / 2 (the middle half of the
segment, not far off it); **at an operator** when it is that close to either end instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from pydantic import Field

from ilgate.contracts import Frozen
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.release.frames import read_frames
from ilgate.release.manifest import ReleaseManifest

GROUP = "operator"
ANCHORS = 800  # sampled anchor frames (seeded)
MAX_PAIRS = 300  # matched pairs scored per rung (the nearest ones)
STATE_TOLERANCE = 0.15  # RMS distance in train standard deviations
ACTION_SPREAD = 0.2  # |a2 - a1| over the arm dimensions, normalised OSC units
SEED = 0


class RungModes(Frozen):
    stage: str
    checkpoint_id: str
    between: float = Field(description="fraction of matched pairs where the action falls between the operators'")
    at_operator: float = Field(description="fraction where it sits at one operator's action")
    mean_t: float = Field(description="mean position along a1 -> a2 (0.5 = the average of the two)")


class ModeAveraging(Frozen):
    pairs: int = Field(description="matched cross-operator state pairs scored")
    operators: list[str]
    state_tolerance: float
    action_spread: float
    rungs: list[RungModes]
    note: str = ""


def _standardised(x: np.ndarray) -> np.ndarray:
    std = x.std(axis=0)
    return (x - x.mean(axis=0)) / np.where(std > 1e-6, std, 1.0)


def matched_pairs(state: np.ndarray, action: np.ndarray, operator: np.ndarray, arm: list[int]
                  ) -> list[tuple[int, int]]:
    """(anchor row, matched row of another operator), nearest first, at most MAX_PAIRS."""
    z = _standardised(state)  # (N, D)
    rng = np.random.default_rng(SEED)
    anchors = np.sort(rng.choice(len(z), size=min(ANCHORS, len(z)), replace=False))  # (M,)
    sq = (z ** 2).sum(axis=1)  # (N,)
    found = []
    for start in range(0, len(anchors), 100):
        a = anchors[start:start + 100]  # (m,)
        d2 = sq[a, None] + sq[None, :] - 2.0 * z[a] @ z.T  # (m, N) squared distance
        d = np.sqrt(np.maximum(d2, 0.0) / z.shape[1])  # (m, N) RMS distance per feature
        d[operator[a][:, None] == operator[None, :]] = np.inf  # another operator only
        nearest = d.argmin(axis=1)  # (m,)
        for k, (i, j) in enumerate(zip(a.tolist(), nearest.tolist())):
            dist = float(d[k, j])
            spread = float(np.linalg.norm(action[i, arm] - action[j, arm]))
            if dist <= STATE_TOLERANCE and spread >= ACTION_SPREAD:
                found.append((dist, i, j))
    found.sort()
    return [(i, j) for _, i, j in found[:MAX_PAIRS]]


def position(pred: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> tuple[float, float, float]:
    """(t, distance off the line, |a2 - a1|) of ``pred`` against the segment a1 -> a2."""
    seg = a2 - a1
    length = float(np.linalg.norm(seg))
    t = float(np.dot(pred - a1, seg) / (length ** 2))
    off = float(np.linalg.norm(pred - (a1 + t * seg)))
    return t, off, length


def mode_averaging(release: ReleaseManifest, release_path: Path, observation_keys: list[str],
                   policies: Mapping[str, LoadedPolicy]) -> ModeAveraging:
    """``policies``: stage -> the rung's representative, loaded."""
    card = release.task_card
    train = release.split_episodes("train")
    operators = {ep.episode_index: ep.groups.get(GROUP) for ep in release.episodes}
    names = sorted({operators[e] for e in train if operators.get(e)})
    empty = dict(operators=names, state_tolerance=STATE_TOLERANCE, action_spread=ACTION_SPREAD, rungs=[])
    if len(names) < 2:
        return ModeAveraging(pairs=0, note=f"the train split holds {len(names)} operator(s): no two to "
                                           "average between", **empty)
    data = read_frames(release_path, [card.action_key, *observation_keys], train)
    action = data.columns[card.action_key].astype(np.float64)  # (N, A)
    state = np.concatenate([data.columns[k] for k in observation_keys], axis=1).astype(np.float64)  # (N, D)
    row_op = np.array([operators[e] or "" for e in data.row_episode.tolist()])  # (N,)
    dims = list(card.action_names) or [f"a{i}" for i in range(action.shape[1])]
    arm = [i for i, n in enumerate(dims) if "gripper" not in n]
    pairs = matched_pairs(state, action, row_op, arm)
    if not pairs:
        return ModeAveraging(pairs=0, note="no cross-operator states within the tolerance whose actions differ",
                             **empty)
    start = np.repeat(data.starts, data.lengths)  # (N,) first row of each row's episode
    rungs = []
    for stage, policy in policies.items():
        h_o = max(policy.manifest.n_obs_steps, 1)
        between = at_op = 0
        ts = []
        for i, j in pairs:
            lo = max(int(start[i]), i - h_o + 1)
            history = [{k: data.columns[k][r] for k in observation_keys} for r in range(lo, i + 1)]
            policy.reset()
            pred = np.asarray(policy.predict_chunk(history), dtype=np.float64)[0, arm]  # (arm,)
            t, off, length = position(pred, action[i, arm], action[j, arm])
            ts.append(t)
            close = off <= length / 2
            between += close and 0.25 <= t <= 0.75
            at_op += close and (abs(t) < 0.25 or abs(t - 1) < 0.25)
        rungs.append(RungModes(stage=stage, checkpoint_id=policy.manifest.checkpoint_id,
                               between=between / len(pairs), at_operator=at_op / len(pairs),
                               mean_t=float(np.mean(ts))))
    return ModeAveraging(pairs=len(pairs), operators=names, state_tolerance=STATE_TOLERANCE,
                         action_spread=ACTION_SPREAD, rungs=rungs)
