"""``ilgate adopt``: a checkpoint trained elsewhere (`lerobot-train`) becomes an ilgate checkpoint.

The folder is copied into the store *unmodified* (each file hashed as it was), checked
(`lerobot_folder.inspect_folder`) on the copy — what is stored is what was checked — and loaded
once from it, so a folder that cannot run is refused before it has an id. The manifest (format
/4) records which release and processor it is to be judged against and where it came from:
train_config.json's policy type, dataset, episodes, steps and seed, and two findings that decide
whether its test split is still unseen:

- **whose statistics it normalises with**, per feature, read from its own processor state as
  lerobot applies it: the processor's train-split statistics, the release's all-episode
  ``meta/stats.json`` (lerobot-train on the whole release: the test split leaked into the
  normaliser), or neither;
- **which release episodes the training read**: from the dataset root train_config names (an
  ``ilgate export train-split`` folder's lineage, or the release tree itself with its episode
  list), else unknown, said as unknown.

The same two findings are what the offline gate re-derives from the loaded checkpoint at every
gate run (`provenance_problems`); a checkpoint that saw test-split statistics or episodes fails
it as an integrity problem whose message names the cause and the remedy.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

import ilgate
from ilgate.errors import IntegrityError
from ilgate.fsio import loads_json
from ilgate.policies.base import STATS_RTOL, layout_for
from ilgate.policies.checkpoint import (
    ADOPTED_FORMAT,
    CheckpointManifest,
    Curve,
    Curves,
    EpisodesSeen,
    FeatureNormalisation,
    Features,
    Origin,
    publish_checkpoint,
)
from ilgate.policies.lerobot_folder import (
    MODE_STATS,
    FolderFacts,
    Normaliser,
    check_consumes,
    inspect_folder,
    lerobot_normalisers,
    load_lerobot_folder,
    pipelines_of,
)
from ilgate.processor import ProcessorManifest, load_processor
from ilgate.provenance import code_commit, code_digest, dependencies
from ilgate.release.export import LINEAGE_FILE
from ilgate.release.freeze import load_release
from ilgate.release.manifest import ReleaseManifest
from ilgate.workspace import Workspace

STATS_FILE = "meta/stats.json"
# lerobot-train keeps its loss curves (in its logs, W&B); the manifest says it has none.
NO_CURVES = Curves(train=Curve(step=[], values={}), val=Curve(step=[], values={}))
REMEDY = ("retrain on the train split alone: `ilgate export train-split {release} --out DIR`, then "
          "`lerobot-train --dataset.root=DIR ...`, and adopt that checkpoint")


# ---- provenance -----------------------------------------------------------------------------------
def all_episode_stats(ws: Workspace, release_id: str) -> dict[str, dict[str, np.ndarray]]:
    """The release's own ``meta/stats.json`` (lerobot's, over every episode), {} when it has none."""
    path = ws.release_dir(release_id) / STATS_FILE
    try:
        doc = loads_json(path.read_bytes())
    except (OSError, ValueError):
        return {}
    out: dict[str, dict[str, np.ndarray]] = {}
    for key, stats in (doc.items() if isinstance(doc, dict) else ()):
        if isinstance(stats, dict):
            try:
                out[key] = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in stats.items()}
            except (TypeError, ValueError):
                continue
    return out


def _close(got: dict[str, np.ndarray], want: dict[str, np.ndarray], names: tuple[str, ...]) -> float | None:
    """Largest |got - want| over ``names`` relative to the feature's scale; None when a name is missing."""
    worst = 0.0
    for name in names:
        g, w = got.get(name), want.get(name)
        if g is None or w is None or g.shape != w.shape:
            return None
        scale = max(float(np.max(np.abs(w), initial=0.0)), 1.0)
        worst = max(worst, float(np.max(np.abs(g - w), initial=0.0)) / scale)
    return worst


def normalisation_findings(normalisers: dict[str, Normaliser], proc: ProcessorManifest,
                           all_episodes: dict[str, dict[str, np.ndarray]], keys: list[str]
                           ) -> list[FeatureNormalisation]:
    """For each of ``keys``: the mode the checkpoint applies and whose statistics it applies."""
    floor = float(proc.range_floor)
    out = []
    for key in keys:
        norm = normalisers.get(key)
        if norm is None or norm.mode == "IDENTITY":
            out.append(FeatureNormalisation(feature=key, mode="IDENTITY", statistics="none",
                                            max_difference=None))
            continue
        names = MODE_STATS.get(norm.mode, ())
        got = dict(norm.stats)
        if "std" in got:  # ilgate floors its std; a lerobot std below the floor is the same finding
            got["std"] = np.maximum(got["std"], floor)
        train = proc.stats.get(key)
        want = {k: np.asarray(v, dtype=np.float64) for k, v in train.model_dump().items()
                if isinstance(v, list)} if train is not None else {}
        d_train = _close(got, want, names)
        d_all = _close(norm.stats, all_episodes.get(key, {}), names)
        if d_train is not None and d_train <= STATS_RTOL:
            whose = "train_split"
        elif d_all is not None and d_all <= STATS_RTOL:
            whose = "all_episodes"
        else:
            whose = "other"
        out.append(FeatureNormalisation(feature=key, mode=norm.mode, statistics=whose,
                                        max_difference=d_train))
    return out


def episodes_seen(ws: Workspace, release: ReleaseManifest,
                  train_config: dict[str, Any] | None) -> EpisodesSeen:
    """Which release episodes an outside training read, from the dataset root its train_config names."""
    if train_config is None:
        return EpisodesSeen(known=False, how="the folder has no train_config.json", episodes=None,
                            by_split=None)
    dataset = train_config.get("dataset") if isinstance(train_config.get("dataset"), dict) else {}
    root, listed = dataset.get("root"), dataset.get("episodes")
    if listed is not None and not (isinstance(listed, list) and all(isinstance(e, int) for e in listed)):
        return EpisodesSeen(known=False, how="train_config's dataset.episodes is not a list of episode "
                            "indices", episodes=None, by_split=None)
    if not isinstance(root, str) or not root:
        return EpisodesSeen(known=False, how="train_config names no local dataset root (a hub dataset: "
                            f"{str(dataset.get('repo_id'))[:80]})", episodes=None, by_split=None)
    here = Path(root)
    release_dir = ws.release_dir(release.release_id)
    every = sorted(e.episode_index for e in release.episodes)
    if here.is_dir() and os.path.realpath(here) == os.path.realpath(release_dir):
        seen = every if listed is None else sorted(set(listed) & set(every))
        how = f"dataset root {root} is the release's own tree" + (
            "" if listed is None else ", its listed episodes")
        return _by_split(release, seen, how)
    try:
        lineage = loads_json((here / LINEAGE_FILE).read_bytes())
    except (OSError, ValueError):
        return EpisodesSeen(known=False, how=f"dataset root {root} is not the release's tree nor an ilgate "
                            "export of it here", episodes=None, by_split=None)
    mapping = lineage.get("episodes") if isinstance(lineage, dict) else None
    if (not isinstance(mapping, dict) or lineage.get("release_id") != release.release_id
            or not all(isinstance(v, int) for v in mapping.values())):
        return EpisodesSeen(known=False, how=f"dataset root {root} is an export of another release",
                            episodes=None, by_split=None)
    exported = {int(k): v for k, v in mapping.items() if str(k).isdigit()}
    picked = exported.values() if listed is None else [exported[e] for e in listed if e in exported]
    return _by_split(release, sorted(set(picked)), f"dataset root {root}: its ilgate lineage "
                     f"(an export of the {lineage.get('split')} split)")


def _by_split(release: ReleaseManifest, seen: list[int], how: str) -> EpisodesSeen:
    split_of = {e: name for name in ("train", "val", "test") for e in release.split_episodes(name)}
    counts: dict[str, int] = {}
    for e in seen:
        counts[split_of.get(e, "unsplit")] = counts.get(split_of.get(e, "unsplit"), 0) + 1
    return EpisodesSeen(known=True, how=how, episodes=seen, by_split=counts)


def provenance_problems(checkpoint_id: str, release_id: str, findings: list[FeatureNormalisation],
                        seen: EpisodesSeen) -> list[str]:
    """Integrity problems of an outside training: test-split statistics or episodes, with the remedy."""
    remedy = REMEDY.format(release=release_id)
    out = []
    leaked = [f.feature for f in findings if f.statistics == "all_episodes"]
    if leaked:
        out.append(f"checkpoint {checkpoint_id} was trained with test-split statistics: it normalises "
                   f"{', '.join(leaked)} with release {release_id}'s all-episode meta/stats.json; "
                   f"{remedy}")
    other = [f"{f.feature} (max difference {f.max_difference:.3g})" if f.max_difference is not None
             else f.feature for f in findings if f.statistics == "other"]
    if other:
        out.append(f"checkpoint {checkpoint_id} normalises {', '.join(other)} with statistics that are "
                   "neither "
                   f"release {release_id}'s train split's nor its all-episode ones; {remedy}")
    test = (seen.by_split or {}).get("test", 0) + (seen.by_split or {}).get("val", 0)
    if seen.known and test:
        out.append(f"checkpoint {checkpoint_id} was trained on {test} of release {release_id}'s held-out "
                   f"(val/test) episodes ({seen.how}); {remedy}")
    return out


# ---- adoption -------------------------------------------------------------------------------------
def _int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _origin(facts: FolderFacts, findings: list[FeatureNormalisation], seen: EpisodesSeen) -> Origin:
    import lerobot

    tc = facts.train_config or {}
    dataset = tc.get("dataset") if isinstance(tc.get("dataset"), dict) else {}
    episodes = dataset.get("episodes")
    return Origin(
        policy_type=facts.policy_type, lerobot_version=None,
        loaded_with_lerobot=str(getattr(lerobot, "__version__", "unknown")),
        train_config=facts.train_config is not None,
        dataset_repo_id=str(dataset["repo_id"]) if isinstance(dataset.get("repo_id"), str) else None,
        dataset_root=str(dataset["root"]) if isinstance(dataset.get("root"), str) else None,
        dataset_episodes=list(episodes) if isinstance(episodes, list) and all(
            isinstance(e, int) for e in episodes) else None,
        steps=_int(tc.get("steps")), seed=_int(tc.get("seed")), batch_size=_int(tc.get("batch_size")),
        normalisation=findings, episodes_seen=seen,
    )


def _timing(facts: FolderFacts) -> dict[str, Any]:
    """The timing contract from lerobot's own config: ACT executes n_action_steps of its chunk_size;
    Diffusion denoises ``horizon`` actions from its oldest observation, the K = horizon - n_obs_steps
    + 1 from the newest on are the chunk (the diffusion rung's K), n_action_steps of them executed."""
    cfg = facts.config
    n_obs = _int(cfg.get("n_obs_steps")) or 1
    h_e = _int(cfg.get("n_action_steps"))
    horizon = _int(cfg.get("horizon"))
    k = (_int(cfg.get("chunk_size")) if facts.policy_type == "act"
         else horizon - n_obs + 1 if horizon is not None else None)
    coeff = cfg.get("temporal_ensemble_coeff") if facts.policy_type == "act" else None
    if h_e is None or k is None or h_e < 1 or k < h_e:
        raise IntegrityError(f"config.json's chunk_size / n_action_steps ({k}, {h_e}) are not a timing "
                             "contract (K >= H_e >= 1)")
    if coeff is not None and not isinstance(coeff, int | float):
        raise IntegrityError(f"config.json's temporal_ensemble_coeff is not a number: {str(coeff)[:40]}")
    return {"n_obs_steps": n_obs, "chunk_size": k, "n_action_steps": h_e,
            "aggregation": "temporal_ensemble" if coeff is not None else "none",
            "aggregation_weight": float(coeff) if coeff is not None else None}


def _copy(source: Path, staging: Path, what: str) -> None:
    """The folder's files, byte for byte, into the store's scratch (never following a link)."""
    staging.mkdir(parents=True)
    for p in sorted(Path(source).iterdir()):
        if p.is_symlink() or not p.is_file():
            raise IntegrityError(f"{what}: {p.name} is a symbolic link or not a file")
        shutil.copyfile(p, staging / p.name, follow_symlinks=False)


def adopt(ws: Workspace, source: Path, release_id: str, processor_id: str, stage: str | None = None
          ) -> CheckpointManifest:
    """Adopt the lerobot ``pretrained_model`` folder ``source``: the new checkpoint's manifest."""
    release, _root = load_release(ws, release_id)
    proc = load_processor(ws, processor_id)
    if proc.release_id != release.release_id:
        raise IntegrityError(f"processor {proc.processor_id} was frozen on release {proc.release_id}, "
                             f"not {release.release_id}")
    layout = layout_for(release, proc)
    what = f"folder {source}"
    inspect_folder(Path(source), what)  # a clear refusal before anything is copied
    staging = ws.scratch() / f"adopt-staging-{uuid.uuid4().hex}"
    try:
        _copy(Path(source), staging, what)
        facts = inspect_folder(staging, what)  # what is stored is what was checked
        check_consumes(facts, layout, what, proc.processor_id)
        timing = _timing(facts)
        policy = load_lerobot_folder(staging, facts.policy_type, layout, what=what)
        keys = [*layout.observation_keys, layout.action_key]
        findings = normalisation_findings(lerobot_normalisers(pipelines_of(policy)), proc,
                                          all_episode_stats(ws, release.release_id), keys)
        seen = episodes_seen(ws, release, facts.train_config)
        commit, dirty = code_commit()
        deps, versions = dependencies()
        name = stage or f"lerobot_{facts.policy_type}"
        fields = {
            "format": ADOPTED_FORMAT, "release_id": release.release_id, "processor_id": proc.processor_id,
            "stage": name, "family": f"lerobot.{facts.policy_type}.adopted",
            "policy_config": facts.config, "train_config": facts.train_config or {},
            "seed": _int((facts.train_config or {}).get("seed")) or 0,
            "steps": _int((facts.train_config or {}).get("steps")) or 0,
            **timing,
            "controller_rate_hz": float(layout.fps), "request_rate_hz": layout.fps / timing["n_action_steps"],
            "features": Features.of(layout), "code_commit": commit, "code_dirty": dirty,
            "code_digest": code_digest(), "dependencies_digest": deps, "key_versions": versions,
            "curves": NO_CURVES,
            "evaluator_version": ilgate.EVALUATOR_VERSION,
            "device": str(facts.config.get("device") or "unknown"),
            "limitations": [
                "trained outside ilgate (lerobot-train): its loss curves are not in the manifest, and seed "
                "and "                "steps are train_config.json's (0 when it does not say)",
                f"episodes seen: {seen.how}",
            ],
            "measurements": None,
            "origin": _origin(facts, findings, seen),
            "adopted_from": str(Path(source).absolute()),
        }
        return publish_checkpoint(ws, staging, fields)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
