"""The efficacy table: perturbation -> owner -> the gates that caught it, on which threshold, the value.

Pure functions of ``Outcome.record()`` (the JSON ``gate efficacy --json`` prints and
``efficacy.json`` holds): the console's text and ``efficacy.md``.
"""

from __future__ import annotations

from typing import Any

from ilgate.report.markdown import _cell, _code

HEADER = ["perturbation", "owner", "caught by", "threshold", "value"]


def _value(v: float | None, judged_on: str | None = "value") -> str:
    """A change bound's value is its paired test's one-sided bound, and says so."""
    if v is None:
        return ""
    return f"{v:.4g}" if judged_on in (None, "value") else f"{v:.4g} ({judged_on})"


def table_rows(record: dict[str, Any]) -> list[list[str]]:
    """perturbation, owner, caught by, threshold, value: the console's and the report's rows."""
    rows = []
    for p in record["perturbations"]:
        caught = ", ".join(p["caught_by"]) or "NOT CAUGHT"
        if p["caught_by"] and not p["caught_by_owner"]:
            caught += " (not by its owner)"
        rows.append(
            [p["name"], p["owner"], caught, p["threshold"] or "", _value(p["value"], p.get("judged_on"))]
        )
    return rows


def _clean_line(clean: dict[str, Any]) -> str:
    if not clean["caught_by"]:
        return "clean: passes every gate"
    return (
        "clean: REJECTED by "
        + ", ".join(clean["caught_by"])
        + "".join(
            f"\n  {c['gate']}: {c['threshold']} (value {_value(c['value'], c.get('judged_on'))})"
            for c in clean["catches"]
        )
    )


def _graded_lines(record: dict[str, Any]) -> list[str]:
    return [f"{name}: smallest severity caught {g['smallest_caught']}, by its owner ({g['owner']}) "
            f"{g['smallest_caught_by_owner']} (tried {g['tried']} of {g['severities']})"
            for name, g in record["graded"].items()]


def _false_reject_line(fr: dict[str, Any]) -> str:
    lo, hi = fr["ci95"]
    return (f"false rejects of the clean checkpoint: {fr['rejected']}/{fr['runs']} reseeded runs "
            f"(95 % Wilson {lo:.2f}-{hi:.2f}); by gate: {fr['by_gate'] or 'none'}")


def targets_line(t: dict[str, Any]) -> str:
    if t["met"]:
        return "targets met: the clean checkpoint passes, every perturbation is caught by its owner, every " \
               "threshold is hit or a hard invariant"
    missed = [("the clean checkpoint is rejected" if not t["clean_passes"] else ""),
              ("uncaught: " + ", ".join(t["uncaught"])) if t["uncaught"] else "",
              ("caught, not by the owner: " + ", ".join(t["caught_but_not_by_owner"]))
              if t["caught_but_not_by_owner"] else "",
              ("thresholds hit by nothing: " + "; ".join(t["thresholds_hit_by_nothing"]))
              if t["thresholds_hit_by_nothing"] else ""]
    return "targets NOT met: " + "; ".join(m for m in missed if m)


def change_bounds_line(t: dict[str, Any]) -> str:
    skipped = t.get("change_bounds_not_evaluated") or []
    return (
        f"change bounds not evaluated (no baseline; --paired tests them): {'; '.join(skipped)}"
        if skipped
        else ""
    )


def render_text(record: dict[str, Any]) -> str:
    rows = table_rows(record)
    widths = [max(len(r[i]) for r in [HEADER, *rows]) for i in range(len(HEADER))]
    lines = [
        f"{record['efficacy_id']}: gate efficacy of {record['checkpoint_id']}",
        _clean_line(record["clean"]),
    ]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in [HEADER, *rows]]
    lines += _graded_lines(record)
    if record.get("false_reject"):
        lines.append(_false_reject_line(record["false_reject"]))
    return "\n".join(
        [*lines, *filter(None, [change_bounds_line(record["targets"])]), targets_line(record["targets"])]
    )


def _hit(row: dict[str, Any]) -> str:
    if not row["evaluated"]:
        return "not evaluated (a change bound; run with --paired)"
    return ", ".join(row["hit_by"]) or "nothing"


def render_markdown(record: dict[str, Any]) -> str:
    clean = record["clean"]
    verdict = (
        "passes every gate" if not clean["caught_by"] else "rejected by " + ", ".join(clean["caught_by"])
    )
    out = [f"# Gate efficacy {_code(record['efficacy_id'])}: checkpoint {_code(record['checkpoint_id'])}", "",
           f"Clean checkpoint: {_cell(verdict)}.", "",
           "| " + " | ".join([HEADER[0], "what", *HEADER[1:]]) + " |", "|---" * (len(HEADER) + 1) + "|"]
    for p, row in zip(record["perturbations"], table_rows(record), strict=True):
        cells = [_code(row[0], True), _cell(p["what"]), _cell(row[1]), _cell(row[2]),
                 _code(row[3], True) if row[3] else "", row[4]]
        out.append("| " + " | ".join(cells) + " |")
    out += ["", *[f"- {_cell(line)}" for line in _graded_lines(record)]]
    out += [
        "",
        "## Thresholds of the gate file",
        "",
        "| threshold | hit by | hard invariant |",
        "|---|---|---|",
    ]
    out += [f"| {_code(c['threshold'], True)} | {_cell(_hit(c))} | {'yes' if c['hard_invariant'] else ''} |"
            for c in record["coverage"]]
    if record.get("false_reject"):
        fr = record["false_reject"]
        out += ["", "## False rejects", "", _cell(_false_reject_line(fr)) + "; by threshold: "
                + _cell(fr["by_threshold"] or "none") + "."]
    out += ["", _cell(targets_line(record["targets"])), "", f"Wall time (s): {_cell(record['wall_s'])}", ""]
    return "\n".join(out)
