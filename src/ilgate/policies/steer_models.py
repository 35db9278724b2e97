"""Seed 002's steering parts, trained on a release like a rung: an action-conditioned latent world
model (`--stage world_model`) and a task-progress value model (`--stage value`).

Both read the processor's observation vector (its ``observation_keys`` concatenated, each normalised
by its own rule with the train-only statistics: :mod:`ilgate.policies.vector_io`), so what the world
model predicts is exactly what the value model scores, and neither depends on the other's weights.

World model (seed 002 Eq. 2, state-based)::

    z_t      = enc(o_t)                                   an MLP, LayerNorm-ed (fixed scale)
    z_{j+1}  = z_j + dyn(z_j, a_j),  j = t .. t+T-1       action-conditioned, autoregressive
    ô_j      = dec(z_j)
    L = mean_j ||ô_{t+j} - o_{t+j}||² + ||dec(z_t) - o_t||²
        + λ_latent · mean_j ||z_{t+j} - sg(enc(o_{t+j}))||²

with steps past the episode's end masked. The latent-forecast rung's encoder is *not* reused: it
encodes a window of H_o observations with no action input and forecasts one step, where steering
needs one observation in and T action-conditioned steps out.

Value model: V(o) in [0, 1] (a sigmoid MLP) regressing the frame's task progress, read from the
data: with a ``phase`` column (the phase tracker's, per frame) progress is (phase index + the
fraction of that phase's run elapsed) / number of phases; without one, the fraction of the episode
elapsed (time to success, for demonstrations that all succeed). Higher is closer to success.

Neither is a policy: their checkpoints cannot be gated alone (``load_checkpoint`` refuses them);
``ilgate steer`` combines them with a base policy into one that can.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from ilgate.errors import ConfigError
from ilgate.policies.base import ACTION, FeatureLayout, Stage, Stats, Timing, TrainablePolicy, vector_config
from ilgate.policies.vector_io import (
    load_native,
    make_processors,
    normalised_obs,
    observation_rows,
    save_native,
)
from ilgate.release.frames import EpisodeArrays, chunk_indices
from ilgate.verdicts import Frozen

PHASE_COLUMN = "phase"
WORLD_MODEL, VALUE = "world_model", "value"
_DERIVED = ("obs_dim", "action_dim", "n_phases")

# Batch keys.
OBS, FUTURE, FUTURE_VALID, PROGRESS = "obs", "future", "future_valid", "progress"


def mlp(d_in: int, width: int, d_out: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = d_in
    for _ in range(layers):
        mods += [nn.Linear(d, width), nn.GELU()]
        d = width
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


class WorldModelConfig(Frozen):
    obs_dim: int = Field(ge=1, description="derived: D, the normalised observation vector's width")
    action_dim: int = Field(ge=1, description="derived: A, the normalised action's width")
    horizon: int = Field(10, ge=1, description="T: steps imagined per candidate chunk (seed 002: 10)")
    latent_dim: int = Field(64, ge=1, description="width of z")
    d_model: int = Field(256, ge=1, description="width of the encoder, dynamics and decoder MLPs")
    lambda_latent: float = Field(1.0, ge=0.0, description="weight of the latent consistency term")


class ValueConfig(Frozen):
    obs_dim: int = Field(ge=1, description="derived: D")
    action_dim: int = Field(ge=1, description="derived: A (unused by the network; recorded for checks)")
    target: Literal["auto", "phases", "time"] = Field(
        "auto",
        description="progress from the phase column (phases), elapsed time (time); auto: phases when "
        "the release has a phase column, else time",
    )
    n_phases: int = Field(0, ge=0, description="derived: the task card's phases (0: target time)")
    d_model: int = Field(256, ge=1, description="width of the MLP")
    layers: int = Field(3, ge=1, description="hidden layers")


class WorldModelNet(nn.Module):
    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        self.enc = mlp(cfg.obs_dim, cfg.d_model, cfg.latent_dim)
        self.dyn = mlp(cfg.latent_dim + cfg.action_dim, cfg.d_model, cfg.latent_dim)
        self.dec = mlp(cfg.latent_dim, cfg.d_model, cfg.obs_dim)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(self.enc(obs), (self.cfg.latent_dim,))

    def rollout(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (B, D), actions (B, T', A) normalised -> latents (B, T', Z) and observations (B, T', D)
        of steps t+1 .. t+T'."""
        z = self.encode(obs)
        zs = []
        for j in range(actions.shape[1]):
            z = z + self.dyn(torch.cat([z, actions[:, j]], dim=-1))
            zs.append(z)
        latents = torch.stack(zs, dim=1)
        return latents, self.dec(latents)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        obs, future, valid = batch[OBS], batch[FUTURE], batch[FUTURE_VALID].to(batch[OBS].dtype)  # (B,T)
        latents, pred = self.rollout(obs, batch[ACTION])
        denom = valid.sum().clamp(min=1.0)
        predict = ((pred - future).pow(2).mean(-1) * valid).sum() / denom
        recon = F.mse_loss(self.dec(self.encode(obs)), obs)
        with torch.no_grad():
            target = self.encode(future.flatten(0, 1)).view_as(latents)
        latent = ((latents - target).pow(2).mean(-1) * valid).sum() / denom
        total = predict + recon + self.cfg.lambda_latent * latent
        return total, {"predict": predict.detach(), "recon": recon.detach(), "latent": latent.detach()}


class ValueNet(nn.Module):
    def __init__(self, cfg: ValueConfig):
        super().__init__()
        self.cfg = cfg
        self.net = mlp(cfg.obs_dim, cfg.d_model, 1, cfg.layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., D) normalised observations -> (...) progress in [0, 1]."""
        return torch.sigmoid(self.net(obs)).squeeze(-1)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        mse = F.mse_loss(self(batch[OBS]), batch[PROGRESS])
        return mse, {"progress": mse.detach()}


def progress_targets(data: EpisodeArrays, n_phases: int) -> np.ndarray:
    """(N,) each frame's task progress in [0, 1] (see the module doc); ``n_phases`` 0: elapsed time."""
    out = np.zeros(len(data), dtype=np.float32)
    phase = data.columns[PHASE_COLUMN][:, 0].astype(np.int64) if n_phases else None
    for s, n in zip(data.starts.tolist(), data.lengths.tolist(), strict=True):
        if phase is None:
            out[s : s + n] = np.arange(n) / max(n - 1, 1)
            continue
        p = np.clip(phase[s : s + n], 0, n_phases - 1)
        # Runs of one phase: progress moves evenly through each run.
        cuts = np.flatnonzero(np.diff(p)) + 1
        for lo, hi in zip([0, *cuts.tolist()], [*cuts.tolist(), n], strict=True):
            out[s + lo : s + hi] = (p[lo] + np.arange(hi - lo) / (hi - lo)) / n_phases
    return out


class _Source:
    """Samples of one split: ``gather(idx)`` builds the batch for frame rows ``idx``."""

    def __init__(self, n: int, gather):
        self.n, self.gather = n, gather

    def __len__(self) -> int:
        return self.n

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.gather(idx)


class PartTrainable(TrainablePolicy):
    def __init__(self, stage: PartStage, cfg: Any, layout: FeatureLayout, stats: Stats, device: str):
        self.stage, self.cfg, self.layout = stage, cfg, layout
        self.module = stage.model_cls(cfg).to(device)
        self.pre, self.post = make_processors(layout, stats)

    def normalised(self, data: EpisodeArrays) -> tuple[torch.Tensor, torch.Tensor]:
        lay = self.layout
        with torch.no_grad():
            obs = normalised_obs(
                self.pre, {k: torch.from_numpy(data.columns[k]) for k in lay.observation_keys}, lay
            )
            act = self.pre({ACTION: torch.from_numpy(data.columns[lay.action_key])})[ACTION]
        return obs.float(), act.float()

    def batches(self, data: EpisodeArrays) -> _Source:
        obs, act = self.normalised(data)
        if self.stage.name == VALUE:
            progress = torch.from_numpy(progress_targets(data, self.cfg.n_phases))
            return _Source(len(data), lambda i: {OBS: obs[i], PROGRESS: progress[i]})
        index, pad = chunk_indices(data.starts, data.lengths, self.cfg.horizon)  # a_t .. a_{t+T-1}
        future, fpad = chunk_indices(data.starts, data.lengths, self.cfg.horizon, first=1)  # o_{t+1..t+T}
        index, future = torch.from_numpy(index), torch.from_numpy(future)
        valid = torch.from_numpy(~fpad & ~pad)  # (N, T): the step lies inside the episode
        return _Source(
            len(data),
            lambda i: {OBS: obs[i], ACTION: act[index[i]], FUTURE: obs[future[i]], FUTURE_VALID: valid[i]},
        )

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        total, terms = self.module.loss(batch)
        return total, {"loss": float(total.detach()), **{f"{k}_mse": float(v) for k, v in terms.items()}}

    def inference(self):
        return self.stage.model_of(self.cfg, self.module, self.pre, self.post, self.layout)

    def save(self, folder: Path) -> None:
        save_native(folder, self.stage.name, self.cfg, self.module, self.pre, self.post)


class SteeringPart:
    """A loaded world model or value model, on raw-unit observations (what ``ilgate steer`` combines)."""

    def __init__(self, cfg: Any, module: nn.Module, pre, post, layout: FeatureLayout):
        self.cfg, self.module, self.pre, self.post, self.layout = cfg, module, pre, post, layout
        self.module.eval()

    def observations(self, frames: list[dict[str, np.ndarray]]) -> torch.Tensor:
        """(T, D) normalised observation vectors of raw-unit frames."""
        return observation_rows(self.pre, frames, self.layout).float()

    def observation_columns(self, columns: dict[str, np.ndarray]) -> torch.Tensor:
        """(N, D) normalised observation vectors of raw-unit columns (release feature -> (N, D_k))."""
        cols = {
            k: torch.from_numpy(np.asarray(columns[k], dtype=np.float32))
            for k in self.layout.observation_keys
        }
        with torch.no_grad():
            return normalised_obs(self.pre, cols, self.layout).float()

    def actions(self, raw: np.ndarray) -> torch.Tensor:
        """(..., A) raw actions -> normalised, by the processor's rule."""
        a = torch.as_tensor(np.asarray(raw, dtype=np.float32))
        with torch.no_grad():
            return self.pre({ACTION: a.reshape(-1, a.shape[-1])})[ACTION].reshape(a.shape).float()


class WorldModel(SteeringPart):
    @torch.no_grad()
    def imagine(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """obs (B, D), actions (B, T', A) normalised -> (B, T', D) predicted normalised observations."""
        return self.module.rollout(obs, actions)[1]


class ValueModel(SteeringPart):
    @torch.no_grad()
    def score(self, obs: torch.Tensor) -> torch.Tensor:
        """(..., D) normalised observations -> (...) progress."""
        return self.module(obs)


class PartStage(Stage):
    """A steering part's registry entry: trained by the same loop as a rung, never gated alone."""

    family = "ilgate.steer_part"
    train_defaults = {"lr": 1e-3, "grad_clip_norm": 1.0}

    def __init__(self, name: str, config_cls, model_cls, model_of, extra_columns: tuple[str, ...] = ()):
        self.name, self.config_cls, self.model_cls, self.model_of = name, config_cls, model_cls, model_of
        self.extra_columns = extra_columns

    def config(self, overrides: dict[str, Any], layout: FeatureLayout):
        cfg = vector_config(self.name, self.config_cls, overrides, layout, _DERIVED)
        if self.name == VALUE:
            if cfg.target == "phases" and not layout.phases:
                raise ConfigError(
                    "stage 'value': target 'phases' needs a release with a phase column and "
                    "named phases; this one has none (target = 'time')"
                )
            target = cfg.target if cfg.target != "auto" else ("phases" if layout.phases else "time")
            cfg = cfg.model_copy(
                update={"target": target, "n_phases": len(layout.phases) if target == "phases" else 0}
            )
        return cfg

    def timing(self, cfg) -> Timing:
        horizon = getattr(cfg, "horizon", 1)
        return Timing(
            n_obs_steps=1,
            chunk_size=horizon,
            n_action_steps=horizon,
            aggregation="none",
            temporal_ensemble_coeff=None,
        )

    def limitations(self, cfg) -> list[str]:
        what = (
            "an action-conditioned world model"
            if self.name == WORLD_MODEL
            else f"a progress value model (target: {cfg.target})"
        )
        return [f"{what}: a steering part for `ilgate steer`, not a policy; it cannot be gated alone"]

    def build(self, cfg, layout: FeatureLayout, stats: Stats, device: str) -> PartTrainable:
        return PartTrainable(self, cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout):  # type: ignore[override]
        cfg, module, pre, post = load_native(folder, self.name, self.config_cls, self.model_cls)
        return self.model_of(cfg, module, pre, post, layout)


WORLD_MODEL_STAGE = PartStage(WORLD_MODEL, WorldModelConfig, WorldModelNet, WorldModel)
VALUE_STAGE = PartStage(VALUE, ValueConfig, ValueNet, ValueModel, extra_columns=(PHASE_COLUMN,))
