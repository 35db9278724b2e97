"""What writing a report and verifying one agree on: its unhashed part and its digest rule.

Apart from ``build`` so that `gate check` verifies a report without importing the renderers
(and matplotlib behind them).
"""

from __future__ import annotations

from typing import Any

from ilgate.hashing import digest_without

UNHASHED = "unhashed"  # timings and host facts: kept in the report, outside its digest


def report_digest(report: dict[str, Any]) -> str:
    return digest_without(report, "digest", UNHASHED)
