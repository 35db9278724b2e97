"""The report's figures as inline SVG (matplotlib, headless Agg backend; no files, no network).

Output is byte-stable for the same data: a fixed SVG hash salt and no date metadata, so the
HTML report's sha256 is reproducible. These are the helpers; each gate draws its own figures
with them (``Gate.figures``), and the report draws the training curves.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.category import StrCategoryFormatter  # noqa: E402
from matplotlib.text import Text  # noqa: E402
from matplotlib.ticker import FixedFormatter, Formatter, FuncFormatter  # noqa: E402

from ilgate.report.section import Figure  # noqa: E402

if TYPE_CHECKING:  # annotations only: ilgate.policies loads torch
    from ilgate.policies.checkpoint import Curves

_RC = {"svg.hashsalt": "ilgate", "svg.fonttype": "path", "font.size": 8, "axes.titlesize": 9,
       "figure.dpi": 96, "axes.grid": True, "grid.alpha": 0.3}
CANDIDATE, BASELINE, EXPERT = "#1f77b4", "#ff7f0e", "#444444"


def _literal(text: str) -> str:
    # An escaped dollar is drawn as a dollar and never opens mathtext (matplotlib's own rule).
    return str(text).replace("$", r"\$")


class _LiteralFormatter(Formatter):
    """Another formatter's tick labels, each dollar escaped."""

    def __init__(self, inner: Formatter):
        self.inner = inner

    def __call__(self, x, pos=None):
        return _literal(self.inner(x, pos))

    def format_ticks(self, values):
        return [_literal(s) for s in self.inner.format_ticks(values)]

    def set_locs(self, locs):
        self.inner.set_locs(locs)

    def get_offset(self):
        return _literal(self.inner.get_offset())


# Formatters whose labels are strings given by the caller (ax.set_xticks(x, labels) makes a
# FuncFormatter over a dict), not numbers matplotlib formats itself.
_STRING_FORMATTERS = (FixedFormatter, FuncFormatter, StrCategoryFormatter)


def literal_labels(fig) -> None:
    """Draw every label as written: titles, axis labels, legend entries and fixed tick labels
    carry dataset strings (action names, phases, bins), and one such as ``$\\undefinedmacro{$``
    would otherwise be parsed as mathtext and stop the report. Numeric tick labels are made by
    their formatters at draw time and keep matplotlib's own (math) formatting."""
    for text in fig.findobj(Text):
        text.set_text(_literal(text.get_text()))
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if isinstance(axis.get_major_formatter(), _STRING_FORMATTERS):
                axis.set_major_formatter(_LiteralFormatter(axis.get_major_formatter()))
            if isinstance(axis.get_minor_formatter(), _STRING_FORMATTERS):
                axis.set_minor_formatter(_LiteralFormatter(axis.get_minor_formatter()))


def svg(fig) -> str:
    """The figure as inline SVG text (closed afterwards)."""
    literal_labels(fig)
    buf = io.StringIO()
    with matplotlib.rc_context(_RC):  # the hash salt is read when saving: ids become stable
        fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]  # drop the XML prolog and doctype: it is inlined


def png(fig) -> bytes:
    """The figure as PNG bytes, labels drawn as written, tight layout, no version or time stamp
    in the bytes (closed afterwards)."""
    literal_labels(fig)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def subplots(w: float, h: float, nrows: int = 1, ncols: int = 1, **kw):
    """``plt.subplots`` under the report's style; axes always a 2-D array."""
    with matplotlib.rc_context(_RC):
        return plt.subplots(nrows, ncols, figsize=(w, h), squeeze=False, **kw)


# ---- training curves (from the checkpoint manifest) ----------------------------------------
def _series(curves: Curves | dict[str, Any] | None) -> dict[str, tuple[list[float], list[float]]]:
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
            # A curve read back from a manifest is drawn as far as both lists go, never refused here.
            pts = [
                (float(x), float(y))
                for x, y in zip(steps, values, strict=False)
                if isinstance(y, (int, float))
            ]
            if pts:
                out[f"{split}.{component}"] = ([p[0] for p in pts], [p[1] for p in pts])
    return out


def curves_figure(curves: Curves | dict[str, Any] | None) -> Figure | None:
    series = _series(curves)
    if not series:
        return None
    fig, ax = subplots(6.4, 2.8)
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
    return "Training and validation curves", svg(fig)


def stairs(ax, hist: dict[str, Any], label: str, color: str, scale: float = 1.0) -> bool:
    """Draw a ``{"edges", "counts"}`` histogram as steps; False (nothing drawn) when it is empty."""
    edges, counts = hist.get("edges") or [], hist.get("counts") or []
    if not counts or not sum(counts):
        return False
    e = np.asarray(edges) * scale
    ax.stairs(np.asarray(counts), e, label=label, color=color, lw=1.4)
    return True
