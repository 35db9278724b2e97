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
camera). lerobot's ACT refuses a config with neither an image nor an environment-state input
(``ACTConfig.validate_features``), so the state vector is fed to it twice: as its robot-state
token and as its environment-state token, both normalised with the same train-split statistics
of that one column. It costs one encoder token; nothing else changes, and the checkpoint's
config says so (both features have the state's shape). Loading checks the two copies'
statistics are identical, so the normaliser the offline gate verifies is the one that runs.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field, model_validator

from ilgate.errors import ConfigError, IntegrityError
from ilgate.policies.base import (
    ACTION,
    ACTION_IS_PAD,
    OBS_ENV_STATE,
    OBS_STATE,
    FeatureLayout,
    InferencePolicy,
    Stage,
    Stats,
    Timing,
    TrainablePolicy,
    as_numpy,
    pipeline_stats,
    require_fields,
)
from ilgate.policies.safe_load import check_policy_config, check_processor_files, loading, parse_config
from ilgate.release.frames import EpisodeArrays, chunk_indices
from ilgate.verdicts import Frozen

_NORM_MODES = {"mean_std": "MEAN_STD", "min_max": "MIN_MAX", "identity": "IDENTITY"}
# What ilgate's ACT checkpoints contain: low-dimensional inputs only, so lerobot never builds a
# vision backbone (a config naming one would make it call torchvision and reach for weights).
_FEATURE_TYPES = {"input_features": {"STATE", "ENV"}, "output_features": {"ACTION"}}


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
    from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig

    env_key = _env_source(layout)
    extra = sorted(set(layout.observation_keys) - {layout.state_key, env_key})
    if extra:
        raise ConfigError(f"lerobot's ACT takes one state and one environment-state vector; "
                          f"the processor also lists {extra}")

    def mode(key: str) -> NormalizationMode:
        rule = layout.normalization.get(key, "mean_std")
        if rule not in _NORM_MODES:
            raise ConfigError(f"normalization of {key!r} must be one of {sorted(_NORM_MODES)}, got {rule!r}")
        return NormalizationMode(_NORM_MODES[rule])

    return ACTConfig(
        input_features={
            OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(layout.dims[layout.state_key],)),
            OBS_ENV_STATE: PolicyFeature(type=FeatureType.ENV, shape=(layout.dims[env_key],)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(layout.action_dim,))},
        normalization_mapping={"STATE": mode(layout.state_key), "ENV": mode(env_key),
                               "ACTION": mode(layout.action_key)},
        device=device,
        push_to_hub=False,
        pretrained_backbone_weights=None,  # no images; never reach for the network
        **cfg.model_dump(),
    )


@contextlib.contextmanager
def quiet_stdout():
    """lerobot prints "Loading weights from local directory" on stdout; keep stdout for --json."""
    with contextlib.redirect_stdout(sys.stderr):
        yield


class ChunkSource:
    """Normalised frames of one split and their lerobot-style action chunks."""

    def __init__(self, state: torch.Tensor, env_state: torch.Tensor, actions: torch.Tensor,
                 chunk_index: torch.Tensor, chunk_is_pad: torch.Tensor):
        self.state, self.env_state, self.actions = state, env_state, actions  # (N, Ds), (N, De), (N, A)
        self.chunk_index, self.chunk_is_pad = chunk_index, chunk_is_pad  # (N, K), (N, K)

    def __len__(self) -> int:
        return len(self.state)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            OBS_STATE: self.state[idx],  # (B, Ds)
            OBS_ENV_STATE: self.env_state[idx],  # (B, De)
            ACTION: self.actions[self.chunk_index[idx]],  # (B, K, A)
            ACTION_IS_PAD: self.chunk_is_pad[idx],  # (B, K)
        }


def _env_source(layout: FeatureLayout) -> str:
    """The release column fed as ACT's environment state: its own, or the state (state-only)."""
    return layout.env_state_key if layout.env_state_key is not None else layout.state_key


def with_env_stats(stats: Stats, layout: FeatureLayout) -> Stats:
    """``stats`` with ACT's environment-state entry, the state's own when the layout has none."""
    if layout.env_state_key is not None or OBS_ENV_STATE in stats or OBS_STATE not in stats:
        return stats
    return {**stats, OBS_ENV_STATE: stats[OBS_STATE]}


def _inputs(columns: dict[str, Any], layout: FeatureLayout, to_tensor) -> dict[str, torch.Tensor]:
    """ACT's two observation inputs from release columns (the state twice, state-only)."""
    state = to_tensor(columns, layout.state_key)
    env = state if layout.env_state_key is None else to_tensor(columns, layout.env_state_key)
    return {OBS_STATE: state, OBS_ENV_STATE: env}


def _to_lerobot(obs: dict[str, Any], layout: FeatureLayout) -> dict[str, torch.Tensor]:
    return _inputs(obs, layout, lambda c, k: torch.from_numpy(as_numpy(c, k, layout.dims[k])))


class ActTrainable(TrainablePolicy):
    def __init__(self, cfg: ActPolicyConfig, layout: FeatureLayout, stats: Stats, device: str):
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        self.layout = layout
        self.lerobot_cfg = _lerobot_config(cfg, layout, device)
        self.module = self.policy = ACTPolicy(self.lerobot_cfg)
        self.pre, self.post = make_pre_post_processors(self.lerobot_cfg,
                                                       dataset_stats=with_env_stats(stats, layout))

    def batches(self, data: EpisodeArrays) -> ChunkSource:
        lay = self.layout
        raw = {**_inputs(data.columns, lay, lambda c, k: torch.from_numpy(c[k])),
               ACTION: torch.from_numpy(data.columns[lay.action_key])}
        # The processor normalises element-wise, so normalising every frame once equals
        # normalising each gathered batch (bit for bit) and saves the per-step pipeline cost.
        with torch.no_grad():
            norm = self.pre(raw)
        index, is_pad = chunk_indices(data.starts, data.lengths, self.lerobot_cfg.chunk_size)
        device = self.lerobot_cfg.device
        return ChunkSource(norm[OBS_STATE].contiguous(), norm[OBS_ENV_STATE].contiguous(),
                           norm[ACTION].contiguous(), torch.from_numpy(index).to(device),
                           torch.from_numpy(is_pad).to(device))

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        loss, parts = self.policy.forward(batch)  # parts: l1_loss (+ kld_loss with the VAE)
        return loss, {"loss": float(loss.detach()), **{k: float(v) for k, v in parts.items()}}

    def inference(self) -> ActInference:
        return ActInference(self.policy, self.pre, self.post, self.layout)

    def save(self, folder: Path) -> None:
        self.policy.save_pretrained(folder)
        self.pre.save_pretrained(folder)
        self.post.save_pretrained(folder)


class ActInference(InferencePolicy):
    """lerobot's ACTPolicy between lerobot's pre- and post-processor."""

    def __init__(self, policy, pre, post, layout: FeatureLayout):
        self.policy, self.pre, self.post, self.layout = policy, pre, post, layout
        self.policy.eval()
        self.reset()

    @classmethod
    def from_folder(cls, folder: Path, layout: FeatureLayout, device: str = "cpu") -> ActInference:
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        what = f"checkpoint {folder.name}"
        # Untrusted input: what the folder names is checked before any lerobot loader sees it.
        raw = check_policy_config(folder, what, frozenset({"act"}))
        _check_config(raw, what)
        check_processor_files(folder, what)
        with quiet_stdout():
            with loading(what, "config.json"):
                cfg = _parse_config(raw)
            cfg.device = device
            with loading(what, "model.safetensors"):
                policy = ACTPolicy.from_pretrained(folder, config=cfg, strict=True, local_files_only=True)
            with loading(what, "its processor files"):
                pre, post = make_pre_post_processors(
                    cfg, pretrained_path=str(folder),
                    preprocessor_overrides={"device_processor": {"device": device}})
        if layout.env_state_key is None:
            _check_state_copies(pre, what)
        return cls(policy, pre, post, layout)

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        return pipeline_stats((self.pre, self.post), self.layout)

    def reset(self) -> None:
        self.policy.reset()

    def _batch(self, obs: dict[str, Any]) -> dict[str, torch.Tensor]:
        return self.pre(_to_lerobot(obs, self.layout))  # (1, D) each, normalised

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


def _check_state_copies(pre, what: str) -> None:
    """A state-only checkpoint feeds the state as both ACT inputs: one normaliser for both."""
    found: dict[str, dict[str, np.ndarray]] = {}
    for step in getattr(pre, "steps", ()):
        for key, stats in (getattr(step, "stats", None) or {}).items():
            if key in (OBS_STATE, OBS_ENV_STATE) and isinstance(stats, dict):
                found[key] = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in stats.items()}
    a, b = found.get(OBS_STATE), found.get(OBS_ENV_STATE)
    if a is None or b is None or a.keys() != b.keys() or not all(np.array_equal(a[k], b[k]) for k in a):
        raise IntegrityError(f"{what}: a state-only checkpoint must normalise its two copies of the state "
                             "(robot state, environment state) with the same statistics")


def _parse_config(raw: dict[str, Any]):
    from lerobot.policies.act.configuration_act import ACTConfig

    return parse_config(raw, ACTConfig)


def _check_config(cfg: dict[str, Any], what: str) -> None:
    """Refuse an ACT config.json that would make lerobot build or fetch more than ilgate trains."""
    for key, allowed in _FEATURE_TYPES.items():
        features = cfg.get(key)
        if not isinstance(features, dict) or not all(
                isinstance(f, dict) and f.get("type") in allowed for f in features.values()):
            raise IntegrityError(f"{what}: config.json {key} must be {'/'.join(sorted(allowed))} features, "
                                 f"got {str(features)[:120]}")
    if cfg.get("pretrained_backbone_weights") is not None or cfg.get("use_peft"):
        raise IntegrityError(f"{what}: config.json asks for pretrained backbone weights or PEFT adapters, "
                             "which ilgate does not load")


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

    def build(self, cfg: ActPolicyConfig, layout: FeatureLayout, stats: Stats, device: str) -> ActTrainable:
        return ActTrainable(cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout) -> ActInference:
        return ActInference.from_folder(folder, layout)


BC = ActStage("bc", {"chunk_size": 1, "n_action_steps": 1, "use_vae": False, "temporal_ensemble_coeff": None})
CHUNKED = ActStage("chunked", {"use_vae": False})
ACT = ActStage("act", {"use_vae": True})
