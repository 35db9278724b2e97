"""``report.md``: the same facts as the HTML report, short enough to paste into a pull request."""

from __future__ import annotations

from typing import Any

from ilgate.report.timing_tables import gate_tables

# Metrics worth a line in a PR comment, per gate; the full set is in report.json / report.html.
HEADLINE = {
    "offline": ("action_l1", "action_l2", "endpoint_error_m", "saturation_rate", "frames"),
    "simulation": ("success_rate", "success_rate.ci_low", "success_rate.ci_high", "episodes",
                   "episode_length_mean", "contact_force_events", "projection_rate"),
    "sequence_replay": ("jerk.boundary", "jerk.within", "jerk.ratio", "jerk.boundary_vs_expert",
                        "overlap_disagreement", "action_age_p95_s", "endpoint_error_m", "underrun_rate"),
    "delay_drop": ("invariant_violations", "ticks_checked", "success_rate.nominal", "success_rate.worst",
                   "success_loss.in_budget", "deadline_miss_rate.max", "underrun_rate.max"),
    "shadow": ("divergence_p95", "projection_rate", "ood_score_p95", "intervention_requests",
               "new_safety_event_classes", "baseline_success_rate"),
    "hardware_card": ("abort_thresholds", "abort_thresholds_missing", "rollback_available", "executed"),
}


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "—" if value is None else str(value)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def render_markdown(report: dict[str, Any]) -> str:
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
        keys = [k for k in HEADLINE.get(g["gate"], ()) if k in (g.get("metrics") or {})]
        if not keys:
            continue
        b = g.get("baseline_metrics") or {}
        lines += ["", f"### {g['gate']}", "", "| metric | candidate | baseline |", "|---|---|---|"]
        lines += [f"| {k} | {_fmt(g['metrics'][k])} | {_fmt(b.get(k)) if b else '—'} |" for k in keys]
        for title, header, rows in gate_tables(g):
            lines += ["", f"**{title}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    lines += ["", "### Promotion checklist (seed 004 §6)", ""]
    for c in report["checklist"]:
        mark = "x" if c["status"] == "evidence" else " "
        lines.append(f"- [{mark}] {c['text']} — *{c['status']}*: {'; '.join(c['evidence'])}")
    lines.append("")
    return "\n".join(lines)
