"""Steerability, seed 001's headline: does a conditioned rung's rollout follow its instruction?

The simulation gate runs, for a conditioned candidate (an intent rung), ``steer_episodes``
rollouts per label the rung learned, each label on the same held-out seeds, and asks a style
classifier which label each rollout looks like. A rollout *followed* its instruction when the
classifier names the instructed label. A rung that succeeds while its rollouts all look alike
whatever it is told is reported as ignoring its instruction, not as steerable.

The classifier is the evaluator's, not the learner's: nearest centroid, in train-standardised
units, over a per-episode summary of the *actions* (their mean, mean magnitude and spread per
dimension, the integrated command at eight evenly spaced points, and the log length), fitted on
every train episode that carries the label group (the learner saw only its fraction). Its own
accuracy on the held-out (val and test) demonstrations is reported beside it: a followed rate
means only as much as the classifier can tell the styles apart on demonstrations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.errors import ConfigError
from ilgate.policies.base import Instruction, InstructionKind
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.release.frames import read_frames
from ilgate.release.manifest import ReleaseManifest
from ilgate.statistics import wilson

PATH_POINTS = 8  # evenly spaced samples of the integrated command in the summary


def trajectory_features(actions: np.ndarray) -> np.ndarray:
    """(T, A) actions of one episode -> (F,) its style summary (F = 3A + 8A + 1)."""
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or len(a) == 0:
        raise ConfigError(f"a trajectory's actions must be a non-empty (T, A) array, got shape {a.shape}")
    path = np.cumsum(a, axis=0)  # (T, A): where the commands integrate to
    rows = np.round(np.linspace(0, len(a) - 1, PATH_POINTS)).astype(np.int64)
    return np.concatenate([a.mean(0), np.abs(a).mean(0), a.std(0), path[rows].ravel(), [np.log(len(a))]])


@dataclass(frozen=True)
class StyleClassifier:
    """Nearest centroid in standardised feature space."""

    labels: tuple[str, ...]
    mean: np.ndarray  # (F,)
    scale: np.ndarray  # (F,)
    centroids: np.ndarray  # (L, F), standardised

    @classmethod
    def fit(cls, features: np.ndarray, labels: Sequence[str]) -> StyleClassifier:
        x = np.asarray(features, dtype=np.float64)  # (N, F)
        names = tuple(sorted(set(labels)))
        if len(names) < 2:
            raise ConfigError(f"a style classifier needs episodes of two labels at least, got {list(names)}")
        mean, scale = x.mean(0), x.std(0)
        scale = np.where(scale > 1e-9, scale, 1.0)  # a constant feature tells nothing apart
        z = (x - mean) / scale
        y = np.asarray(labels)
        return cls(names, mean, scale, np.stack([z[y == n].mean(0) for n in names]))

    def predict(self, features: np.ndarray) -> list[str]:
        z = (np.atleast_2d(np.asarray(features, dtype=np.float64)) - self.mean) / self.scale  # (N, F)
        d = ((z[:, None, :] - self.centroids[None]) ** 2).sum(-1)  # (N, L)
        return [self.labels[i] for i in d.argmin(1)]


@dataclass(frozen=True)
class FittedStyles:
    classifier: StyleClassifier
    group: str
    train_episodes: int
    held_out: dict[str, Any]  # accuracy on the val and test demonstrations, overall and per label


def fit_styles(release: ReleaseManifest, root: Path, action_key: str, group: str) -> FittedStyles:
    """The style classifier over the release's train episodes labelled by ``group``, and its
    accuracy on the held-out (val + test) demonstrations."""
    label = {ep.episode_index: ep.groups.get(group) for ep in release.episodes}
    train = [e for e in release.split_episodes("train") if label.get(e)]
    held = [e for s in ("val", "test") for e in release.split_episodes(s) if label.get(e)]
    data = read_frames(root, [action_key], train + held)

    def feats(eps: list[int]) -> np.ndarray:
        return np.stack([trajectory_features(data.episode(e)[action_key]) for e in eps])

    clf = StyleClassifier.fit(feats(train), [label[e] for e in train])  # type: ignore[misc]
    out: dict[str, Any] = {"episodes": len(held), "accuracy": None, "per_label": {}}
    if held:
        guess = clf.predict(feats(held))
        truth = [label[e] for e in held]
        out["accuracy"] = float(np.mean([g == t for g, t in zip(guess, truth, strict=True)]))
        for name in clf.labels:
            mine = [g == t for g, t in zip(guess, truth, strict=True) if t == name]
            out["per_label"][name] = {"n": len(mine), "accuracy": float(np.mean(mine)) if mine else None}
    return FittedStyles(clf, group, len(train), out)


def label_instruction(label: str) -> Instruction:
    return Instruction(InstructionKind.LABEL, label=label, source=f"label {label!r}")


def steerability(policy: LoadedPolicy, styles: FittedStyles, seeds: Sequence[int],
                 roll: Callable[[list[tuple[str, int, int]]], list[dict[str, Any]]]) -> tuple[dict, dict]:
    """Metrics and details of ``policy`` told each of its labels on ``seeds``.

    ``roll(jobs)``: each (label, i, seed) job's rollout as ``{"success": bool, "features": [...]}``
    (the caller owns the simulator and the workers)."""
    labels = [n for n in policy.labels() if n in styles.classifier.labels]
    if len(labels) < 2:
        note = (f"the checkpoint learned {len(policy.labels())} label(s) the classifier knows "
                f"({', '.join(labels) or 'none'}): steering needs two to tell apart")
        return {"steerability.labels": len(labels)}, {"note": note}
    jobs = [(n, i, s) for n in labels for i, s in enumerate(seeds)]
    rows = roll(jobs)
    per: dict[str, dict[str, Any]] = {}
    for name in labels:
        mine = [r for (n, _, _), r in zip(jobs, rows, strict=True) if n == name]
        said = styles.classifier.predict(np.array([r["features"] for r in mine]))
        followed = sum(s == name for s in said)
        per[name] = {"n": len(mine), "followed": followed, "followed_rate": followed / len(mine),
                     "followed_ci": list(wilson(followed, len(mine))),
                     "successes": sum(bool(r["success"]) for r in mine),
                     "classified_as": {n: said.count(n) for n in styles.classifier.labels}}
    n_all = sum(p["n"] for p in per.values())
    f_all = sum(p["followed"] for p in per.values())
    lo, hi = wilson(f_all, n_all)
    chance = 1.0 / len(styles.classifier.labels)
    rate = f_all / n_all
    if lo > chance:
        verdict = "follows its instructions (the followed rate's 95% interval lies above chance)"
    elif rate <= chance:
        verdict = "ignores its instructions (followed no more often than chance)"
    else:
        verdict = "not shown to follow its instructions (the followed rate's 95% interval includes chance)"
    metrics: dict[str, Any] = {"steerability.labels": len(labels), "steerability.followed_rate": rate,
                               "steerability.followed_ci_low": lo, "steerability.chance": chance,
                               "steerability.classifier_accuracy": styles.held_out["accuracy"]}
    for name, p in per.items():
        metrics[f"steerability.followed_rate.{name}"] = p["followed_rate"]
        metrics[f"steerability.success_rate.{name}"] = p["successes"] / p["n"]
    details = {"group": styles.group, "episodes_per_label": len(seeds), "per_label": per,
               "followed_ci": [lo, hi], "verdict": verdict, "classifier": {
                   "kind": "nearest centroid over action summaries", "train_episodes": styles.train_episodes,
                   "held_out": styles.held_out}}
    return metrics, details


def table(details: dict[str, Any]) -> tuple[str, list[str], list[list[str]]] | None:
    """The report's steerability table (None: nothing was measured)."""
    per = details.get("per_label")
    if not per:
        return None
    acc = (details.get("classifier") or {}).get("held_out", {}).get("accuracy")
    title = (f"Steerability: told each {details.get('group')} label, which one the rollout looks like "
             f"(classifier accuracy on held-out demonstrations {'n/a' if acc is None else f'{acc:.0%}'}); "
             f"{details.get('verdict', '')}")
    names = sorted(per)
    rows = [[n, f"{per[n]['followed']}/{per[n]['n']} ({per[n]['followed_rate']:.0%})",
             f"{per[n]['successes']}/{per[n]['n']}",
             ", ".join(f"{k} {v}" for k, v in per[n]["classified_as"].items())] for n in names]
    return title, ["instruction", "followed", "succeeded", "classified as"], rows
