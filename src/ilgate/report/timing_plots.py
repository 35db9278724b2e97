"""Figures of the timing gates (sequence_replay, delay_drop, shadow, hardware_card).

Each function takes a gate result as a dict (``GateResult.model_dump(mode="json")``) and returns
``(title, svg)`` figures, tolerating an empty or skipped result; ``ilgate.report.plots`` merges
``TIMING_PLOTS`` into its ``GATE_PLOTS``. The SVG helpers are plots.py's, so the output is
byte-stable like every other figure of the report.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ilgate.report.plots import BASELINE, CANDIDATE, EXPERT, Figure, _figure, _svg


def _steps(ax, hist: dict[str, Any], label: str, color: str, scale: float = 1.0) -> bool:
    edges, counts = hist.get("edges") or [], hist.get("counts") or []
    if not counts or not sum(counts):
        return False
    e = np.asarray(edges) * scale
    ax.stairs(np.asarray(counts), e, label=label, color=color, lw=1.4)
    return True


# ---- sequence_replay ------------------------------------------------------------------------
def sequence_replay_figures(result: dict[str, Any]) -> list[Figure]:
    d = result.get("details") or {}
    figs: list[Figure] = []
    jumps = d.get("jump_histogram") or {}
    if jumps:
        fig, ax = _figure(6.4, 2.4)
        ax = ax[0, 0]
        drawn = _steps(ax, jumps.get("boundary", {}), "across a chunk boundary", CANDIDATE)
        drawn |= _steps(ax, jumps.get("within", {}), "within a chunk", EXPERT)
        if drawn:
            ax.set_xlabel("|a_t - a_(t-1)| (pose part, normalised OSC)")
            ax.set_ylabel("tick pairs")
            ax.legend(fontsize=7)
            figs.append(("Action jump at chunk boundaries vs within chunks (test windows)", _svg(fig)))
    age = d.get("age_histogram")
    if age and sum(age.get("counts") or []):
        fig, ax = _figure(6.4, 2.2)
        _steps(ax[0, 0], age, "executed actions", CANDIDATE, scale=1000.0)
        ax[0, 0].set_xlabel("action age (ms, sim clock)")
        ax[0, 0].set_ylabel("ticks")
        figs.append(("Action age on replay", _svg(fig)))
    trace = d.get("trace")
    if trace and trace.get("executed"):
        ex, exp = np.asarray(trace["executed"]), np.asarray(trace["expert"])  # (T, A)
        t = np.asarray(trace["tick"])
        chunk = trace.get("chunk") or []
        bounds = [t[i] for i in range(1, len(chunk)) if chunk[i] is not None and chunk[i] != chunk[i - 1]]
        dims = [(0, "dx"), (1, "dy"), (2, "dz"), (6, "gripper")]
        fig, axes = _figure(8.0, 3.2, 2, 2, sharex=True)
        for ax, (i, name) in zip(axes.flat, dims):
            if i >= ex.shape[1]:
                ax.axis("off")
                continue
            for b in bounds:
                ax.axvline(b, color="#bbbbbb", lw=0.5)
            ax.plot(t, exp[:, i], color=EXPERT, lw=1.2, label="expert")
            ax.plot(t, ex[:, i], color=CANDIDATE, lw=1.0, label="executed")
            ax.set_title(name)
        axes.flat[0].legend(fontsize=6)
        figs.append((f"Executed vs expert actions, test episode {trace.get('episode')} "
                     "(grey: chunk boundaries)", _svg(fig)))
    return figs


# ---- delay_drop ---------------------------------------------------------------------------
def delay_drop_figures(result: dict[str, Any]) -> list[Figure]:
    d = result.get("details") or {}
    profiles = d.get("profiles") or {}
    if not profiles:
        return []
    figs: list[Figure] = []
    drops = sorted({p["drop_rate"] for p in profiles.values()})
    fig, axes = _figure(8.0, 2.6, 1, 3)
    colors = [CANDIDATE, BASELINE, EXPERT, "#2ca02c", "#9467bd"]
    for j, drop in enumerate(drops):
        rows = sorted((p for p in profiles.values() if p["drop_rate"] == drop), key=lambda p: p["latency_steps"])
        lat = [p["latency_steps"] for p in rows]
        for ax, key in zip(axes.flat, ("success_rate", "deadline_miss_rate", "underrun_rate")):
            y = [np.nan if p.get(key) is None else p[key] for p in rows]
            ax.plot(lat, y, "o-", ms=3, color=colors[j % len(colors)], label=f"drop {drop:g}")
    for ax, name in zip(axes.flat, ("success rate", "deadline-miss rate", "underrun rate")):
        ax.set_xlabel("injected latency (control steps)")
        ax.set_title(name)
        ax.set_ylim(-0.05, 1.05)
    axes.flat[0].legend(fontsize=6)
    budget = (d.get("contract") or {}).get("absorbable_latency_steps")
    if budget is not None:
        for ax in axes.flat:
            ax.axvline(budget + 0.5, color="#bbbbbb", ls="--", lw=0.8)
    figs.append(("Closed loop under latency and drop (dashed: latency the chunk can absorb)", _svg(fig)))
    hists = d.get("age_histogram") or {}
    nominal_drop = drops[0]
    fig, ax = _figure(6.4, 2.4)
    drawn = False
    for j, (name, p) in enumerate(sorted(profiles.items(), key=lambda kv: kv[1]["latency_steps"])):
        if p["drop_rate"] == nominal_drop and name in hists:
            drawn |= _steps(ax[0, 0], hists[name], f"latency {p['latency_steps']}", colors[j % len(colors)],
                            scale=1000.0)
    if drawn:
        ax[0, 0].set_xlabel("end-to-end action age (ms, sim clock)")
        ax[0, 0].set_ylabel("ticks")
        ax[0, 0].legend(fontsize=6)
        figs.append((f"Executed action age per injected latency (drop {nominal_drop:g})", _svg(fig)))
    return figs


# ---- shadow -------------------------------------------------------------------------------
def shadow_figures(result: dict[str, Any]) -> list[Figure]:
    d = result.get("details") or {}
    figs: list[Figure] = []
    th = d.get("thresholds") or {}
    for key, label, limit in (("divergence_histogram", "|proposal - baseline| (pose, normalised OSC)",
                               th.get("divergence")),
                              ("ood_histogram", "OOD score (1 = held-out p95 distance to train)", th.get("ood"))):
        hist = d.get(key)
        if not hist or not sum(hist.get("counts") or []):
            continue
        fig, ax = _figure(6.4, 2.2)
        _steps(ax[0, 0], hist, "candidate", CANDIDATE)
        if limit is not None:
            ax[0, 0].axvline(limit, color=BASELINE, ls="--", lw=1.0, label="flag threshold")
        ax[0, 0].set_xlabel(label)
        ax[0, 0].set_ylabel("ticks")
        ax[0, 0].legend(fontsize=6)
        figs.append((f"Shadow: {label.split(' (')[0]}", _svg(fig)))
    return figs


def hardware_card_figures(result: dict[str, Any]) -> list[Figure]:
    return []  # the card is a document (trial_card.md), not a plot


TIMING_PLOTS: dict[str, Callable[[dict[str, Any]], list[Figure]]] = {
    "sequence_replay": sequence_replay_figures,
    "delay_drop": delay_drop_figures,
    "shadow": shadow_figures,
    "hardware_card": hardware_card_figures,
}
