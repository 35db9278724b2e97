"""lerobot's processor pipelines for the rungs ilgate writes itself (the window rungs, `intent`).

The observation vector is the processor's `observation_keys` concatenated in order, each
normalised by its own rule with lerobot's Normalizer/Unnormalizer steps fed the processor's
train-only statistics; the pipelines are saved beside the weights as JSON + safetensors.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ilgate.errors import ConfigError
from ilgate.policies.base import ACTION, OBS_ENV_STATE, OBS_STATE, FeatureLayout, Stats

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
