"""`ilgate study window`: test-set action MSE per observation window and stage (seed 000, Table 2).

Seed 000 claims latent forecasting keeps its error flat as the window W grows while BC
degrades. The study trains each (stage, W) cell on a frozen release's train split with the
same budget and seeds, selects weights on val only, and scores the test split in the
processor's normalised units, so cells are comparable within one release.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.errors import UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text
from ilgate.hashing import digest, short_id
from ilgate.policies.window_data import train_and_score
from ilgate.processor import load_processor, normalize
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release
from ilgate.workspace import Workspace

STAGES = ("window_bc", "latent_forecast")
# How the seed's Table 2 names the two columns.
COLUMN = {"latent_forecast": "Our Policy (latent forecast)", "window_bc": "BC (window)"}


def _episodes(ws: Workspace, release_id: str, processor_id: str | None) -> tuple[Any, Any, dict[str, list]]:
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
    out: dict[str, list] = {}
    for split in ("train", "val", "test"):
        ids = release.split_episodes(split)
        if not ids:
            if split == "val":  # fall back to selecting on train: stated in the table's notes
                out[split] = []
                continue
            raise UsageError(f"release {release.release_id} has an empty {split} split")
        frames = read_frames(root, [*proc.observation_keys, proc.action_key], ids)
        eps = []
        for e in ids:
            obs = np.concatenate([normalize(proc, k, frames.episode(e)[k]) for k in proc.observation_keys], axis=1)
            act = normalize(proc, proc.action_key, frames.episode(e)[proc.action_key])
            eps.append((obs.astype(np.float32), act.astype(np.float32)))  # (T, D), (T, A)
        out[split] = eps
    out["selection"] = "val"
    if not out["val"]:  # weights are then chosen on train: said in the table, never on test
        out["val"] = out["train"]
        out["selection"] = "train (the release has no val split)"
    return release, proc, out


def run_window_study(ws: Workspace, release_id: str, windows: Sequence[int], stages: Sequence[str], *,
                     processor_id: str | None = None, steps: int = 600, seeds: Sequence[int] = (0,),
                     batch_size: int = 64, model: dict | None = None, progress=None) -> dict[str, Any]:
    """Train and score every (stage, window, seed) cell; write the table, plot and JSON."""
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise UsageError(f"unknown study stage(s) {', '.join(bad)}; choose from {', '.join(STAGES)}")
    if not windows or any(w < 1 for w in windows):
        raise UsageError(f"windows must be positive integers, got {list(windows)}")
    release, proc, eps = _episodes(ws, release_id, processor_id)
    import torch

    from ilgate.gates.base import no_progress

    torch.set_num_threads(1)  # tiny models: a second OpenMP thread only contends (see train.num_threads)
    cells = []
    total = len(stages) * len(windows) * len(seeds)
    with (progress or no_progress)(f"window study on {release.release_id}", total) as advance:
        for stage in stages:
            for w in windows:
                for seed in seeds:
                    cells.append(train_and_score(stage, eps["train"], eps["val"], eps["test"], w, steps, seed,
                                                 batch_size=batch_size, model=model))
                    advance(1)
    table = _table(cells, stages, windows)
    content = {"release_id": release.release_id, "processor_id": proc.processor_id, "task": release.task_card.task,
               "windows": list(windows), "stages": list(stages), "seeds": list(seeds), "steps": steps,
               "batch_size": batch_size, "model": model or {}, "selection": eps["selection"],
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


def study_dir(ws: Workspace, study_id: str) -> Path:
    return ws.reports / study_id
