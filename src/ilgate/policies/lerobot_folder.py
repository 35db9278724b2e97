"""A folder lerobot wrote (`lerobot-train`'s ``pretrained_model``), checked before lerobot reads it.

``ilgate adopt`` takes such a folder unmodified. It is hostile input like any checkpoint folder,
and more so: nobody ilgate trusts wrote it. So, before any lerobot loader sees it:

- only lerobot's own file names (config.json, model.safetensors, train_config.json, the two
  processor JSON files and their state files, README.md); no links, no sub-folders;
- ``config.json``'s type on an allow-list of policies that run from the folder alone (ACT,
  Diffusion); the types that need weights from a hub (a VLM backbone) are refused saying so;
- inputs that are state vectors only (cameras arrive with issue 23), no PEFT adapters;
- every processor step one of lerobot's five standard steps (``safe_load.check_processor_files``);
- every safetensors header telling the truth about dtypes, shapes and byte ranges.

What lerobot's config names but the folder already holds is not fetched: ACT's config names
``ResNet18_Weights.IMAGENET1K_V1`` by default even with no camera; with no image input lerobot
builds no backbone, and ilgate parses the config with that field cleared in memory (the file
stays as it was hashed), so no code path can reach torchvision's download.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.errors import ConfigError, IntegrityError
from ilgate.fsio import loads_json
from ilgate.policies.act_family import ActInference
from ilgate.policies.base import FeatureLayout, InferencePolicy
from ilgate.policies.diffusion import DiffusionInference
from ilgate.policies.lerobot_common import load_checked
from ilgate.policies.safe_load import (
    PROCESSOR_FILES,
    check_policy_config,
    check_processor_files,
    check_safetensors,
    loading,
)

# type -> (module, policy class): the lerobot policies whose
# folder holds everything they run with.
ADOPTABLE: dict[str, tuple[str, str]] = {
    "act": ("lerobot.policies.act.modeling_act", "ACTPolicy"),
    "diffusion": ("lerobot.policies.diffusion.modeling_diffusion", "DiffusionPolicy"),
}
# lerobot policies built on a pretrained model from a hub (a VLM, a text or video encoder): their
# folder does not hold everything they run with, and ilgate never downloads at load.
HUB_TYPES = frozenset({"pi0", "pi05", "pi0_fast", "smolvla", "groot", "xvla", "eo1", "evo1", "molmoact2",
                       "wall_x", "vla_jepa", "lingbot_va", "fastwam", "multi_task_dit"})
REQUIRED_FILES = ("config.json", "model.safetensors", *PROCESSOR_FILES)
OPTIONAL_FILES = ("train_config.json", "README.md")
INPUT_TYPES = frozenset({"STATE", "ENV"})


@dataclass(frozen=True)
class FolderFacts:
    """What a checked folder says about itself (nothing here has been executed)."""

    policy_type: str
    config: dict[str, Any]
    train_config: dict[str, Any] | None
    inputs: dict[str, tuple[int, ...]]  # lerobot feature name -> shape
    action: tuple[str, tuple[int, ...]]  # the output feature and its shape


def inspect_folder(folder: Path, what: str) -> FolderFacts:
    """Check a lerobot ``pretrained_model`` folder; IntegrityError naming the first thing refused."""
    folder = Path(folder)
    if not folder.is_dir():
        raise IntegrityError(f"{what}: {folder} is not a folder")
    entries = sorted(folder.iterdir())
    for p in entries:
        if p.is_symlink():
            raise IntegrityError(f"{what}: {p.name} is a symbolic link (a loader could read any file)")
        if not p.is_file():
            raise IntegrityError(f"{what}: {p.name} is not a file (model folders have no sub-folders)")
    names = {p.name for p in entries}
    missing = [n for n in REQUIRED_FILES if n not in names]
    if missing:
        raise IntegrityError(f"{what}: {folder} is not a lerobot model folder ({', '.join(missing)} missing; "
                             "give the pretrained_model folder lerobot-train writes)")
    _check_type(folder, what)
    cfg = check_policy_config(folder, what, frozenset(ADOPTABLE))
    check_processor_files(folder, what)  # names its state files; each must be present and listed
    states = _state_files(folder, what)
    unknown = sorted(names - set(REQUIRED_FILES) - set(OPTIONAL_FILES) - states)
    if unknown:
        raise IntegrityError(f"{what}: {unknown[0]} is not a file lerobot's model folders hold "
                             "(ilgate copies nothing it cannot account for)")
    for name in ("model.safetensors", *sorted(states)):
        check_safetensors(folder / name, what)
    inputs, action = _features(cfg, what)
    if cfg.get("use_peft") or cfg.get("peft_config"):
        raise IntegrityError(f"{what}: config.json asks for PEFT adapters, which ilgate does not load")
    train_cfg = None
    if "train_config.json" in names:
        try:
            train_cfg = loads_json((folder / "train_config.json").read_bytes())
        except (OSError, json.JSONDecodeError):
            raise IntegrityError(f"{what}: train_config.json is not valid JSON") from None
        if not isinstance(train_cfg, dict):
            raise IntegrityError(f"{what}: train_config.json is not an object")
    return FolderFacts(str(cfg["type"]), cfg, train_cfg, inputs, action)


def _check_type(folder: Path, what: str) -> None:
    """A hub-backed policy type gets its own reason (check_policy_config names the rest)."""
    try:
        kind = loads_json((folder / "config.json").read_bytes()).get("type")
    except (OSError, ValueError, AttributeError):
        return  # check_policy_config gives the message
    if isinstance(kind, str) and kind in HUB_TYPES:
        raise IntegrityError(f"{what}: config.json names policy type {kind!r}, which runs on a pretrained "
                             "model from a hub that its folder does not hold; ilgate never downloads at load "
                             f"(adoptable: {', '.join(ADOPTABLE)})")


def _state_files(folder: Path, what: str) -> set[str]:
    out = set()
    for name in PROCESSOR_FILES:
        doc = json.loads((folder / name).read_bytes())  # checked by check_processor_files
        for step in doc["steps"]:
            state = step.get("state_file")
            if state is not None:
                if not (folder / state).is_file():
                    raise IntegrityError(f"{what}: {name} names state file {state}, which is missing")
                out.add(state)
    return out


Shape = tuple[int, ...]


def _features(cfg: dict[str, Any], what: str) -> tuple[dict[str, Shape], tuple[str, Shape]]:
    def shaped(features: Any, key: str) -> dict[str, tuple[str, tuple[int, ...]]]:
        if not isinstance(features, dict) or not features:
            raise IntegrityError(f"{what}: config.json has no {key}")
        out = {}
        for name, f in features.items():
            shape = f.get("shape") if isinstance(f, dict) else None
            if not isinstance(shape, list) or not all(isinstance(d, int) and d > 0 for d in shape):
                raise IntegrityError(f"{what}: config.json {key} {str(name)[:80]!r} has no valid shape")
            out[str(name)] = (str(f.get("type")), tuple(shape))
        return out

    inputs = shaped(cfg.get("input_features"), "input_features")
    visual = [n for n, (t, _) in inputs.items() if t == "VISUAL"]
    if visual:
        raise IntegrityError(f"{what}: config.json takes camera inputs ({', '.join(visual)}); ilgate has no "
                             "camera observation contract yet, so it cannot feed or judge them")
    odd = [f"{n} ({t})" for n, (t, _) in inputs.items() if t not in INPUT_TYPES]
    if odd:
        raise IntegrityError(f"{what}: config.json input_features must be STATE/ENV features, got {odd[0]}")
    outputs = shaped(cfg.get("output_features"), "output_features")
    if len(outputs) != 1 or next(iter(outputs.values()))[0] != "ACTION":
        raise IntegrityError(f"{what}: config.json output_features must be one ACTION feature, got "
                             f"{sorted(outputs)}")
    (name, (_, shape)), = outputs.items()
    return {n: s for n, (_, s) in inputs.items()}, (name, shape)


def check_consumes(facts: FolderFacts, layout: FeatureLayout, what: str, processor_id: str) -> None:
    """The checkpoint reads exactly the processor's observation features and writes its action, with
    the release's shapes (names and shapes compared, not assumed)."""
    want = {k: (layout.dims[k],) for k in layout.observation_keys}
    if set(facts.inputs) != set(want):
        raise ConfigError(f"{what} reads {sorted(facts.inputs)}, processor {processor_id} feeds "
                          f"{sorted(want)}: freeze a processor with the checkpoint's inputs")
    for key, shape in sorted(facts.inputs.items()):
        if shape != want[key]:
            raise ConfigError(f"{what} reads {key} of shape {shape}, the release's is {want[key]}")
    name, shape = facts.action
    if name != layout.action_key or shape != (layout.action_dim,):
        raise ConfigError(f"{what} writes {name} of shape {shape}, the processor's action is "
                          f"{layout.action_key} of shape ({layout.action_dim},)")


def load_lerobot_folder(folder: Path, policy_type: str, layout: FeatureLayout, *, what: str,
                        device: str = "cpu") -> InferencePolicy:
    """The policy in a checked lerobot folder, behind ilgate's inference interface."""
    facts = inspect_folder(folder, what)
    if facts.policy_type != policy_type:
        raise IntegrityError(f"{what}: config.json is a {facts.policy_type!r} policy, its manifest says "
                             f"{policy_type!r}")
    module, name = ADOPTABLE[policy_type]
    with loading(what, "lerobot's policy class"):
        policy_cls = getattr(importlib.import_module(module), name)
    # Nothing to fetch: no image input means no backbone is built; the field is cleared in memory
    # so that no code path can reach for it.
    raw = {**facts.config, "pretrained_backbone_weights": None} if "pretrained_backbone_weights" in \
        facts.config else facts.config
    policy, pre, post = load_checked(folder, policy_cls, raw, what, device)
    inference = ActInference if policy_type == "act" else DiffusionInference
    return inference(policy, pre, post, layout)


# ---- whose statistics an outside checkpoint normalises with -------------------------------------
# The statistics each lerobot mode divides by.
MODE_STATS = {"MEAN_STD": ("mean", "std"), "MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"),
              "QUANTILE10": ("q10", "q90")}


@dataclass(frozen=True)
class Normaliser:
    """One feature's normalisation inside a lerobot pipeline, as it runs."""

    mode: str
    stats: dict[str, np.ndarray]  # stat name -> (D,) float64


def pipelines_of(policy: InferencePolicy) -> tuple:
    """The lerobot pre- and post-processor an inference policy runs between (none for ilgate's own
    window rungs)."""
    return tuple(p for p in (getattr(policy, "pre", None), getattr(policy, "post", None)) if p is not None)


def lerobot_normalisers(pipelines) -> dict[str, Normaliser]:
    """feature -> the mode and statistics lerobot's normaliser steps apply to it (their
    ``_apply_transform`` rule: the feature type's mode, IDENTITY when the type is unmapped or the
    feature has no statistics)."""
    out: dict[str, Normaliser] = {}
    for pipe in pipelines:
        for step in getattr(pipe, "steps", ()):
            features, norm_map = getattr(step, "features", None), getattr(step, "norm_map", None)
            if not isinstance(features, dict) or not isinstance(norm_map, dict):
                continue
            tensors = getattr(step, "_tensor_stats", None) or {}
            for key, feature in features.items():
                mode = norm_map.get(feature.type)
                mode_name = getattr(mode, "value", "IDENTITY") if mode is not None else "IDENTITY"
                stats = tensors.get(key)
                if mode_name == "IDENTITY" or not stats:
                    out.setdefault(key, Normaliser("IDENTITY", {}))
                    continue
                out.setdefault(key, Normaliser(mode_name, {
                    k: np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v,
                                  dtype=np.float64).reshape(-1) for k, v in stats.items()}))
    return out
