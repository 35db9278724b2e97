"""``report.md``: the same facts as the HTML report, short enough to paste into a pull request."""

from __future__ import annotations

import html
import re
from collections.abc import Mapping
from typing import Any

from ilgate.report.section import GateSection


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "—" if value is None else str(value)


# Markdown punctuation that can start a construct anywhere in a line (emphasis, links, code,
# strikethrough, table cells); `_` only where it can open or close emphasis (not inside a word).
_SPECIAL = re.compile(r"[\\`*\[\]~|]|(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def md_text(text: Any) -> str:
    """Literal text: task names, group values, reasons and ids come from the dataset and the gate
    file, and must render as written (no emphasis, links, raw HTML or extra table cells). Every
    markdown file ilgate writes (report.md, ladder.md, study.md, trial_card.md, efficacy.md)
    passes such text through here."""
    s = html.escape(" ".join(str(text).split()), quote=False)  # & < > as entities: never raw HTML
    return _SPECIAL.sub(lambda m: "\\" + m.group(0), s)


_cell = md_text


def _code(text: Any, in_table: bool = False) -> str:
    """``text`` as a code span: a fence longer than any backtick run inside it (CommonMark)."""
    s = " ".join(str(text).split())
    fence = "`" * (max((len(r) for r in re.findall(r"`+", s)), default=0) + 1)
    pad = " " if s.startswith("`") or s.endswith("`") else ""
    s = s.replace("|", "\\|") if in_table else s  # GFM splits cells on | even inside code spans
    return f"{fence}{pad}{s}{pad}{fence}"


def render_markdown(report: dict[str, Any], sections: Mapping[str, GateSection]) -> str:
    """``sections``: each gate's declared part (headline metrics, tables); see report.section."""
    cand, base = report["candidate"] or {}, report["baseline"]
    gates = report["gates"]
    overall = "promote" if gates and all(g["status"] == "pass" for g in gates) else "reject"
    lines = [
        f"## ilgate {_code(report['run_id'])}: **{overall}**",
        "",
        f"Candidate {_code(cand.get('checkpoint_id'))} (stage {_code(cand.get('stage'))})"
        + (f" vs baseline {_code(base['checkpoint_id'])} (stage {_code(base.get('stage'))})." if base
           else ". **No baseline: change bounds were not evaluated (a promotion is a first approval: "
                "value bounds only).**"),
        f"Task {_code(report['task']['task'])}, ladder {_code(report['ladder']['name'])}, report digest "
        f"{_code(report['digest'][:16])}.",
        "",
        "| gate | status | owner | reason |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {_cell(g['gate'])} | {_cell(g['status'])} | {_cell(g['owner'])} | "
        f"{_cell(g.get('reason') or '')} |"
        for g in gates
    ]
    failed = [(g["gate"], t) for g in gates for t in g.get("thresholds", []) if t["verdict"] != "pass"]
    if failed:
        lines += ["", "### Thresholds not passed", "", "| gate | bound | candidate | baseline | verdict |",
                  "|---|---|---|---|---|"]
        lines += [f"| {_cell(gate)} | {_code(t['bound'], in_table=True)} | {_cell(_fmt(t['value']))} | "
                  f"{_cell(_fmt(t.get('baseline')))} | {_cell(t['verdict'])} |" for gate, t in failed]
    for g in gates:
        section = sections.get(g["gate"], GateSection())
        keys = [k for k in section.headline if k in (g.get("metrics") or {})]
        if not keys:
            continue
        b = g.get("baseline_metrics") or {}
        lines += ["", f"### {_cell(g['gate'])}", "", "| metric | candidate | baseline |", "|---|---|---|"]
        lines += [f"| {_cell(k)} | {_cell(_fmt(g['metrics'][k]))} | {_cell(_fmt(b.get(k))) if b else '—'} |"
                  for k in keys]
        for title, header, rows in section.tables:
            lines += ["", f"**{_cell(title)}**", "", "| " + " | ".join(_cell(h) for h in header) + " |",
                      "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    lines += ["", "### Promotion checklist (seed 004 §6)", ""]
    for c in report["checklist"]:
        mark = "x" if c["status"] == "evidence" else " "
        lines.append(f"- [{mark}] {_cell(c['text'])} — *{_cell(c['status'])}*: "
                     f"{_cell('; '.join(map(str, c['evidence'])))}")
    lines.append("")
    return "\n".join(lines)
