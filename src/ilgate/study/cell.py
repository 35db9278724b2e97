"""One cell of the window study: a (stage, W, training seed) trained under a preset, scored on test.

The cell is an ordinary stage of `ilgate.policies.REGISTRY` (`window_mlp`, `window_bc` or
`latent_forecast` with n_obs_steps = W) trained by `ilgate.train.fit.fit`, the loop every stage
trains through, with the preset's settings and its validation schedule. The weights kept are
those of the best val score of the preset's monitored loss; test is scored once, on those
weights, and chooses nothing.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ilgate.errors import ConfigError, IlgateError, UsageError
from ilgate.policies import REGISTRY
from ilgate.policies.base import FeatureLayout, Stats
from ilgate.policies.checkpoint import Curve, Curves
from ilgate.policies.window_data import ACTION, NEXT_VALID, OBS_WINDOW, PAD_MASK, WindowDataset
from ilgate.policies.window_family import WindowStage, WindowTrainable
from ilgate.release.frames import EpisodeArrays
from ilgate.study.presets import ILGATE, Preset
from ilgate.train.config import TrainConfig, train_config
from ilgate.train.fit import deterministic, fit, optimizer

STAGES = ("window_mlp", "window_bc", "latent_forecast")
TERMS = ("latent_mse", "recon_mse")  # loss terms a cell reports beside the action, as the stages name them
SCORE_BATCH = 1024  # frames per forward pass when scoring the test split (memory, not results)


def window_stage(name: str) -> WindowStage:
    stage = REGISTRY.get(name)
    if not isinstance(stage, WindowStage):
        raise UsageError(f"stage {name!r} is not a window stage; the window study trains {', '.join(STAGES)}")
    return stage


def policy_overrides(stage: WindowStage, model: dict[str, Any], window: int) -> dict[str, Any]:
    """The stage's policy config overrides: its fields of ``model``, and n_obs_steps = W."""
    # One `model` dict serves every stage: each ignores the others' own fields (n_heads, latent_dim).
    known = {f for name in STAGES for f in window_stage(name).config_cls.model_fields}
    unknown = sorted(set(model) - known)
    if unknown:
        raise ConfigError(f"unknown model fields for the window study: {unknown}")
    if "n_obs_steps" in model:
        raise ConfigError(f"the window study sets n_obs_steps from --windows; drop it from the model fields "
                          f"(got n_obs_steps={model['n_obs_steps']!r})")
    return {**{k: v for k, v in model.items() if k in stage.config_cls.model_fields}, "n_obs_steps": window}


@torch.no_grad()
def score_split(policy: WindowTrainable, source: WindowDataset) -> dict[str, Any]:
    """Action MSE over every frame of ``source`` in eval mode, per dimension, normalised and raw.

    Normalised: the processor's units, what the networks are trained in (seed 000's Table 2
    units, as far as the seed says: "normalized if necessary"). Raw: prediction and target both
    taken back through the processor's own unnormaliser, so a dimension's raw MSE is its
    normalised MSE times its scale squared. The latent term is averaged over the frames that
    have a next frame (masked at an episode's last one); a term the stage lacks is None.
    """
    policy.module.eval()
    sq = sq_raw = None
    sums: dict[str, float] = {}
    counts: dict[str, float] = {}
    for lo in range(0, len(source), SCORE_BATCH):
        batch = source.batch(torch.arange(lo, min(lo + SCORE_BATCH, len(source))))
        pred = policy.module.predict(batch[OBS_WINDOW], batch[PAD_MASK])  # (B, A) normalised
        err = (pred - batch[ACTION]).pow(2).sum(dim=0)  # (A,)
        err_raw = (policy.raw_action(pred) - policy.raw_action(batch[ACTION])).pow(2).sum(dim=0)  # (A,)
        sq, sq_raw = (err, err_raw) if sq is None else (sq + err, sq_raw + err_raw)
        _, parts = policy.loss(batch)
        n_valid = float(batch[NEXT_VALID].sum())
        for name in TERMS:
            if name in parts:
                n = n_valid if name == "latent_mse" else float(len(pred))
                sums[name] = sums.get(name, 0.0) + parts[name] * n
                counts[name] = counts.get(name, 0.0) + n
    dims = (sq / len(source)).tolist()
    dims_raw = (sq_raw / len(source)).tolist()
    return {"action_mse": float(np.mean(dims)), "action_mse_dims": dims,
            "action_mse_raw": float(np.mean(dims_raw)), "action_mse_raw_dims": dims_raw,
            **{k: sums[k] / counts[k] if counts.get(k) else None for k in TERMS}}


@dataclass
class TrainedCell:
    """A trained cell: its scores (``record``, hashed into the study) and what a checkpoint needs."""

    policy: WindowTrainable
    policy_cfg: Any
    tcfg: TrainConfig
    curves: Curves
    record: dict[str, Any]
    train_s: float  # wall seconds of training (and validating), outside every hash
    score_s: float
    train_cpu_s: (
        float  # this process's CPU seconds for the same: what a shared machine's load does not inflate
    )


class _CurveLog:
    def __init__(self):
        self.data = {"train": {"step": [], "values": {}}, "val": {"step": [], "values": {}}}

    def add(self, split: str, step: int, values: dict[str, float]) -> None:
        bad = sorted(k for k, v in values.items() if not np.isfinite(v))
        if bad:
            raise IlgateError(f"training diverged at step {step}: {split} {', '.join(bad)} not finite; "
                              "lower the preset's lr")
        curve = self.data[split]
        curve["step"].append(step)
        for name, value in values.items():
            curve["values"].setdefault(name, []).append(float(value))

    def curves(self) -> Curves:
        return Curves(train=Curve(**self.data["train"]), val=Curve(**self.data["val"]))


def train_cell(name: str, window: int, seed: int, layout: FeatureLayout, stats: Stats,
               data: dict[str, EpisodeArrays], *, preset: Preset = ILGATE, steps: int | None = None,
               batch_size: int | None = None, model: dict[str, Any] | None = None) -> TrainedCell:
    """Train one (stage, W, seed) cell under ``preset`` through the training loop; score test."""
    stage = window_stage(name)
    policy_cfg = stage.config(policy_overrides(stage, {**preset.model, **(model or {})}, window), layout)
    batch = batch_size or preset.train.get("batch_size", TrainConfig.model_fields["batch_size"].default)
    n_train = int(data["train"].lengths.sum())
    total, every = preset.budget(n_train, batch, steps)
    tcfg = train_config({**preset.train, "batch_size": batch, "steps": total, "val_every": every,
                         "val_max_frames": int(data["val"].lengths.sum())},  # every val frame
                        stage.train_defaults)
    log = _CurveLog()
    started, cpu_started = time.perf_counter(), time.process_time()
    # fork_rng: the cell's seed decides init, dropout and sampling without touching the caller's RNG.
    with torch.random.fork_rng(devices=[]), deterministic(tcfg.num_threads):
        torch.manual_seed(seed)
        policy = stage.build(policy_cfg, layout, stats, tcfg.device)
        train_src, val_src = policy.batches(data["train"]), policy.batches(data["val"])
        best_val, best_step, best_state = None, 0, copy.deepcopy(policy.module.state_dict())
        last = None
        for step in fit(policy, optimizer(policy.module, tcfg), train_src, val_src, tcfg, seed,
                        schedule=preset.schedule()):
            log.add("train", step.step, step.parts)
            if step.val is not None:
                log.add("val", step.step, step.val)
            if step.improved:
                best_val, best_step = step.val, step.step
                best_state = copy.deepcopy(policy.module.state_dict())
            last = step
        policy.module.load_state_dict(best_state)
        train_s, train_cpu_s = time.perf_counter() - started, time.process_time() - cpu_started
        t0 = time.perf_counter()
        scores = score_split(policy, policy.batches(data["test"]))
        score_s = time.perf_counter() - t0
    record = {
        "preset": preset.name, "stage": name, "n_obs_steps": window, "seed": seed,
        "params": sum(p.numel() for p in policy.module.parameters()),
        "batch_size": tcfg.batch_size, "budget_steps": total, "val_every": every, "steps_run": last.step,
        "stopped_early": last.stop, "final_lr": last.lr, "monitor": preset.monitor, "best_step": best_step,
        "val_monitor": best_val[preset.monitor] if best_val else None,
        "val_action_mse": best_val["action_mse"] if best_val else None, **scores,
    }
    return TrainedCell(policy, policy_cfg, tcfg, log.curves(), record, train_s, score_s, train_cpu_s)


def train_and_score(name: str, window: int, seed: int, layout: FeatureLayout, stats: Stats,
                    data: dict[str, EpisodeArrays], **kw) -> dict[str, Any]:
    """The scores of one cell (see `train_cell`), without keeping the trained policy."""
    return train_cell(name, window, seed, layout, stats, data, **kw).record
