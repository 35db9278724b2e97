"""What a gate contributes to its part of report.md and report.html.

Every gate's part shows its status, owner, thresholds and metrics the same way; beyond that a
gate declares a :class:`GateSection`: the metrics worth a line in a pull-request comment, its
own tables and its figures. The gate builds it from its result as report.json holds it (so
the renderings stay a pure function of the hashed content) and the runner hands the sections
to :mod:`ilgate.report.build`; the report never imports a gate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# A GateResult as report.json holds it (``GateResult.model_dump(mode="json")``): the renderings
# read the hashed JSON, never the live objects, so they cannot show what the report does not pin.
ResultJson = dict[str, Any]
Figure = tuple[str, str]  # (title, inline svg text)
Table = tuple[str, list[str], list[list[str]]]  # (title, header, rows of plain-text cells)


@dataclass(frozen=True)
class GateSection:
    headline: tuple[str, ...] = ()  # metric names for report.md's per-gate table, in order
    tables: tuple[Table, ...] = ()  # each renderer escapes and lays them out its own way
    figures: tuple[Figure, ...] = ()  # report.html only


def cell(x: Any, scale: float = 1.0, digits: int = 3) -> str:
    """A number as a table cell: ``digits`` significant digits after ``scale``; None as a dash."""
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x * scale:.{digits}g}"
    return str(x)
