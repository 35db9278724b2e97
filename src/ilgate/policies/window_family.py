"""The window rungs — `window_mlp`, `window_bc` and `latent_forecast` — behind the same policy
interface as ACT.

The networks (`window_mlp.py`, `window_bc.py`, `latent_forecast.py`) are pure torch on normalised
tensors. This module gives them what the ACT rungs get from lerobot: the same processor
normalisation (lerobot's Normalizer/Unnormalizer steps fed the processor's train-only
statistics, saved beside the weights as JSON + safetensors), the loop's batches, and raw-unit
`predict_chunk` / `select_action`. The observation vector is the processor's `observation_keys`
concatenated in order, each normalised by its own rule. They predict one action per step: K = H_e = 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel

from ilgate.errors import ConfigError
from ilgate.policies.base import (
    ACTION,
    FeatureLayout,
    InferencePolicy,
    Stage,
    Stats,
    Timing,
    TrainablePolicy,
    pipeline_stats,
    vector_config,
)
from ilgate.policies.latent_forecast import LatentForecast, LatentForecastConfig
from ilgate.policies.vector_io import (
    load_native,
    make_processors,
    normalised_obs,
    observation_rows,
    save_native,
)
from ilgate.policies.window_bc import WindowBC, WindowBCConfig
from ilgate.policies.window_data import WindowDataset, window_from_history
from ilgate.policies.window_mlp import WindowMLP, WindowMLPConfig
from ilgate.release.frames import EpisodeArrays

# Fixed by the data, never by a config file.
_DERIVED = ("obs_dim", "action_dim")

class WindowTrainable(TrainablePolicy):
    def __init__(self, stage: WindowStage, cfg: BaseModel, layout: FeatureLayout, stats: Stats, device: str):
        self.stage, self.cfg, self.layout, self.device = stage, cfg, layout, device
        self.module = stage.model_cls(cfg).to(device)
        self.pre, self.post = make_processors(layout, stats)

    def batches(self, data: EpisodeArrays) -> WindowDataset:
        lay = self.layout
        cols = {k: torch.from_numpy(data.columns[k]) for k in [*lay.observation_keys, lay.action_key]}
        with torch.no_grad():
            obs = normalised_obs(self.pre, {k: cols[k] for k in lay.observation_keys}, lay).numpy()  # (N, D)
            act = self.pre({ACTION: cols[lay.action_key]})[ACTION].numpy()  # (N, A)
        bounds = list(zip(data.starts.tolist(), (data.starts + data.lengths).tolist(), strict=True))
        return WindowDataset([(obs[a:b], act[a:b]) for a, b in bounds], self.cfg.n_obs_steps)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        total, terms = self.module.loss(batch)
        return total, {"loss": float(total.detach()), **{f"{k}_mse": float(v) for k, v in terms.items()}}

    def inference(self) -> WindowInference:
        return WindowInference(self.cfg, self.module, self.pre, self.post, self.layout)

    @torch.no_grad()
    def raw_action(self, action: torch.Tensor) -> torch.Tensor:
        """(B, A) normalised actions -> (B, A) in the release's units, by the processor's own rule."""
        return self.post(action)

    def save(self, folder: Path) -> None:
        save_native(folder, self.stage.name, self.cfg, self.module, self.pre, self.post)


class WindowInference(InferencePolicy):
    def __init__(self, cfg: BaseModel, module: torch.nn.Module, pre, post, layout: FeatureLayout):
        self.cfg, self.module, self.pre, self.post, self.layout = cfg, module, pre, post, layout
        self.module.eval()
        self.reset()

    @classmethod
    def from_folder(cls, stage: WindowStage, folder: Path, layout: FeatureLayout) -> WindowInference:
        return cls(*load_native(folder, stage.name, stage.config_cls, stage.model_cls), layout)

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        return pipeline_stats((self.pre, self.post), self.layout)

    def reset(self) -> None:
        self._history: list[dict[str, np.ndarray]] = []

    @torch.no_grad()
    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        if not history:
            raise ConfigError("predict_chunk needs at least one observation in history")
        W, lay = self.cfg.n_obs_steps, self.layout
        # Only the episode's first frame (the start padding) and its last W frames matter.
        frames = history if len(history) <= W else history[-W:]
        obs = observation_rows(self.pre, frames, lay).numpy()  # (L, D)
        window, pad = window_from_history(obs, W)  # (W, D), (W,)
        action = self.module.predict(torch.from_numpy(window)[None], torch.from_numpy(pad)[None])  # (1, A)
        return self.post(action).numpy()  # (K=1, A) raw units

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._history.append(obs)
        if len(self._history) > self.cfg.n_obs_steps:
            # Keep the window only: the start padding was the first frame, which has now left it.
            self._history = self._history[-self.cfg.n_obs_steps:]
        return self.predict_chunk(self._history)[0]  # (A,)


class WindowStage(Stage):
    family = "ilgate.window"
    # lr 1e-3 is ilgate's choice for its short fixed CPU budgets (hundreds to a few thousand steps),
    # not seed 000's: the seed (§4.1, Table 1) trains with AdamW at lr 1e-4, weight decay 1e-5,
    # batch 32, a plateau scheduler and early stopping on val over up to 100 epochs — the window
    # study's `--preset seed000`. The gradient clip at 1.0 is the seed's.
    train_defaults = {"lr": 1e-3, "grad_clip_norm": 1.0}

    def __init__(self, name: str, config_cls: type[BaseModel], model_cls: type[torch.nn.Module]):
        self.name, self.config_cls, self.model_cls = name, config_cls, model_cls

    def config(self, overrides: dict[str, Any], layout: FeatureLayout) -> BaseModel:
        return vector_config(self.name, self.config_cls, overrides, layout, _DERIVED)

    def timing(self, cfg: BaseModel) -> Timing:
        return Timing(n_obs_steps=cfg.n_obs_steps, chunk_size=1, n_action_steps=1,
                      aggregation="none", temporal_ensemble_coeff=None)

    def limitations(self, cfg: BaseModel) -> list[str]:
        return ["predicts one action per step (chunk_size = n_action_steps = 1)"]

    def build(self, cfg: BaseModel, layout: FeatureLayout, stats: Stats, device: str) -> WindowTrainable:
        return WindowTrainable(self, cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout) -> WindowInference:
        return WindowInference.from_folder(self, folder, layout)


WINDOW_MLP = WindowStage("window_mlp", WindowMLPConfig, WindowMLP)
WINDOW_BC = WindowStage("window_bc", WindowBCConfig, WindowBC)
LATENT_FORECAST = WindowStage("latent_forecast", LatentForecastConfig, LatentForecast)
