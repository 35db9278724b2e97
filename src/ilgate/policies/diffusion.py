"""The diffusion rung: lerobot's Diffusion Policy on the state-based observation contract.

ilgate never re-implements it: it builds `lerobot.policies.diffusion.DiffusionPolicy` (a 1-D
conditional U-Net that denoises a trajectory of ``horizon`` actions, conditioned on the last
``n_obs_steps`` observations) between lerobot's own pre/post processors fed the frozen
processor's train-only statistics, with the same two inputs as the ACT rungs — the robot state
and the environment state, or the state twice for a state-only release
(:mod:`ilgate.policies.lerobot_common`) — and the same training budget.

**Timing.** The trajectory starts at the oldest observation, so of its ``horizon`` actions the
ones from index ``n_obs_steps - 1`` on are for the newest observation's tick and after:

    H_o = n_obs_steps                      observations conditioned on (the first repeats before
                                           an episode's start, as lerobot's queues do at reset)
    K   = horizon - n_obs_steps + 1        actions `predict_chunk` returns: every predicted
                                           action from the newest observation's tick on
    H_e = n_action_steps                   executed before the next request (what lerobot's
                                           `select_action` executes; must be <= K)

lerobot's `generate_actions` keeps only the first H_e of the K; ilgate hands the executor all K,
as it does chunked ACT's K > H_e, so the rows past H_e can stand in for a chunk that arrives
late (the timing gates' latency budget) instead of the executor running dry.

**Sampling.** A chunk is denoised from Gaussian noise by ``num_inference_steps`` steps of the
scheduler (DDIM by default: deterministic given its starting noise; DDPM adds noise at every
step). Every request draws its noise from a torch.Generator seeded with the same ``seed``, so a
chunk is a function of the H_o observations the network sees and nothing else: offline, replayed
and closed-loop calls on the same window agree, a reload reproduces it bit for bit, the global
RNG is untouched, and what differs between consecutive chunks comes from the observations, not
from fresh noise. ``DiffusionInference(..., seed=s)`` draws another sample.

**Training** batches are lerobot's (its delta indices, `release.frames.chunk_indices`): observation
windows (B, H_o, D) with the first frame repeated before an episode's start
(`observation.state_is_pad`), action windows of ``horizon`` from t - (H_o - 1), clamped to the
episode the same way, with `action_is_pad`; the loss lerobot's
`DiffusionPolicy.forward` (noise-prediction MSE at a random noise level). Every frame is a
sample, as for every rung (lerobot-train would skip the last `drop_n_last_frames`). The val loss
draws its noise levels and noise from a fixed seed, the same at every validation, so a val curve
moves with the weights only.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from ilgate.errors import ConfigError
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
    pipeline_stats,
    refuse_cameras,
    require_fields,
)
from ilgate.policies.lerobot_common import (
    config_fields,
    load_folder,
    normalised_columns,
    observation_inputs,
    save_folder,
    with_env_stats,
)
from ilgate.policies.window_data import window_from_history
from ilgate.release.frames import EpisodeArrays, chunk_indices
from ilgate.verdicts import Frozen

OBS_STATE_IS_PAD = f"{OBS_STATE}_is_pad"
OBS_ENV_STATE_IS_PAD = f"{OBS_ENV_STATE}_is_pad"
VAL_SEED = 0  # the noise of every val loss (see the module doc)


class DiffusionPolicyConfig(Frozen):
    """The DiffusionConfig fields ilgate sets; every other field keeps lerobot's default."""

    n_obs_steps: int = Field(2, ge=1, description="H_o: observations conditioned on (Diffusion Policy's To)")
    horizon: int = Field(
        16, ge=1, description="actions denoised per request, from the oldest observation (Diffusion Policy's "
        "low-dim Tp); a multiple of 2 ** len(down_dims)")
    n_action_steps: int = Field(
        5, ge=1, description="H_e: executed before the next request; act's, so both rungs run under the same "
        "request rate and deadline")
    num_inference_steps: int = Field(
        10, ge=1, description="denoising steps per chunk: the inference time the timing gates measure (DDIM "
        "10: 56 ms a chunk p50 at one CPU thread on Lift, act 3 ms; lerobot's DDPM 100: 620 ms)")
    noise_scheduler_type: Literal["DDIM", "DDPM"] = Field(
        "DDIM", description="DDIM: a few deterministic steps suffice; DDPM (lerobot's default) needs ~100, "
        "and unclipped they diverged on a 300-step Lift net here (give it a clip_sample_range)")
    num_train_timesteps: int = Field(100, ge=1, description="noise levels of the forward process (lerobot's)")
    beta_schedule: str = Field("squaredcos_cap_v2", description="lerobot's default")
    prediction_type: Literal["epsilon", "sample"] = Field(
        "epsilon", description="the U-Net predicts the noise (lerobot's default) or the clean actions")
    clip_sample_range: float | None = Field(
        None, gt=0, description="clip each denoising step's clean-action estimate to +/- this (normalised "
        "units); None: no clipping. Left out, the stage takes 1.0 for a min_max-normalised action (its whole "
        "range) and None otherwise (a +/-1 clip would cut every action past one std)")
    down_dims: tuple[int, ...] = Field(
        (64, 128), min_length=1, description="U-Net widths per level: 1.1 M parameters on Lift (act's "
        "size), 7 steps/s at batch 64 on one core; lerobot's (512, 1024, 2048) is ~250 M")
    kernel_size: int = Field(5, ge=1, description="temporal convolution width (lerobot's default)")
    n_groups: int = Field(8, ge=1, description="GroupNorm groups; must divide every down_dims width")
    diffusion_step_embed_dim: int = Field(64, ge=1, description="noise-level embedding width")
    use_film_scale_modulation: bool = Field(
        True, description="FiLM scale as well as bias (lerobot's default)")
    do_mask_loss_for_padding: bool = Field(
        False, description="leave padded actions out of the loss (lerobot's and the original's default: no)")

    @model_validator(mode="after")
    def _consistent(self):
        chunk = self.horizon - self.n_obs_steps + 1
        if chunk < 1:
            raise ValueError(f"horizon must be >= n_obs_steps, got horizon={self.horizon} and "
                             f"n_obs_steps={self.n_obs_steps}")
        if self.n_action_steps > chunk:
            raise ValueError(
                "n_action_steps must be <= horizon - n_obs_steps + 1 (the actions predicted from the newest "
                f"observation on), got n_action_steps={self.n_action_steps} with horizon={self.horizon} and "
                f"n_obs_steps={self.n_obs_steps}")
        factor = 2 ** len(self.down_dims)
        if self.horizon % factor:
            raise ValueError(f"horizon must be a multiple of 2 ** len(down_dims) = {factor} (the U-Net "
                             f"halves it per level), got horizon={self.horizon} and "
                             f"down_dims={list(self.down_dims)}")
        bad = [d for d in self.down_dims if d % self.n_groups]
        if bad:
            raise ValueError(f"n_groups must divide every down_dims width, got n_groups={self.n_groups} and "
                             f"down_dims={list(self.down_dims)}")
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(f"num_inference_steps must be <= num_train_timesteps, got "
                             f"{self.num_inference_steps} and {self.num_train_timesteps}")
        return self

    @property
    def chunk_size(self) -> int:
        """K: the actions predicted from the newest observation's tick on."""
        return self.horizon - self.n_obs_steps + 1


def _lerobot_config(cfg: DiffusionPolicyConfig, layout: FeatureLayout, device: str):
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    fields = cfg.model_dump(exclude={"clip_sample_range"})
    clip = cfg.clip_sample_range
    return DiffusionConfig(**config_fields(layout, device), **fields, clip_sample=clip is not None,
                           clip_sample_range=1.0 if clip is None else clip)


@contextmanager
def _seeded(seed: int, device: torch.device) -> Iterator[None]:
    """torch's global RNG seeded for a block and restored after (lerobot's loss draws from it)."""
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        yield


class WindowChunkSource:
    """Normalised frames of one split, gathered into lerobot's observation and action windows."""

    def __init__(self, columns: dict[str, torch.Tensor], obs_index: torch.Tensor, obs_is_pad: torch.Tensor,
                 action_index: torch.Tensor, action_is_pad: torch.Tensor):
        self.columns = columns  # OBS_STATE (N, Ds), OBS_ENV_STATE (N, De), ACTION (N, A)
        self.obs_index, self.obs_is_pad = obs_index, obs_is_pad  # (N, H_o), (N, H_o)
        self.action_index, self.action_is_pad = action_index, action_is_pad  # (N, horizon), (N, horizon)

    def __len__(self) -> int:
        return len(self.obs_index)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        obs, pad = self.obs_index[idx], self.obs_is_pad[idx]  # (B, H_o) each
        return {
            OBS_STATE: self.columns[OBS_STATE][obs],  # (B, H_o, Ds)
            OBS_ENV_STATE: self.columns[OBS_ENV_STATE][obs],  # (B, H_o, De)
            OBS_STATE_IS_PAD: pad,
            OBS_ENV_STATE_IS_PAD: pad,
            ACTION: self.columns[ACTION][self.action_index[idx]],  # (B, horizon, A)
            ACTION_IS_PAD: self.action_is_pad[idx],  # (B, horizon)
        }


class DiffusionTrainable(TrainablePolicy):
    def __init__(self, cfg: DiffusionPolicyConfig, layout: FeatureLayout, stats: Stats, device: str):
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.factory import make_pre_post_processors

        self.layout = layout
        self.lerobot_cfg = _lerobot_config(cfg, layout, device)
        self.module = self.policy = DiffusionPolicy(self.lerobot_cfg)
        self.pre, self.post = make_pre_post_processors(self.lerobot_cfg,
                                                       dataset_stats=with_env_stats(stats, layout))

    def batches(self, data: EpisodeArrays) -> WindowChunkSource:
        cfg, device = self.lerobot_cfg, torch.device(self.lerobot_cfg.device)
        first = 1 - cfg.n_obs_steps  # lerobot's observation_delta_indices / action_delta_indices start
        obs_index, obs_pad = chunk_indices(data.starts, data.lengths, cfg.n_obs_steps, first)
        action_index, action_pad = chunk_indices(data.starts, data.lengths, cfg.horizon, first)
        return WindowChunkSource(normalised_columns(self.pre, data, self.layout),
                                 *(torch.from_numpy(a).to(device) for a in (obs_index, obs_pad, action_index,
                                                                             action_pad)))

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        if self.module.training:  # the loop seeds torch's RNG per step
            loss, _ = self.policy.forward(batch)
        else:
            with _seeded(VAL_SEED, batch[ACTION].device):
                loss, _ = self.policy.forward(batch)
        return loss, {"loss": float(loss.detach())}

    def inference(self) -> DiffusionInference:
        return DiffusionInference(self.policy, self.pre, self.post, self.layout)

    def save(self, folder: Path) -> None:
        save_folder(folder, self.policy, self.pre, self.post)


class DiffusionInference(InferencePolicy):
    """lerobot's DiffusionPolicy between lerobot's pre- and post-processor, on an observation history.

    ``policy``, ``pre``, ``post``: a `DiffusionPolicy` and its pipelines, from an ilgate checkpoint
    (:meth:`from_folder`) or loaded elsewhere (a folder `lerobot-train --policy.type=diffusion`
    wrote). ``seed``: the noise every request starts from (see the module doc).
    """

    def __init__(self, policy, pre, post, layout: FeatureLayout, seed: int = 0):
        self.policy, self.pre, self.post, self.layout, self.seed = policy, pre, post, layout, seed
        self.policy.eval()
        self.device = next(policy.parameters()).device
        self.generator = torch.Generator(device=self.device)
        self.reset()

    @classmethod
    def from_folder(cls, folder: Path, layout: FeatureLayout, device: str = "cpu") -> DiffusionInference:
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        return cls(*load_folder(folder, DiffusionPolicy, layout, device), layout)

    @property
    def chunk_size(self) -> int:
        """K: the actions `predict_chunk` returns."""
        return self.policy.config.horizon - self.policy.config.n_obs_steps + 1

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        return pipeline_stats((self.pre, self.post), self.layout)

    def reset(self) -> None:
        self._history: list[dict[str, np.ndarray]] = []
        self._queue: list[np.ndarray] = []

    can_sample = True

    @torch.no_grad()
    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        return self._sample(history, 1, self.seed)[0]

    def sample_chunks(self, history: list[dict[str, np.ndarray]], n: int, seed: int) -> np.ndarray:
        """(n, K, A) ``n`` chunks from the sampler's noise seeded with ``seed`` (steering's candidates)."""
        return self._sample(history, n, seed)

    @torch.no_grad()
    def _sample(self, history: list[dict[str, np.ndarray]], n: int, seed: int) -> np.ndarray:
        if not history:
            raise ConfigError("predict_chunk needs at least one observation in history")
        W = self.policy.config.n_obs_steps
        # Only the episode's first frame (the start padding) and its last W frames matter.
        frames = history if len(history) <= W else history[-W:]
        norm = self.pre(observation_inputs(frames, self.layout))  # (L, D) each, normalised
        batch = {k: torch.from_numpy(window_from_history(norm[k].cpu().numpy(), W)[0])[None].to(self.device)
                 for k in (OBS_STATE, OBS_ENV_STATE)}  # (1, W, D) each, oldest first
        model = self.policy.diffusion
        # generate_actions, less its cut to the first n_action_steps, with the noise from our generator.
        cond = model._prepare_global_conditioning(batch)  # (1, W * (Ds + De))
        self.generator.manual_seed(seed)
        trajectory = model.conditional_sample(n, global_cond=cond.expand(n, -1), generator=self.generator)
        chunk = trajectory[:, W - 1:]  # (n, K, A) normalised, from the newest observation's tick
        return np.stack([self.post(c[None])[0].cpu().numpy() for c in chunk])  # (n, K, A) raw units

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        # The window only: once it is full, the first frame (the start padding) has left it.
        self._history = [*self._history, obs][-self.policy.config.n_obs_steps:]
        if not self._queue:  # lerobot's select_action: a new chunk every n_action_steps
            self._queue = list(self.predict_chunk(self._history)[: self.policy.config.n_action_steps])
        return self._queue.pop(0)  # (A,)


class DiffusionStage(Stage):
    name = "diffusion"
    family = "lerobot.diffusion"

    def config(self, overrides: dict[str, Any], layout: FeatureLayout) -> DiffusionPolicyConfig:
        refuse_cameras(self.name, layout)
        require_fields(DiffusionPolicyConfig, overrides, self.name)
        fields = dict(overrides)
        if "clip_sample_range" not in fields:
            min_max = layout.normalization.get(layout.action_key) == "min_max"
            fields["clip_sample_range"] = 1.0 if min_max else None
        try:
            return DiffusionPolicyConfig(**fields)
        except ValueError as exc:
            raise ConfigError(f"stage {self.name!r}: {exc}") from exc

    def timing(self, cfg: DiffusionPolicyConfig) -> Timing:
        return Timing(n_obs_steps=cfg.n_obs_steps, chunk_size=cfg.chunk_size,
                      n_action_steps=cfg.n_action_steps, aggregation="none", temporal_ensemble_coeff=None)

    def limitations(self, cfg: DiffusionPolicyConfig) -> list[str]:
        return [
            f"every chunk is one sample of the policy's action distribution, denoised by "
            f"{cfg.num_inference_steps} {cfg.noise_scheduler_type} steps from noise seeded the same for "
            "every request: the same observations always give the same chunk",
            "validation loss is lerobot's denoising loss at fixed noise, not an action error",
        ]

    def build(self, cfg: DiffusionPolicyConfig, layout: FeatureLayout, stats: Stats,
              device: str) -> DiffusionTrainable:
        return DiffusionTrainable(cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout) -> DiffusionInference:
        return DiffusionInference.from_folder(folder, layout)


DIFFUSION = DiffusionStage()
