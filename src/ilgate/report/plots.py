"""The report's figures as inline SVG (matplotlib, headless Agg backend; no files, no network).

Output is byte-stable for the same data: a fixed SVG hash salt and no date metadata, so the
HTML report's sha256 is reproducible. ``GATE_PLOTS`` maps a gate to a function that turns its
result into figures; a new gate adds one function and one line here.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_RC = {"svg.hashsalt": "ilgate", "svg.fonttype": "path", "font.size": 8, "axes.titlesize": 9,
       "figure.dpi": 96, "axes.grid": True, "grid.alpha": 0.3}
CANDIDATE, BASELINE, EXPERT = "#1f77b4", "#ff7f0e", "#444444"

Figure = tuple[str, str]  # (title, svg text)


def _svg(fig) -> str:
    buf = io.StringIO()
    with matplotlib.rc_context(_RC):  # the hash salt is read when saving: ids become stable
        fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]  # drop the XML prolog and doctype: it is inlined


def _figure(w: float, h: float, nrows: int = 1, ncols: int = 1, **kw):
    with matplotlib.rc_context(_RC):
        return plt.subplots(nrows, ncols, figsize=(w, h), squeeze=False, **kw)


# ---- training curves (from the checkpoint manifest) ----------------------------------------
def _series(curves: Any) -> dict[str, tuple[list[float], list[float]]]:
    """Curves as the checkpoint manifest holds them: ``{split: {"step": [...], "values":
    {component: [...]}}}`` (a pydantic model or its dump) -> {"split.component": (x, y)}."""
    if hasattr(curves, "model_dump"):
        curves = curves.model_dump(mode="json")
    out: dict[str, tuple[list[float], list[float]]] = {}
    if not isinstance(curves, dict):
        return out
    for split, curve in sorted(curves.items()):
        if not isinstance(curve, dict):
            continue
        steps = curve.get("step") or []
        for component, values in sorted((curve.get("values") or {}).items()):
            pts = [(float(x), float(y)) for x, y in zip(steps, values) if isinstance(y, (int, float))]
            if pts:
                out[f"{split}.{component}"] = ([p[0] for p in pts], [p[1] for p in pts])
    return out


def curves_figure(curves: Any) -> Figure | None:
    series = _series(curves)
    if not series:
        return None
    fig, ax = _figure(6.4, 2.8)
    ax = ax[0, 0]
    for name in sorted(series):
        xs, ys = series[name]
        style = "o-" if len(xs) < 30 else "-"
        ax.plot(xs, ys, style, ms=3, lw=1.2, label=name)
    if all(y > 0 for _, ys in series.values() for y in ys):
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend(fontsize=7)
    return "Training and validation curves", _svg(fig)


# ---- offline ------------------------------------------------------------------------------
def offline_figures(result: dict[str, Any]) -> list[Figure]:
    figs: list[Figure] = []
    details = result.get("details") or {}
    phases = details.get("phases") or []
    if phases:
        m, b = result.get("metrics") or {}, result.get("baseline_metrics")
        fig, ax = _figure(6.4, 2.6)
        ax = ax[0, 0]
        x = np.arange(len(phases))
        width = 0.38 if b else 0.7
        cand = [m.get(f"action_l1.phase.{p}") or 0.0 for p in phases]
        ax.bar(x - (width / 2 if b else 0), cand, width, color=CANDIDATE, label="candidate")
        if b:
            ax.bar(x + width / 2, [b.get(f"action_l1.phase.{p}") or 0.0 for p in phases], width,
                   color=BASELINE, label="baseline")
        frames = details.get("phase_frames", {})
        ax.set_xticks(x, [f"{p}\n(n={frames.get(p, 0)})" for p in phases])
        ax.set_ylabel("action L1 (normalised)")
        ax.legend(fontsize=7)
        figs.append(("Offline action error per phase (test split)", _svg(fig)))
    trace = details.get("trace")
    if trace and trace.get("expert"):
        names = details.get("dims") or [f"a{i}" for i in range(len(trace["expert"][0]))]
        t = trace["frame_index"]
        expert = np.asarray(trace["expert"])  # (T, A)
        cand = np.asarray(trace["candidate"])  # (T, A)
        base = np.asarray(trace["baseline"]) if trace.get("baseline") else None
        ncols = 4
        nrows = int(np.ceil(len(names) / ncols))
        fig, axes = _figure(8.0, 1.9 * nrows, nrows, ncols, sharex=True, layout="constrained")
        for i, ax in enumerate(axes.flat):
            if i >= len(names):
                ax.axis("off")
                continue
            ax.plot(t, expert[:, i], color=EXPERT, lw=1.2, label="expert")
            ax.plot(t, cand[:, i], color=CANDIDATE, lw=1.0, label="candidate")
            if base is not None:
                ax.plot(t, base[:, i], color=BASELINE, lw=1.0, ls="--", label="baseline")
            ax.set_title(names[i])
        axes.flat[0].legend(fontsize=6)
        figs.append((f"Predicted vs expert actions, test episode {trace.get('episode')} "
                     "(first predicted step)", _svg(fig)))
    return figs


# ---- simulation ---------------------------------------------------------------------------
def simulation_figures(result: dict[str, Any]) -> list[Figure]:
    bins = (result.get("details") or {}).get("bins") or {}
    if not bins:
        return []
    names = sorted(bins)
    fig, ax = _figure(6.4, 2.6)
    ax = ax[0, 0]
    x = np.arange(len(names) + 1)
    labels = [f"{n}\n(n={bins[n]['candidate']['n']})" for n in names] + ["overall"]
    overall = (result.get("details") or {}).get("overall", {})
    for arm, color, dx in (("candidate", CANDIDATE, -0.12), ("baseline", BASELINE, 0.12)):
        rows = [bins[n].get(arm) for n in names] + [overall.get(arm)]
        if not any(rows):
            continue
        ran = [r if r and r.get("rate") is not None else None for r in rows]  # a bin may have no rollouts
        rate = np.array([r["rate"] if r else np.nan for r in ran], dtype=float)
        lo = np.array([r["ci"][0] if r else np.nan for r in ran], dtype=float)
        hi = np.array([r["ci"][1] if r else np.nan for r in ran], dtype=float)
        ax.errorbar(x + dx, rate, yerr=[rate - lo, hi - rate], fmt="o", color=color, capsize=3,
                    label=arm)
    ax.set_xticks(x, labels)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("success (95% Wilson)")
    ax.legend(fontsize=7)
    return [("Closed-loop success per initial-state bin", _svg(fig))]


GATE_PLOTS: dict[str, Callable[[dict[str, Any]], list[Figure]]] = {
    "offline": offline_figures,
    "simulation": simulation_figures,
}

# The timing gates' figures live in their own module (it imports the helpers above).
from ilgate.report.timing_plots import TIMING_PLOTS  # noqa: E402

GATE_PLOTS.update(TIMING_PLOTS)
