"""Tables of the timing gates for report.md and report.html (the delay/drop table, the shadow
safety classes, the trial card's abort thresholds).

``gate_tables(result)`` returns ``(title, header, rows)`` with plain-text cells; each renderer
escapes and lays them out its own way. A pure function of the hashed result.
"""

from __future__ import annotations

from typing import Any

Table = tuple[str, list[str], list[list[str]]]


def _f(x: Any, scale: float = 1.0, digits: int = 3) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x * scale:.{digits}g}"
    return str(x)


def delay_drop_tables(result: dict[str, Any]) -> list[Table]:
    profiles = (result.get("details") or {}).get("profiles") or {}
    if not profiles:
        return []
    header = ["latency (steps)", "drop", "in budget", "success", "deadline misses", "stale rejections (by reason)",
              "underrun rate", "fallbacks", "age p50/p95/max (ms)", "invariant violations"]
    rows = []
    for p in sorted(profiles.values(), key=lambda p: (p["latency_steps"], p["drop_rate"])):
        reasons = ", ".join(f"{k} {v}" for k, v in sorted((p.get("rejections") or {}).items())) or "none"
        rows.append([
            str(p["latency_steps"]), f"{p['drop_rate']:g}", "yes" if p.get("in_budget") else "no",
            f"{p['success']}/{p['episodes']}", f"{p['misses']}/{p['delivered']}", f"{p['stale']} ({reasons})",
            _f(p.get("underrun_rate")), str(p["fallback"]),
            "/".join(_f(p.get(f"action_age_{q}_s"), 1000.0) for q in ("p50", "p95", "max")), str(p["violations"]),
        ])
    return [("Delay/drop: closed loop per fault profile", header, rows)]


def shadow_tables(result: dict[str, Any]) -> list[Table]:
    d = result.get("details") or {}
    classes = d.get("safety_classes")
    if not classes:
        return []
    rows = [[who, ", ".join(classes.get(who) or []) or "none"] for who in ("candidate", "baseline", "new")]
    return [(f"Shadow: safety-event classes ({d.get('driver')} driving)", ["arm", "classes"], rows)]


def hardware_card_tables(result: dict[str, Any]) -> list[Table]:
    card = (result.get("details") or {}).get("card")
    if not card:
        return []
    rows = [[a["condition"], _f(a["limit"]) if not isinstance(a["limit"], dict) else "see card", a["action"],
             a["source"]] for a in card.get("abort_thresholds", [])]
    return [(f"Hardware trial card — status: {card['status']} (abort thresholds)",
             ["condition", "limit", "action", "source"], rows)]


GATE_TABLES = {"delay_drop": delay_drop_tables, "shadow": shadow_tables, "hardware_card": hardware_card_tables}


def gate_tables(result: dict[str, Any]) -> list[Table]:
    return GATE_TABLES.get(result.get("gate", ""), lambda r: [])(result)
