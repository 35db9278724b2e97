"""``trial_card.md``: the hardware trial card (gate ``hardware_card``) as a reviewer reads it.

A pure function of the card's JSON, so the file's sha256 is reproducible like the report's.
"""

from __future__ import annotations

from typing import Any


def _v(x: Any) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, dict) and {"lo", "hi"} <= set(x):
        return f"lo {[round(v, 4) for v in x['lo']]}, hi {[round(v, 4) for v in x['hi']]} m"
    if isinstance(x, list):
        return "[" + ", ".join(_v(v) for v in x) + "]"
    return str(x)


def render_trial_card(card: dict[str, Any]) -> str:
    ck, env, stop, rb = card["checkpoint"], card["envelope"], card["stop_authority"], card["rollback"]
    lines = [
        f"# Bounded hardware trial card — status: **{card['status'].upper()}**", "",
        f"> {card['statement']}", "",
        "## Checkpoint and digests", "",
        f"- checkpoint `{ck['id']}` (stage {ck['stage']}), content digest `{ck.get('content_digest')}`, "
        f"manifest sha256 `{ck.get('manifest_sha256')}`, {len(ck.get('files', []))} files hashed",
        f"- release `{card['release']['id']}` (manifest sha256 `{card['release']['manifest_sha256']}`)",
        f"- processor `{card['processor']['id']}` (manifest sha256 `{card['processor']['manifest_sha256']}`)",
        f"- task {card['task']['task']} on {card['task']['robot']} / {card['task']['controller']} at "
        f"{card['task']['fps']} Hz",
        "- evidence: " + (", ".join(f"{g} {e['status']}" for g, e in card["evidence"].items()) or "none"), "",
        "## Reduced envelope", "",
        "| limit | value | derived from |", "|---|---|---|",
        f"| workspace | {_v(env['workspace_m'])} | {env['workspace_m']['source']} |",
        f"| end-effector speed | {_v(env['max_eef_speed_m_s'])} m/s | {env['speed_source']} |",
        f"| action per step | {_v(env['max_action'])} | {env['action_source']} ({env['max_action_units']}) |",
        f"| contact force | {_v(env['contact_force_limit_n'])} N | {env['force_source']} |",
    ]
    lines += [f"\n**Warning:** {w}" for w in env.get("warnings", [])]
    lines += [
        "", "## Independent stop authority", "",
        f"- {stop['independent_stop']}",
        f"- watchdog deadline {_v(stop['watchdog_deadline_s'])} s; on a miss: {stop['on_deadline_miss']}",
        f"- {stop['authority_change']}",
        "- stop tested by: ______________________  date: ____________", "",
        "## Abort thresholds", "",
        "| condition | limit | action | source |", "|---|---|---|---|",
        *[f"| {a['condition']} | {_v(a['limit'])} | {a['action']} | {a['source']} |" for a in card["abort_thresholds"]],
        "", "## Rollback", "",
        f"- {rb['instruction']}",
        f"- classical fallback: {rb['classical_fallback']}", "",
        "## Timing contract", "",
        ", ".join(f"{k} {_v(v)}" for k, v in sorted(card["timing"].items())), "",
        "## Sign-off (all required before any trial)", "",
        "| role | name | date | decision | signature |", "|---|---|---|---|---|",
        *[f"| {s['role']} | | | | |" for s in card["sign_off"]], "",
    ]
    return "\n".join(lines)
