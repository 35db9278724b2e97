"""``report.md``: the same facts as the HTML report, short enough to paste into a pull request."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ilgate.report.section import GateSection


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "—" if value is None else str(value)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def render_markdown(report: dict[str, Any], sections: Mapping[str, GateSection]) -> str:
    """``sections``: each gate's declared part (headline metrics, tables); see report.section."""
    cand, base = report["candidate"] or {}, report["baseline"]
    gates = report["gates"]
    overall = "promote" if gates and all(g["status"] == "pass" for g in gates) else "reject"
    lines = [
        f"## ilgate `{report['run_id']}`: **{overall}**",
        "",
        f"Candidate `{cand.get('checkpoint_id')}` (stage `{cand.get('stage')}`)"
        + (f" vs baseline `{base['checkpoint_id']}` (stage `{base.get('stage')}`)." if base
           else ". **No baseline: change bounds were not evaluated (rubber stamp).**"),
        f"Task `{report['task']['task']}`, ladder `{report['ladder']['name']}`, report digest "
        f"`{report['digest'][:16]}`.",
        "",
        "| gate | status | owner | reason |",
        "|---|---|---|---|",
    ]
    lines += [f"| {g['gate']} | {g['status']} | {_cell(g['owner'])} | {_cell(g.get('reason') or '')} |"
              for g in gates]
    failed = [(g["gate"], t) for g in gates for t in g.get("thresholds", []) if t["verdict"] != "pass"]
    if failed:
        lines += ["", "### Thresholds not passed", "", "| gate | bound | candidate | baseline | verdict |",
                  "|---|---|---|---|---|"]
        lines += [f"| {gate} | `{_cell(t['bound'])}` | {_fmt(t['value'])} | {_fmt(t.get('baseline'))} | "
                  f"{t['verdict']} |" for gate, t in failed]
    for g in gates:
        section = sections.get(g["gate"], GateSection())
        keys = [k for k in section.headline if k in (g.get("metrics") or {})]
        if not keys:
            continue
        b = g.get("baseline_metrics") or {}
        lines += ["", f"### {g['gate']}", "", "| metric | candidate | baseline |", "|---|---|---|"]
        lines += [f"| {k} | {_fmt(g['metrics'][k])} | {_fmt(b.get(k)) if b else '—'} |" for k in keys]
        for title, header, rows in section.tables:
            lines += ["", f"**{title}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    lines += ["", "### Promotion checklist (seed 004 §6)", ""]
    for c in report["checklist"]:
        mark = "x" if c["status"] == "evidence" else " "
        lines.append(f"- [{mark}] {c['text']} — *{c['status']}*: {'; '.join(c['evidence'])}")
    lines.append("")
    return "\n".join(lines)
