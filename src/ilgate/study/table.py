"""The study's table: cells grouped by (preset, stage) column and window, with their intervals.

- Test action MSE across training seeds: mean and 95 % Student-t interval (`t_interval`), in
  the processor's normalised units and in raw action units, overall, per action dimension, and
  split into the arm (every dimension but the gripper) and the gripper, whose ±1 switches
  dominate a mean.
- Closed-loop success: every training seed's checkpoint rolled out on the same evaluation
  seeds; k successes of n = seeds × episodes rollouts with a 95 % Wilson interval. The Wilson
  interval treats the n rollouts as independent, so it does not widen for the variance between
  training seeds; the per-seed rates stand beside it.
- A disagreement: at one window, a column with the lower mean MSE has the lower success.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ilgate.statistics import t_interval, wilson

GRIPPER = "gripper"  # an action dimension whose name contains this is the gripper


def column_id(preset: str, stage: str) -> str:
    return f"{preset}/{stage}"


def interval(values: Sequence[float | None]) -> dict[str, Any] | None:
    """{mean, ci_low, ci_high, n} over the values present; no interval below two values."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return None
    mean, lo, hi = t_interval(vals)
    return {"mean": mean, "ci_low": lo if len(vals) > 1 else None, "ci_high": hi if len(vals) > 1 else None,
            "n": len(vals)}


def gripper_dims(names: Sequence[str] | None, action_dim: int) -> list[int]:
    if not names or len(names) != action_dim:
        return []
    return [i for i, n in enumerate(names) if GRIPPER in n.lower()]


def _split_dims(dims: list[float], grip: list[int]) -> tuple[float, float | None]:
    arm = [v for i, v in enumerate(dims) if i not in grip]
    return (float(np.mean(arm)) if arm else float("nan"),
            float(np.mean([dims[i] for i in grip])) if grip else None)


def summarise(cells: list[dict], names: Sequence[str] | None) -> dict[str, Any]:
    """One (column, W) entry of the table from its training seeds' cells."""
    A = len(cells[0]["action_mse_dims"])
    grip = gripper_dims(names, A)
    out: dict[str, Any] = {"seeds": [c["seed"] for c in cells], "params": cells[0]["params"],
                           "monitor": cells[0]["monitor"]}
    for unit, key in (("norm", "action_mse_dims"), ("raw", "action_mse_raw_dims")):
        suffix = "" if unit == "norm" else "_raw"
        per_seed = [_split_dims(c[key], grip) for c in cells]
        out[f"action_mse{suffix}"] = interval([c[f"action_mse{suffix}"] for c in cells])
        out[f"arm_mse{suffix}"] = interval([a for a, _ in per_seed])
        out[f"gripper_mse{suffix}"] = interval([g for _, g in per_seed])
        out[f"dims{suffix}"] = [float(np.mean([c[key][i] for c in cells])) for i in range(A)]
    for term in ("latent_mse", "recon_mse", "val_monitor"):
        out[term] = interval([c[term] for c in cells])
    out["best_step"] = [c["best_step"] for c in cells]
    out["steps_run"] = [c["steps_run"] for c in cells]
    out["stopped_early"] = sum(bool(c["stopped_early"]) for c in cells)
    out["success"] = _success([c.get("closed_loop") for c in cells])
    return out


def _success(runs: list[dict | None]) -> dict[str, Any] | None:
    if not runs or any(r is None for r in runs):
        return None
    skipped = [r["skipped"] for r in runs if r["skipped"]]
    if skipped:
        return {"skipped": skipped[0]}
    k = sum(sum(r["successes"]) for r in runs)
    n = sum(len(r["successes"]) for r in runs)
    lo, hi = wilson(k, n)
    return {
        "skipped": None,
        "successes": k,
        "episodes": n,
        "rate": k / n if n else None,
        "ci_low": lo,
        "ci_high": hi,
        "per_seed": [sum(r["successes"]) / len(r["successes"]) if r["successes"] else None for r in runs],
        "eval_seeds": runs[0]["seeds"],
    }


def build_table(cells: list[dict], columns: Sequence[str], windows: Sequence[int],
                names: Sequence[str] | None) -> list[dict]:
    rows = []
    for w in windows:
        row: dict[str, Any] = {"window": w, "cells": {}}
        for col in columns:
            mine = [c for c in cells if column_id(c["preset"], c["stage"]) == col and c["n_obs_steps"] == w]
            if mine:
                row["cells"][col] = summarise(mine, names)
        row["disagreements"] = disagreements(row["cells"])
        rows.append(row)
    return rows


def separate(a: dict | None, b: dict | None, low: str = "ci_low", high: str = "ci_high") -> bool:
    """The two intervals do not overlap."""
    if not a or not b or a.get(low) is None or b.get(low) is None:
        return False
    return a[high] < b[low] or b[high] < a[low]


def disagreements(entries: dict[str, dict]) -> list[dict[str, Any]]:
    """Pairs of columns at one window where the lower MSE comes with the lower success."""
    found = []
    cols = [c for c, e in entries.items() if e["success"] and not e["success"].get("skipped")]
    for i, a in enumerate(cols):
        for b in cols[i + 1:]:
            ea, eb = entries[a], entries[b]
            if ea["action_mse"]["mean"] > eb["action_mse"]["mean"]:
                a, b, ea, eb = b, a, eb, ea  # a: the lower MSE
            if ea["success"]["rate"] < eb["success"]["rate"]:
                found.append({"lower_mse": a, "higher_success": b,
                              "mse_separate": separate(ea["action_mse"], eb["action_mse"]),
                              "success_separate": separate(ea["success"], eb["success"])})
    return found


def change(table: list[dict], col: str) -> float | None:
    """Relative change of a column's mean MSE from the first window to the last."""
    first, last = table[0]["cells"].get(col), table[-1]["cells"].get(col)
    if not first or not last or not first["action_mse"]["mean"]:
        return None
    return (last["action_mse"]["mean"] - first["action_mse"]["mean"]) / first["action_mse"]["mean"]


def trend(x: float | None) -> str:
    """Flat = within 10 % of its first-window value at the last window."""
    if x is None:
        return "—"
    return "flat" if abs(x) <= 0.10 else ("degrades" if x > 0 else "improves")
