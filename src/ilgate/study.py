"""`ilgate study window`: test-set action MSE per observation window and stage (seed 000, Table 2).

Seed 000 claims latent forecasting keeps its error flat as the window W grows while BC
degrades. The study trains each (stage, W) cell on a frozen release's train split with the
same budget and seeds, selects weights on val only, and scores the test split in the
processor's normalised units, so cells are comparable within one release.

A cell is an ordinary stage of `ilgate.policies.REGISTRY` (`window_bc` or `latent_forecast`
with n_obs_steps = W) trained by `ilgate.train.loop.fit`, the loop every stage trains through,
with the stage's own training defaults. The study adds only what the table needs: it keeps
the weights of the best val score and scores the test split. It writes no checkpoint.
"""

from __future__ import annotations

import copy
import io
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ilgate.errors import ConfigError, UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text
from ilgate.gates.base import no_progress
from ilgate.hashing import digest, short_id
from ilgate.policies import REGISTRY
from ilgate.policies.base import FeatureLayout, Stats, TrainablePolicy
from ilgate.policies.window_data import ACTION, NEXT_VALID, WindowDataset
from ilgate.policies.window_family import WindowStage
from ilgate.processor import lerobot_stats, load_processor
from ilgate.release.frames import EpisodeArrays
from ilgate.release.freeze import load_release
from ilgate.train.config import train_config
from ilgate.train.loop import deterministic, fit, layout_for, optimizer, split_frames
from ilgate.workspace import Workspace

STAGES = ("window_bc", "latent_forecast")
# How the seed's Table 2 names the two columns.
COLUMN = {"latent_forecast": "Our Policy (latent forecast)", "window_bc": "BC (window)"}
TERMS = ("action_mse", "latent_mse", "recon_mse")  # the loss terms a cell reports, as the stages name them
SCORE_BATCH = 1024  # frames per forward pass when scoring the test split (memory, not results)


def _release_and_processor(ws: Workspace, release_id: str, processor_id: str | None):
    release, root = load_release(ws, release_id)
    if processor_id is None:
        matching = [pid for pid in ws.manifest_ids("processors")
                    if load_processor(ws, pid).release_id == release.release_id]
        if not matching:
            raise UsageError(f"no processor frozen for {release.release_id}; run "
                             f"`ilgate freeze-processor --release {release.release_id}` or pass --processor")
        processor_id = matching[0]
    proc = load_processor(ws, processor_id)
    if proc.release_id != release.release_id:
        raise UsageError(f"processor {proc.processor_id} belongs to {proc.release_id}, not {release.release_id}")
    return release, root, proc


def _splits(release, root, layout: FeatureLayout) -> tuple[dict[str, EpisodeArrays], str]:
    """train / val / test frames, and which split chooses the weights."""
    data = {split: split_frames(release, root, layout, split) for split in ("train", "val", "test")}
    for split in ("train", "test"):
        if data[split] is None:
            raise UsageError(f"release {release.release_id} has an empty {split} split")
    if data["val"] is None:  # weights are then chosen on train: said in the table, never on test
        data["val"] = data["train"]
        return data, "train (the release has no val split)"
    return data, "val"


def _policy_overrides(stage: WindowStage, model: dict[str, Any], window: int) -> dict[str, Any]:
    """The stage's policy config overrides: its fields of ``model``, and n_obs_steps = W."""
    # One `model` dict serves both stages: window_bc ignores the latent-only fields.
    known = {f for name in STAGES for f in _window_stage(name).config_cls.model_fields}
    unknown = sorted(set(model) - known)
    if unknown:
        raise ConfigError(f"unknown model fields for the window study: {unknown}")
    if "n_obs_steps" in model:
        raise ConfigError(f"the window study sets n_obs_steps from --windows; drop it from the model fields "
                          f"(got n_obs_steps={model['n_obs_steps']!r})")
    return {**{k: v for k, v in model.items() if k in stage.config_cls.model_fields}, "n_obs_steps": window}


def _window_stage(name: str) -> WindowStage:
    stage = REGISTRY[name]
    if not isinstance(stage, WindowStage):
        raise UsageError(f"stage {name!r} is not a window stage; the window study trains {', '.join(STAGES)}")
    return stage


@torch.no_grad()
def score_split(policy: TrainablePolicy, source: WindowDataset) -> dict[str, float | None]:
    """Mean of each loss term over every frame of ``source``, in eval mode.

    The latent term is averaged over the frames that have a next frame (it is masked at an
    episode's last one); a term the stage does not have comes back as None.
    """
    policy.module.eval()
    sums: dict[str, float] = {}
    counts: dict[str, float] = {}
    for lo in range(0, len(source), SCORE_BATCH):
        batch = source.batch(torch.arange(lo, min(lo + SCORE_BATCH, len(source))))
        _, parts = policy.loss(batch)
        n_valid = float(batch[NEXT_VALID].sum())
        for name in TERMS:
            if name in parts:
                n = n_valid if name == "latent_mse" else float(len(batch[ACTION]))
                sums[name] = sums.get(name, 0.0) + parts[name] * n
                counts[name] = counts.get(name, 0.0) + n
    return {k: sums[k] / counts[k] if counts.get(k) else None for k in TERMS}


def train_and_score(name: str, window: int, seed: int, layout: FeatureLayout, stats: Stats,
                    data: dict[str, EpisodeArrays], *, steps: int, batch_size: int,
                    model: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train one (stage, W, seed) cell through the training loop; score it on the test split.

    The reported weights are those with the lowest *val* action MSE among the loop's
    validations (every steps // 10 steps and at the last): the seed's early stopping, without
    letting test choose anything. Scores are in the processor's normalised units.
    """
    stage = _window_stage(name)
    policy_cfg = stage.config(_policy_overrides(stage, model or {}, window), layout)
    tcfg = train_config({"steps": steps, "batch_size": batch_size, "val_every": max(steps // 10, 1),
                         "val_max_frames": len(data["val"])}, stage.train_defaults)  # every val frame
    # fork_rng: the cell's seed decides init, dropout and sampling without touching the caller's RNG.
    with torch.random.fork_rng(devices=[]), deterministic(tcfg.num_threads):
        torch.manual_seed(seed)
        policy = stage.build(policy_cfg, layout, stats, tcfg.device)
        train_src, val_src = policy.batches(data["train"]), policy.batches(data["val"])
        best_score, best_step, best_state = float("inf"), 0, copy.deepcopy(policy.module.state_dict())
        for step in fit(policy, optimizer(policy.module, tcfg), train_src, val_src, tcfg, seed):
            if step.val is not None and step.val["action_mse"] < best_score:
                best_score, best_step = step.val["action_mse"], step.step
                best_state = copy.deepcopy(policy.module.state_dict())
        policy.module.load_state_dict(best_state)
        scores = score_split(policy, policy.batches(data["test"]))
    return {"stage": name, "n_obs_steps": window, "seed": seed, "steps": steps, "best_step": best_step,
            "val_action_mse": best_score, **scores}


def run_window_study(ws: Workspace, release_id: str, windows: Sequence[int], stages: Sequence[str], *,
                     processor_id: str | None = None, steps: int = 600, seeds: Sequence[int] = (0,),
                     batch_size: int = 64, model: dict | None = None, progress=None) -> dict[str, Any]:
    """Train and score every (stage, window, seed) cell; write the table, plot and JSON."""
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise UsageError(f"unknown study stage(s) {', '.join(bad)}; choose from {', '.join(STAGES)}")
    if not windows or any(w < 1 for w in windows):
        raise UsageError(f"windows must be positive integers, got {list(windows)}")
    release, root, proc = _release_and_processor(ws, release_id, processor_id)
    layout = layout_for(release, proc)
    data, selection = _splits(release, root, layout)
    stats = lerobot_stats(proc)
    cells = []
    total = len(stages) * len(windows) * len(seeds)
    with (progress or no_progress)(f"window study on {release.release_id}", total) as advance:
        for stage in stages:
            for w in windows:
                for seed in seeds:
                    cells.append(train_and_score(stage, w, seed, layout, stats, data, steps=steps,
                                                 batch_size=batch_size, model=model))
                    advance(1)
    table = _table(cells, stages, windows)
    content = {"release_id": release.release_id, "processor_id": proc.processor_id, "task": release.task_card.task,
               "windows": list(windows), "stages": list(stages), "seeds": list(seeds), "steps": steps,
               "batch_size": batch_size, "model": model or {}, "selection": selection,
               "cells": cells, "table": table}
    study_id = short_id("study", digest(content))
    out_dir = ws.reports / study_id
    atomic_write_json(out_dir / "study.json", {"study_id": study_id, "digest": digest(content), **content})
    atomic_write_text(out_dir / "study.md", _markdown(content, study_id))
    atomic_write_bytes(out_dir / "study.png", _plot(content))
    return {"study_id": study_id, "path": str(out_dir), **content}


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _table(cells: list[dict], stages: Sequence[str], windows: Sequence[int]) -> list[dict]:
    rows = []
    for w in windows:
        row: dict[str, Any] = {"window": w}
        for stage in stages:
            mine = [c for c in cells if c["stage"] == stage and c["n_obs_steps"] == w]
            row[stage] = {k: _mean([c[k] for c in mine]) for k in ("action_mse", "latent_mse", "recon_mse")}
            row[stage]["action_mse_std"] = float(np.std([c["action_mse"] for c in mine])) if len(mine) > 1 else None
        rows.append(row)
    return rows


def _fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.4f}"


def _markdown(content: dict, study_id: str) -> str:
    stages = content["stages"]
    head = ["Window", *[COLUMN[s] for s in stages]]
    if "latent_forecast" in stages:
        head += ["latent-prediction MSE", "reconstruction MSE"]
    lines = [f"# Window study {study_id} — {content['task']} ({content['release_id']})", "",
             "Test-set action MSE (normalised units; lower is better), in the layout of seed 000's Table 2. "
             f"Budget {content['steps']} steps, batch {content['batch_size']}, seeds {content['seeds']}; "
             f"weights chosen on {content['selection']}, never on test.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in content["table"]:
        cols = [str(row["window"]), *[_fmt(row[s]["action_mse"]) for s in stages]]
        if "latent_forecast" in stages:
            cols += [_fmt(row["latent_forecast"]["latent_mse"]), _fmt(row["latent_forecast"]["recon_mse"])]
        lines.append("| " + " | ".join(cols) + " |")
    lines += ["", _verdict(content)]
    return "\n".join(lines) + "\n"


def _verdict(content: dict) -> str:
    """Does seed 000's claim hold here? Flat = within 10 % of its W=min value at W=max."""
    if len(content["windows"]) < 2:
        return "One window only: no trend to read."
    parts = []
    first, last = content["table"][0], content["table"][-1]
    for stage in content["stages"]:
        a, b = first[stage]["action_mse"], last[stage]["action_mse"]
        change = (b - a) / a if a else 0.0
        trend = "flat" if abs(change) <= 0.10 else ("degrades" if change > 0 else "improves")
        parts.append(f"{stage} {trend} ({change:+.0%} from W={first['window']} to W={last['window']})")
    return "Trend: " + "; ".join(parts) + "."


def _plot(content: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=110)
    for stage in content["stages"]:
        ys = [row[stage]["action_mse"] for row in content["table"]]
        ax.plot(content["windows"], ys, marker="o", label=COLUMN[stage])
    ax.set_xscale("log", base=2)
    ax.set_xticks(content["windows"], [str(w) for w in content["windows"]])
    ax.set_xlabel("observation window W (frames)")
    ax.set_ylabel("test action MSE (normalised)")
    ax.set_title(f"window study — {content['task']}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})  # no version/time stamp in the bytes
    plt.close(fig)
    return buf.getvalue()


def parse_ints(text: str, what: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} must be comma-separated integers, got {text!r}") from None
