"""The first three rungs — plain BC, chunked BC, ACT — as one network: lerobot's ACT.

    bc       ACT with chunk_size=1, n_action_steps=1, use_vae=False
    chunked  ACT with chunk_size=K, n_action_steps=H_e, use_vae=False
    act      ACT with chunk_size=K, n_action_steps=H_e, use_vae=True (+ optional temporal ensembling)

Everything else (encoder width and depth, dropout, inputs, normalisation, budget) is shared, so the
rungs are matched by construction and a gain can be attributed to chunking or to the latent.
ilgate never re-implements ACT: it builds `lerobot.policies.act.ACTPolicy` and lerobot's own
pre/post processors, handing them the frozen processor's train-only statistics.

The normalisation rule per input comes from the processor manifest, mapped onto lerobot's
per-type table (STATE, ENV, ACTION). lerobot's ACT default has no ENV entry, so left alone it
would feed `observation.environment_state` unnormalised; ilgate fills it in.

**State-only datasets** (the commonest LeRobotDataset: joint positions, no object state, no
camera): lerobot's ACT refuses a config with neither an image nor an environment-state input
(``ACTConfig.validate_features``), so the state vector is fed to it twice, as its robot-state
token and as its environment-state token (one encoder token more; nothing else changes). The
rule and its load-time check are shared with the diffusion rung: :mod:`ilgate.policies.lerobot_common`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field, model_validator

from ilgate.errors import ConfigError
from ilgate.policies.base import (
    ACTION,
    ACTION_IS_PAD,
    FeatureLayout,
    InferencePolicy,
    Stage,
    Stats,
    Timing,
    TrainablePolicy,
    pipeline_stats,
    require_fields,
)
from ilgate.policies.lerobot_common import (
    CameraFrames,
    config_fields,
    load_folder,
    normalised_columns,
    observation_inputs,
    save_folder,
    vector_inputs,
    with_env_stats,
)
from ilgate.release.frames import EpisodeArrays, chunk_indices
from ilgate.verdicts import Frozen


class ActPolicyConfig(Frozen):
    """The ACT fields ilgate sets; every other ACTConfig field keeps lerobot's default."""

    chunk_size: int = Field(
        10, ge=1, description="K: future actions predicted per observation (0.5 s at 20 Hz)"
    )
    n_action_steps: int = Field(5, ge=1, description="H_e: actions executed before a new chunk is requested")
    use_vae: bool = Field(
        False, description="the conditional-VAE objective; what makes ACT more than chunked BC"
    )
    latent_dim: int = Field(32, ge=1, description="VAE latent width (lerobot's default)")
    kl_weight: float = Field(
        10.0, ge=0.0, description="β on the KL term (lerobot's and the ACT paper's default)"
    )
    temporal_ensemble_coeff: float | None = Field(
        None,
        description="λ of the aggregation weights exp(-λΔ); None = no aggregation (needs n_action_steps=1)",
    )
    dim_model: int = Field(128, ge=8, description="transformer width; 128 trains in minutes on 2 CPU cores")
    n_heads: int = Field(4, ge=1, description="attention heads; must divide dim_model")
    dim_feedforward: int = Field(512, ge=8, description="feed-forward width (4 x dim_model)")
    n_encoder_layers: int = Field(2, ge=1, description="observation encoder depth")
    n_decoder_layers: int = Field(
        1, ge=1, description="action decoder depth (lerobot's default, see its note)"
    )
    n_vae_encoder_layers: int = Field(2, ge=1, description="VAE posterior encoder depth (act only)")
    dropout: float = Field(0.1, ge=0.0, lt=1.0, description="in every transformer layer (lerobot's default)")
    pre_norm: bool = Field(False, description="pre-LayerNorm blocks (lerobot's default: post-norm)")
    feedforward_activation: str = Field("relu", description="lerobot's default")

    @model_validator(mode="after")
    def _consistent(self):
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps must be <= chunk_size, got {self.n_action_steps} and {self.chunk_size}"
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError(
                "temporal_ensemble_coeff requires n_action_steps=1 (lerobot queries every step), "
                f"got n_action_steps={self.n_action_steps}"
            )
        if self.dim_model % self.n_heads:
            raise ValueError(f"n_heads must divide dim_model, got dim_model={self.dim_model} "
                             f"and n_heads={self.n_heads}")
        return self


def _lerobot_config(cfg: ActPolicyConfig, layout: FeatureLayout, device: str):
    from lerobot.policies.act.configuration_act import ACTConfig

    return ACTConfig(**config_fields(layout, device), **cfg.model_dump())


class ChunkSource:
    """Normalised frames of one split and their lerobot-style action chunks."""

    def __init__(self, vectors: dict[str, torch.Tensor], actions: torch.Tensor, chunk_index: torch.Tensor,
                 chunk_is_pad: torch.Tensor, cameras: CameraFrames | None = None):
        self.vectors, self.actions = vectors, actions  # OBS_STATE (N, Ds) [, OBS_ENV_STATE (N, De)]; (N, A)
        self.chunk_index, self.chunk_is_pad = chunk_index, chunk_is_pad  # (N, K), (N, K)
        self.cameras = cameras  # observation.images.<name>: (B, 3, H, W) per batch

    def __len__(self) -> int:
        return len(self.actions)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            **{k: v[idx] for k, v in self.vectors.items()},  # (B, D) each
            **(self.cameras.gather(idx) if self.cameras is not None else {}),
            ACTION: self.actions[self.chunk_index[idx]],  # (B, K, A)
            ACTION_IS_PAD: self.chunk_is_pad[idx],  # (B, K)
        }


class ActTrainable(TrainablePolicy):
    def __init__(self, cfg: ActPolicyConfig, layout: FeatureLayout, stats: Stats, device: str):
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        self.layout, self.stats = layout, stats
        self.lerobot_cfg = _lerobot_config(cfg, layout, device)
        self.module = self.policy = ACTPolicy(self.lerobot_cfg)
        self.pre, self.post = make_pre_post_processors(self.lerobot_cfg,
                                                       dataset_stats=with_env_stats(stats, layout))

    def batches(self, data: EpisodeArrays) -> ChunkSource:
        norm = normalised_columns(self.pre, data, self.layout)
        index, is_pad = chunk_indices(data.starts, data.lengths, self.lerobot_cfg.chunk_size)
        device = self.lerobot_cfg.device
        cameras = CameraFrames(data, self.layout, self.stats, device) if self.layout.image_keys else None
        return ChunkSource({k: norm[k] for k in vector_inputs(self.layout)}, norm[ACTION],
                           torch.from_numpy(index).to(device), torch.from_numpy(is_pad).to(device), cameras)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        loss, parts = self.policy.forward(batch)  # parts: l1_loss (+ kld_loss with the VAE)
        return loss, {"loss": float(loss.detach()), **{k: float(v) for k, v in parts.items()}}

    def inference(self) -> ActInference:
        return ActInference(self.policy, self.pre, self.post, self.layout)

    def save(self, folder: Path) -> None:
        save_folder(folder, self.policy, self.pre, self.post)


class ActInference(InferencePolicy):
    """lerobot's ACTPolicy between lerobot's pre- and post-processor."""

    def __init__(self, policy, pre, post, layout: FeatureLayout):
        self.policy, self.pre, self.post, self.layout = policy, pre, post, layout
        self.policy.eval()
        self.reset()

    @classmethod
    def from_folder(cls, folder: Path, layout: FeatureLayout, device: str = "cpu") -> ActInference:
        from lerobot.policies.act.modeling_act import ACTPolicy

        return cls(*load_folder(folder, ACTPolicy, layout, device), layout)

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        return pipeline_stats((self.pre, self.post), self.layout)

    def reset(self) -> None:
        self.policy.reset()

    def _batch(self, obs: dict[str, Any]) -> dict[str, torch.Tensor]:
        return self.pre(observation_inputs([obs], self.layout))  # (1, D) each, normalised

    @torch.no_grad()
    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        if not history:
            raise ConfigError("predict_chunk needs at least one observation in history")
        chunk = self.policy.predict_action_chunk(self._batch(history[-1]))  # (1, K, A) normalised
        return self.post(chunk)[0].numpy()  # (K, A) raw units

    @torch.no_grad()
    def predict_chunk_with_latent(self, history: list[dict[str, np.ndarray]], z: np.ndarray) -> np.ndarray:
        """The chunk with the VAE latent set to ``z`` (latent_dim,) instead of lerobot's z = 0.

        For the latent-sensitivity report: how far actions move when z is sampled from the prior.
        The hook swaps the input of the latent's projection, so lerobot's forward is untouched.
        """
        proj = self.policy.model.encoder_latent_input_proj
        latent = torch.as_tensor(np.asarray(z, dtype=np.float32)).reshape(1, -1)  # (1, Z)
        handle = proj.register_forward_pre_hook(lambda _m, args: (latent.expand_as(args[0]),))
        try:
            return self.predict_chunk(history)
        finally:
            handle.remove()

    @torch.no_grad()
    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        action = self.policy.select_action(self._batch(obs))  # (1, A) normalised, from queue / ensemble
        return self.post(action)[0].numpy()  # (A,)


class ActStage(Stage):
    """An ACT rung: lerobot's ACT with some fields fixed by the rung's definition."""

    family = "lerobot.act"

    def __init__(self, name: str, fixed: dict[str, Any]):
        self.name, self.fixed = name, fixed

    def config(self, overrides: dict[str, Any], layout: FeatureLayout) -> ActPolicyConfig:
        require_fields(ActPolicyConfig, overrides, self.name)
        for key, value in self.fixed.items():
            if key in overrides and overrides[key] != value:
                raise ConfigError(f"stage {self.name!r} fixes {key}={value!r}, got {overrides[key]!r}")
        try:
            return ActPolicyConfig(**{**overrides, **self.fixed})
        except ValueError as exc:
            raise ConfigError(f"stage {self.name!r}: {exc}") from exc

    def timing(self, cfg: ActPolicyConfig) -> Timing:
        ensemble = cfg.temporal_ensemble_coeff is not None
        return Timing(n_obs_steps=1, chunk_size=cfg.chunk_size, n_action_steps=cfg.n_action_steps,
                      aggregation="temporal_ensemble" if ensemble else "none",
                      temporal_ensemble_coeff=cfg.temporal_ensemble_coeff)

    def limitations(self, cfg: ActPolicyConfig) -> list[str]:
        notes = ["lerobot 0.6.1's ACT conditions on one observation (n_obs_steps=1)"]
        if cfg.use_vae:
            notes.append(
                "validation loss uses the prior latent z=0, as at inference; KL is a training-only term"
            )
        return notes

    def build(self, cfg: ActPolicyConfig, layout: FeatureLayout, stats: Stats, device: str) -> ActTrainable:
        return ActTrainable(cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout) -> ActInference:
        return ActInference.from_folder(folder, layout)


BC = ActStage("bc", {"chunk_size": 1, "n_action_steps": 1, "use_vae": False, "temporal_ensemble_coeff": None})
CHUNKED = ActStage("chunked", {"use_vae": False})
ACT = ActStage("act", {"use_vae": True})
