"""lerobot's processor pipelines for the rungs ilgate writes itself (the window rungs, `intent`).

The observation vector is the processor's `observation_keys` concatenated in order, each
normalised by its own rule with lerobot's Normalizer/Unnormalizer steps fed the processor's
train-only statistics; the pipelines are saved beside the weights as JSON + safetensors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_model, save_model

from ilgate.errors import ConfigError, IntegrityError
from ilgate.fsio import atomic_write_json
from ilgate.policies.base import ACTION, OBS_ENV_STATE, OBS_STATE, FeatureLayout, Stats, as_numpy
from ilgate.policies.safe_load import check_policy_config, check_processor_files, loading

_NORM_MODES = {"mean_std": "MEAN_STD", "min_max": "MIN_MAX", "identity": "IDENTITY"}


def lerobot_features(layout: FeatureLayout):
    from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature

    types = {OBS_STATE: FeatureType.STATE, OBS_ENV_STATE: FeatureType.ENV, ACTION: FeatureType.ACTION}
    features, norm_map = {}, {}
    for key in [*layout.observation_keys, layout.action_key]:
        name = layout.lerobot_name(key)
        features[name] = PolicyFeature(type=types[name], shape=(layout.dims[key],))
        rule = layout.normalization.get(key, "mean_std")
        if rule not in _NORM_MODES:
            raise ConfigError(f"normalization of {key!r} must be one of {sorted(_NORM_MODES)}, got {rule!r}")
        norm_map[types[name]] = NormalizationMode(_NORM_MODES[rule])
    return features, norm_map


def make_processors(layout: FeatureLayout, stats: Stats):
    from lerobot.configs import FeatureType
    from lerobot.processor import (
        AddBatchDimensionProcessorStep,
        NormalizerProcessorStep,
        UnnormalizerProcessorStep,
        make_policy_processor_pipelines,
    )

    features, norm_map = lerobot_features(layout)
    action = {k: v for k, v in features.items() if v.type is FeatureType.ACTION}
    return make_policy_processor_pipelines(
        input_steps=[
            AddBatchDimensionProcessorStep(),
            NormalizerProcessorStep(features=features, norm_map=norm_map, stats=stats),
        ],
        output_steps=[UnnormalizerProcessorStep(features=action, norm_map=norm_map, stats=stats)],
    )


def load_processors(folder: Path):
    from lerobot.processor import (
        PolicyProcessorPipeline,
        batch_to_transition,
        policy_action_to_transition,
        transition_to_batch,
        transition_to_policy_action,
    )

    pre = PolicyProcessorPipeline.from_pretrained(
        folder,
        config_filename="policy_preprocessor.json",
        local_files_only=True,
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    post = PolicyProcessorPipeline.from_pretrained(
        folder,
        config_filename="policy_postprocessor.json",
        local_files_only=True,
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post


def normalised_obs(pre, columns: dict[str, torch.Tensor], layout: FeatureLayout) -> torch.Tensor:
    """(N, D) the observation keys normalised and concatenated in the processor's order."""
    norm = pre({layout.lerobot_name(k): v for k, v in columns.items()})
    return torch.cat([norm[layout.lerobot_name(k)] for k in layout.observation_keys], dim=-1)


CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


def save_native(folder: Path, name: str, cfg, module: torch.nn.Module, pre, post) -> None:
    """An ilgate-native network's folder: config.json ({"type", "model"}), model.safetensors and
    the two processor pipelines (JSON + safetensors)."""
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(folder / CONFIG_FILE, {"type": name, "model": cfg.model_dump(mode="json")})
    save_model(module, str(folder / WEIGHTS_FILE))
    pre.save_pretrained(folder)
    post.save_pretrained(folder)


def load_native(folder: Path, name: str, config_cls, model_cls, what: str | None = None):
    """(cfg, module, pre, post) of a folder :func:`save_native` wrote, checked before any loader
    reads it (untrusted input: no pickle, strict weight keys)."""
    what = what or f"checkpoint {folder.name}"
    saved = check_policy_config(folder, what, frozenset({name}))
    check_processor_files(folder, what)
    if not isinstance(saved.get("model"), dict):
        raise IntegrityError(f"{what}: {CONFIG_FILE} has no 'model' object")
    with loading(what, CONFIG_FILE):
        cfg = config_cls(**saved["model"])
        module = model_cls(cfg)
    with loading(what, WEIGHTS_FILE):
        load_model(module, str(folder / WEIGHTS_FILE), strict=True)  # raises on any key mismatch
    with loading(what, "its processor files"):
        pre, post = load_processors(folder)
    module.eval()
    return cfg, module, pre, post


def observation_rows(pre, frames, layout: FeatureLayout) -> torch.Tensor:
    """(T, D) the normalised observation vectors of ``frames`` (raw-unit dicts keyed by release feature)."""
    cols = {k: torch.from_numpy(np.stack([as_numpy(o, k, layout.dims[k]) for o in frames]))
            for k in layout.observation_keys}
    with torch.no_grad():
        return normalised_obs(pre, cols, layout)
