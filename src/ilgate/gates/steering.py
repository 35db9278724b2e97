"""What a steered checkpoint (seed 002, ``ilgate steer``) did in the closed loop, from its own log.

Every rollout of a steered policy records which candidate source each decision chose (the base's
chunks, ``policy``, or a primitive by name) and, for each decision whose next request came within
the imagined horizon, whether the progress the world model predicted for the chosen candidate was
realised: the value model on the real observation moved the same way (up, down, or within
``FLAT`` of flat). Summed over an arm's rollouts, as metrics (``steering.*``) and one report table.
Arms of other checkpoints record nothing and get neither.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ilgate.policies.steer_models import PHASE_COLUMN, progress_targets
from ilgate.policies.steered import SteeredPolicy
from ilgate.release.frames import chunk_indices, read_frames
from ilgate.release.manifest import ReleaseManifest
from ilgate.verdicts import Metrics

KEY = "steering"  # the episode row's field (absent for a policy that logs nothing)
PARTS_KEY = "steering_parts"  # the offline gate's details: the parts on the test split
# Value ranking: pairs of frames of one test episode whose true progress differs by at least this.
MIN_PROGRESS_GAP = 0.05
RANKING_PAIRS = 2000


def steering_metrics(rows: list[dict[str, Any]]) -> tuple[Metrics, dict[str, Any] | None]:
    """The arm's steering metrics and details (empty and None when no rollout logged steering)."""
    logs = [r[KEY] for r in rows if r.get(KEY)]
    if not logs:
        return {}, None
    chosen: dict[str, int] = {}
    for log in logs:
        for source, n in log["chosen"].items():
            chosen[source] = chosen.get(source, 0) + int(n)
    decisions = sum(chosen.values())
    checked = sum(int(log["checked"]) for log in logs)
    agreed = sum(int(log["agreed"]) for log in logs)
    predicted = sum(float(log["predicted_gain"]) for log in logs)
    realised = sum(float(log["realised_gain"]) for log in logs)
    by_source: dict[str, list[float]] = {}
    for log in logs:
        for source, row in (log.get("by_source") or {}).items():
            acc = by_source.setdefault(source, [0, 0, 0.0, 0.0])
            for i, x in enumerate(row):
                acc[i] += x
    policy = chosen.get("policy", 0)
    m: Metrics = {
        "steering.decisions": decisions,
        "steering.policy_chosen_rate": policy / decisions if decisions else None,
        "steering.primitive_chosen_rate": (decisions - policy) / decisions if decisions else None,
        "steering.agreement_rate": agreed / checked if checked else None,
        "steering.checked": checked,
        "steering.predicted_gain_mean": predicted / checked if checked else None,
        "steering.realised_gain_mean": realised / checked if checked else None,
    }
    m.update({f"steering.chosen.{k}": v for k, v in sorted(chosen.items())})
    m["steering.optimism"] = (predicted - realised) / checked if checked else None
    for source, (n, ok, pred, real) in sorted(by_source.items()):
        m[f"steering.agreement_rate.{source}"] = ok / n if n else None
        m[f"steering.optimism.{source}"] = (pred - real) / n if n else None
    return m, {
        "chosen": dict(sorted(chosen.items())),
        "decisions": decisions,
        "checked": checked,
        "agreed": agreed,
        "predicted_gain": predicted,
        "realised_gain": realised,
        "by_source": {k: list(v) for k, v in sorted(by_source.items())},
    }


def steering_table(details: dict[str, Any]) -> tuple[str, list[str], list[list[str]]] | None:
    """The report's table: per arm and candidate source, how often it was chosen and whether the
    progress the world model predicted for it was realised."""
    arms = {a: d for a, d in (details or {}).items() if d}
    if not arms:
        return None

    def realised(n: float, ok: float, pred: float, real: float) -> list[str]:
        if not n:
            return ["n/a", "n/a"]
        return [f"{int(ok)}/{int(n)} ({ok / n:.0%})", f"{pred / n:+.3f} / {real / n:+.3f}"]

    rows = []
    for arm, d in arms.items():
        n = d["decisions"] or 1
        rows.append(
            [
                arm,
                "all",
                f"{d['decisions']}",
                *realised(d["checked"], d["agreed"], d["predicted_gain"], d["realised_gain"]),
            ]
        )
        by = d.get("by_source") or {}
        for source in sorted(d["chosen"], key=lambda s: (s != "policy", s)):
            row = by.get(source, [0, 0, 0.0, 0.0])
            rows.append(
                [arm, source, f"{d['chosen'][source]} ({d['chosen'][source] / n:.0%})", *realised(*row)]
            )
    return (
        "Steering (seed 002): the candidate source each decision chose, and whether the world model's "
        "predicted progress for the chosen chunk was realised (the value model on the real observation "
        "at the next request)",
        ["arm", "source", "chosen", "progress sign realised", "predicted / realised progress per decision"],
        rows,
    )


def steered_policy(policy: Any) -> SteeredPolicy | None:
    """The steered policy inside a loaded checkpoint (None: not steered, or wrapped by a test)."""
    inner = getattr(policy, "policy", None)
    return inner if isinstance(inner, SteeredPolicy) else None


@torch.no_grad()
def evaluate_parts(
    steered: SteeredPolicy, release: ReleaseManifest, release_path: Path, seed: int = 0
) -> tuple[Metrics, dict[str, Any]]:
    """The world model's prediction error per horizon step and the value model's ranking accuracy on
    the test split (seed 002 §IV-B in this setting), against their naive peers: predicting no change
    (the copy of o_t), and ranking at chance (0.5)."""
    world, value = steered.world, steered.value
    lay = world.layout
    episodes = release.split_episodes("test")
    if not episodes:
        return {}, {"note": "the release has no test split"}
    cols = [
        *lay.observation_keys,
        lay.action_key,
        *([PHASE_COLUMN] if PHASE_COLUMN in release.schema_ else []),
    ]
    data = read_frames(release_path, cols, episodes)
    obs = world.observation_columns(data.columns)  # (N, D)
    act = world.actions(data.columns[lay.action_key])  # (N, A)
    T = world.cfg.horizon
    index, _ = chunk_indices(data.starts, data.lengths, T)
    future, fpad = chunk_indices(data.starts, data.lengths, T, first=1)
    valid = ~fpad  # (N, T)
    pred = torch.cat(
        [world.imagine(obs[i : i + 4096], act[index[i : i + 4096]]) for i in range(0, len(obs), 4096)]
    )
    target = obs[future]  # (N, T, D)
    err = (pred - target).pow(2).mean(-1).numpy()  # (N, T)
    copy = (obs[:, None] - target).pow(2).mean(-1).numpy()
    per_step = [float(err[valid[:, j], j].mean()) if valid[:, j].any() else None for j in range(T)]
    copy_step = [float(copy[valid[:, j], j].mean()) if valid[:, j].any() else None for j in range(T)]
    progress = progress_targets(data, value.cfg.n_phases)
    v = value.score(value.observation_columns(data.columns)).numpy()  # (N,)
    rng = np.random.default_rng(seed)
    right = total = 0
    for _ in range(RANKING_PAIRS * 4):
        e = int(rng.integers(len(data.starts)))
        s, n = int(data.starts[e]), int(data.lengths[e])
        i, j = (s + rng.integers(n, size=2)).tolist()
        if abs(progress[i] - progress[j]) < MIN_PROGRESS_GAP:
            continue
        right += int(np.sign(v[i] - v[j]) == np.sign(progress[i] - progress[j]))
        total += 1
        if total == RANKING_PAIRS:
            break
    # At the resolution steering works at: frame t against t + d, d in 1..T (the later is further on).
    near_right = near_total = 0
    for _ in range(RANKING_PAIRS):
        e = int(rng.integers(len(data.starts)))
        s0, n = int(data.starts[e]), int(data.lengths[e])
        if n < 2:
            continue
        d = int(rng.integers(1, min(T, n - 1) + 1))
        i = s0 + int(rng.integers(n - d))
        near_right += int(v[i + d] > v[i])
        near_total += 1
    m: Metrics = {f"steering.world_model_mse.h{j + 1}": e for j, e in enumerate(per_step)}
    m.update({f"steering.copy_mse.h{j + 1}": e for j, e in enumerate(copy_step)})
    m["steering.value_ranking_accuracy"] = right / total if total else None
    m["steering.value_ranking_pairs"] = total
    m["steering.value_ranking_accuracy.within_horizon"] = near_right / near_total if near_total else None
    return m, {
        "world_model_mse": per_step,
        "copy_mse": copy_step,
        "horizon": T,
        "value_target": value.cfg.target,
        "ranking": {"pairs": total, "right": right, "min_progress_gap": MIN_PROGRESS_GAP},
        "ranking_within_horizon": {"pairs": near_total, "right": near_right},
        "test_frames": len(data),
        "units": "mean squared error per observation dimension, train-normalised",
    }


def parts_table(details: dict[str, Any]) -> tuple[str, list[str], list[list[str]]] | None:
    """The offline report's table of the world model's error per horizon step (None: not steered)."""
    wm = details.get("world_model_mse")
    if not wm:
        return None
    r = details.get("ranking") or {}
    near = details.get("ranking_within_horizon") or {}
    acc = f"{r['right'] / r['pairs']:.1%} of {r['pairs']}" if r.get("pairs") else "n/a"
    acc_near = f"{near['right'] / near['pairs']:.1%} of {near['pairs']}" if near.get("pairs") else "n/a"
    title = (
        f"Steering parts on the test split ({details.get('test_frames')} frames): world-model error per "
        f"imagined step against predicting no change; value model ({details.get('value_target')}) ranks "
        f"{acc} held-out frame pairs (progress apart by >= {r.get('min_progress_gap')}) and {acc_near} "
        f"pairs 1..{details.get('horizon')} steps apart in the right order (chance 50%)"
    )
    rows = [
        [str(j + 1), "n/a" if e is None else f"{e:.4f}", "n/a" if c is None else f"{c:.4f}"]
        for j, (e, c) in enumerate(zip(wm, details.get("copy_mse") or [None] * len(wm), strict=True))
    ]
    return title, ["step", "world model MSE", "no-change MSE"], rows
