"""``report.html``: one self-contained page (inline CSS and SVG) a reviewer can open offline."""

from __future__ import annotations

import html
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ilgate.report.plots import curves_figure
from ilgate.report.section import GateSection

if TYPE_CHECKING:  # annotations only: ilgate.policies loads torch
    from ilgate.policies.checkpoint import Curves

_CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:2em auto;max-width:1000px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:13px}
td,th{border:1px solid #ddd;padding:3px 7px;text-align:left}
th{background:#f5f5f5}.pass{color:#1a7f37;font-weight:600}.fail{color:#cf222e;font-weight:600}
.skipped,.not_evaluated,.open{color:#9a6700;font-weight:600}code{font-size:12px}
figure{margin:1em 0}figcaption{font-size:12px;color:#555}svg{max-width:100%;height:auto}
.badge{display:inline-block;padding:.2em .7em;border-radius:4px;color:#fff;font-weight:700}
.promote{background:#1a7f37}.reject{background:#cf222e}
"""


def _e(value: Any) -> str:
    return html.escape(str(value))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "—" if value is None else str(value)


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _status(s: str) -> str:
    return f'<span class="{_e(s).replace(" ", "_")}">{_e(s)}</span>'


def _figure(title: str, svg: str) -> str:
    return f"<figure>{svg}<figcaption>{_e(title)}</figcaption></figure>"


def _paired(t: dict[str, Any]) -> str:
    """A change bound's paired test in words (absent for value bounds and unevaluated ones)."""
    if t.get("gain_lower") is None:
        return ""
    need = " and ".join(
        f"{label} {t[key]:+.4g}"
        for label, key in (("≥", "required"), ("relative ≥", "relative_required"))
        if t.get(key) is not None
    )
    level = t.get("alpha")
    if t.get("p_value") is None:
        p = ""
    elif level is None:  # evaluator v1: the superiority McNemar p beside a bootstrap bound
        p = f", McNemar p {t['p_value']:.3g}"
    else:
        p = f", p = {t['p_value']:.3g} for “worse than the bound” (alpha {level:.3g})"
    rel = (f", relative {t['relative_gain']:+.3g} (lower {t['relative_gain_lower']:+.3g})"
           if t.get("relative_gain_lower") is not None else "")
    conf = f"{(1 - level) * 100:.4g} %" if level is not None else "95 %"
    return _e(
        f" — paired on {t['pairs']} {t['unit']}s ({t.get('test') or 'paired test'}): gain {t['gain']:+.4g}, "
        f"one-sided {conf} lower bound {t['gain_lower']:+.4g} (needs {need}){rel}{p}; smallest detectable "
        f"gain {t['detectable']:.3g}"
    )


def _gate_section(g: dict[str, Any], section: GateSection) -> str:
    parts = [f"<h2>Gate: {_e(g['gate'])} — {_status(g['status'])}</h2>",
             f"<p>Owner of a failure: <b>{_e(g['owner'])}</b>"
             + (f". {_e(g['reason'])}" if g.get("reason") else "") + "</p>"]
    if g.get("thresholds"):
        rows = [[_e(t["bound"]), _fmt(t["value"]), _fmt(t.get("baseline")), _fmt(t.get("change")),
                 _status(t["verdict"]), _e(t.get("reason") or t["threshold"].get("note") or "") + _paired(t)]
                for t in g["thresholds"]]
        parts.append(_table(["bound", "candidate", "baseline", "change", "verdict", "note"], rows))
    for title, header, rows in section.tables:
        parts.append(f"<h3>{_e(title)}</h3>" + _table(header, [[_e(c) for c in r] for r in rows]))
    for title, svg in section.figures:
        parts.append(_figure(title, svg))
    metrics = g.get("metrics") or {}
    if metrics:
        base = g.get("baseline_metrics") or {}
        rows = [[f"<code>{_e(k)}</code>", _fmt(metrics[k]), _fmt(base.get(k)) if base else "—"]
                for k in sorted(metrics)]
        parts.append(f"<details><summary>All {len(rows)} metrics</summary>"
                     + _table(["metric", "candidate", "baseline"], rows) + "</details>")
    if g.get("artifacts"):
        parts.append("<p>Artifacts: " + ", ".join(
            f"<code>{_e(a['path'])}</code> (sha256 {_e(a['sha256'][:12])})" for a in g["artifacts"]) + "</p>")
    return "\n".join(parts)


def render_html(report: dict[str, Any], sections: Mapping[str, GateSection],
                curves: Curves | dict[str, Any] | None = None) -> str:
    """``sections``: each gate's declared tables and figures; ``curves``: the candidate's training curves."""
    inputs = report["inputs"]
    cand, base = report["candidate"] or {}, report["baseline"]
    gates = report["gates"]
    overall = "promote" if gates and all(g["status"] == "pass" for g in gates) else "reject"
    head = [
        f"<h1>ilgate report {_e(report['run_id'])}</h1>",
        f'<p><span class="badge {overall}">{overall}</span> '
        f"candidate <code>{_e(cand.get('checkpoint_id'))}</code> (stage {_e(cand.get('stage'))})"
        + (f" against baseline <code>{_e(base['checkpoint_id'])}</code> (stage {_e(base.get('stage'))})"
           if base else " — <b>no baseline: change bounds not evaluated (a promotion is a first approval: "
                        "value bounds only)</b>") + "</p>",
        f"<p>Task <b>{_e(report['task']['task'])}</b> ({_e(report['task']['env_name'])}, "
        f"{_e(report['task']['controller'])}, {_e(report['task']['fps'])} Hz); ladder "
        f"<b>{_e(report['ladder']['name'])}</b>. Report digest <code>{_e(report['digest'])}</code>.</p>",
        "<h2>Gates</h2>",
        _table(["gate", "status", "owner", "reason"],
               [[_e(g["gate"]), _status(g["status"]), _e(g["owner"]), _e(g.get("reason", ""))]
                for g in gates]),
    ]
    fig = curves_figure(curves)
    if fig:
        head += ["<h2>Training</h2>", _figure(*fig)]
    body = [_gate_section(g, sections.get(g["gate"], GateSection())) for g in gates]
    checklist = ["<h2>Promotion checklist (seed 004 §6)</h2>", _table(
        ["item", "status", "evidence"],
        [[_e(c["text"]), _status(c["status"]), "<br>".join(_e(e) for e in c["evidence"])]
         for c in report["checklist"]])]
    ref_rows = [["checkpoint", f"<code>{_e(inputs['checkpoint']['id'])}</code>",
                 _e(inputs["checkpoint"]["manifest"]["sha256"][:16])],
                ["release", f"<code>{_e(inputs['release']['id'])}</code>",
                 _e(inputs["release"]["manifest"]["sha256"][:16])],
                ["processor", f"<code>{_e(inputs['processor']['id'])}</code>",
                 _e(inputs["processor"]["manifest"]["sha256"][:16])],
                ["gate file", f"<code>{_e(inputs['gate_file']['path'])}</code>",
                 _e(inputs["gate_file"]["sha256"][:16])],
                ["code", f"<code>{_e(inputs['code']['commit'])}</code>"
                 + (" (dirty)" if inputs["code"]["dirty"] else ""), _e(inputs["code"]["source_digest"][:16])],
                ["evaluator", _e(inputs["evaluator_version"]), ""]]
    if inputs.get("baseline"):
        ref_rows.insert(1, ["baseline", f"<code>{_e(inputs['baseline']['id'])}</code>",
                            _e(inputs["baseline"]["manifest"]["sha256"][:16])])
    refs = ["<h2>Inputs</h2>", _table(["input", "id / path", "sha256"], ref_rows)]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>ilgate {_e(report['run_id'])}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(head + body + checklist + refs) + "\n</body></html>\n")
