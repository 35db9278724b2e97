"""`ilgate study window`: run every (preset, stage, W, training seed) cell, write the report.

Inputs are a frozen release and its processor. The splits are the release's own episode-level
ones; the study refuses a release without a val split (weights are chosen on val and never on
train or test). Everything in study.json but ``timings`` is hashed into the study id, so the same
inputs on the same code give the same id; wall times sit outside the hash.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from ilgate.errors import SplitError, UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text
from ilgate.gates.base import ProgressFactory, no_progress
from ilgate.hashing import digest, short_id
from ilgate.parallel import SERIAL, Parallel
from ilgate.processor import lerobot_stats, load_processor
from ilgate.release.frames import EpisodeArrays
from ilgate.release.freeze import load_release
from ilgate.study.cell import STAGES, train_cell
from ilgate.study.closed_loop import bias_epochs, closed_loop, simulation_options, write_cell_checkpoint
from ilgate.study.presets import preset
from ilgate.study.report import markdown, plot
from ilgate.study.table import build_table, column_id
from ilgate.train.loop import layout_for, split_frames
from ilgate.workspace import Workspace


def release_and_processor(ws: Workspace, release_id: str, processor_id: str | None):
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
        raise UsageError(
            f"processor {proc.processor_id} belongs to {proc.release_id}, not {release.release_id}"
        )
    return release, root, proc


def study_splits(release, root, layout) -> dict[str, EpisodeArrays]:
    """train / val / test frames; every one must hold episodes."""
    data = {split: split_frames(release, root, layout, split) for split in ("train", "val", "test")}
    for split, why in (("train", "trains every cell"), ("val", "chooses every cell's weights"),
                       ("test", "scores every cell")):
        if data[split] is None:
            raise SplitError(
                f"release {release.release_id} has an empty {split} split, and the window study's "
                f"{split} split {why}; freeze the release with one (freeze-dataset --val/--test)"
            )
    return data  # type: ignore[return-value]


def run_window_study(
    ws: Workspace,
    release_id: str,
    windows: Sequence[int],
    stages: Sequence[str] = STAGES,
    *,
    processor_id: str | None = None,
    presets: Sequence[str] = ("ilgate",),
    steps: int | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    batch_size: int | None = None,
    model: dict | None = None,
    episodes: int | None = 0,
    horizon: int | None = None,
    progress: ProgressFactory | None = None,
    parallel: Parallel = SERIAL,
) -> dict[str, Any]:
    """Train, score and (episodes > 0, or None for the gate file's count) roll out every cell.

    steps replaces a preset's fixed budget and caps an epoch budget; batch_size replaces the
    preset's. Returns study.json's content with ``study_id`` and ``path``.
    """
    bad = [s for s in stages if s not in STAGES]
    if bad or not stages:
        raise UsageError(
            f"unknown study stage(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(STAGES)}"
        )
    if not windows or any(w < 1 for w in windows):
        raise UsageError(f"windows must be positive integers, got {list(windows)}")
    if not seeds:
        raise UsageError("the study needs at least one training seed (--seeds)")
    for name, value in (("--steps", steps), ("--batch-size", batch_size), ("--horizon", horizon)):
        if value is not None and value < 1:
            raise UsageError(f"{name} must be >= 1, got {value}")
    recipes = [preset(p) for p in presets]
    release, root, proc = release_and_processor(ws, release_id, processor_id)
    layout = layout_for(release, proc)
    data = study_splits(release, root, layout)
    stats = lerobot_stats(proc)
    sim = simulation_options(ws, episodes, horizon) if episodes != 0 else None
    if sim is not None and sim.episodes < 1:
        raise UsageError(f"--episodes must be >= 0, got {sim.episodes}")
    columns = [column_id(p.name, s) for p in recipes for s in stages]
    cells, timings = [], []
    total = len(columns) * len(windows) * len(seeds)
    with (progress or no_progress)(f"window study on {release.release_id}", total) as advance:
        for recipe in recipes:
            for stage in stages:
                for w in windows:
                    for seed in seeds:
                        cell = train_cell(stage, w, seed, layout, stats, data, preset=recipe, steps=steps,
                                          batch_size=batch_size, model=model)
                        rollout_s = None
                        if sim is not None:
                            t0 = time.perf_counter()
                            manifest = write_cell_checkpoint(ws, cell, release, proc, layout)
                            cell.record["closed_loop"] = closed_loop(
                                ws, manifest.checkpoint_id, release, root, proc, sim, parallel
                            )
                            rollout_s = time.perf_counter() - t0
                        cells.append(cell.record)
                        timings.append(
                            {
                                "column": column_id(recipe.name, stage),
                                "n_obs_steps": w,
                                "seed": seed,
                                "train_s": cell.train_s,
                                "train_cpu_s": cell.train_cpu_s,
                                "score_s": cell.score_s,
                                "rollout_s": rollout_s,
                                "steps_run": cell.record["steps_run"],
                            }
                        )
                        advance(1)
    card = release.task_card
    content = {
        "release_id": release.release_id,
        "processor_id": proc.processor_id,
        "task": card.task,
        "action_names": list(card.action_names),
        "action_units": card.action_units,
        "windows": list(windows),
        "stages": list(stages),
        "presets": [p.name for p in recipes],
        "preset_settings": {p.name: p.model_dump(mode="json") for p in recipes},
        "columns": columns,
        "seeds": list(seeds),
        "steps": steps,
        "batch_size": batch_size,
        "model": model or {},
        "splits": {k: {"episodes": len(v.lengths), "frames": int(v.lengths.sum())} for k, v in data.items()},
        "selection": "val",
        "closed_loop": {**sim.model_dump(mode="json"), **bias_epochs(release, sim)}
        if sim is not None
        else None,
        "cells": cells,
        "table": build_table(cells, columns, windows, list(card.action_names)),
    }
    study_id = short_id("study", digest(content))
    out_dir = ws.reports / study_id
    atomic_write_json(out_dir / "study.json", {"study_id": study_id, "digest": digest(content), **content,
                                               "timings": timings})
    atomic_write_text(out_dir / "study.md", markdown(content, study_id) + timing_markdown(timings, columns))
    atomic_write_bytes(out_dir / "study.png", plot(content))
    return {"study_id": study_id, "path": str(out_dir), **content, "timings": timings}


def timing_markdown(timings: list[dict], columns: Sequence[str]) -> str:
    """Wall seconds per cell on this machine (not hashed: they vary run to run), and the training's CPU
    seconds, which a busy shared machine does not inflate (one training thread)."""
    lines = [
        "## Wall time per cell (this machine; not part of the study id)",
        "",
        "| column | W | seeds | train s (mean) | train CPU s | steps run (mean) | score s | checkpoint + "
        "rollouts s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted(
        {(t["column"], t["n_obs_steps"]) for t in timings}, key=lambda k: (columns.index(k[0]), k[1])
    )
    for col, w in keys:
        mine = [t for t in timings if t["column"] == col and t["n_obs_steps"] == w]
        mean = lambda k, mine=mine: sum(t[k] for t in mine) / len(mine)  # noqa: E731
        roll = f"{mean('rollout_s'):.1f}" if mine[0]["rollout_s"] is not None else "—"
        lines.append(f"| {col} | {w} | {len(mine)} | {mean('train_s'):.1f} | {mean('train_cpu_s'):.1f} | "
                     f"{mean('steps_run'):.0f} | "
                     f"{mean('score_s'):.2f} | {roll} |")
    total = sum(t["train_s"] + t["score_s"] + (t["rollout_s"] or 0.0) for t in timings)
    return "\n".join(lines + ["", f"Total: {total:.0f} s over {len(timings)} cells.", ""])
