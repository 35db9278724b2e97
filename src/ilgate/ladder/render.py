"""ladder.md and ladder.png: pure functions of ladder.json (its content, and for ladder.md its unhashed
timing table)."""

from __future__ import annotations

from typing import Any

from ilgate.gates import REGISTRY as GATE_REGISTRY
from ilgate.ladder.gain import METHODS
from ilgate.ladder.timing import markdown as timing_markdown
from ilgate.report.markdown import md_text
from ilgate.report.plots import png

PRIMARY = ("simulation", "success_rate")  # the gain is measured on unassisted closed-loop success
# The ladder table's columns: the one metric each gate declares for it (Gate.ladder_metric).
SHOWN = tuple(f"{g.name}.{g.ladder_metric}" for g in GATE_REGISTRY if g.ladder_metric)


def _fmt(m: dict[str, Any] | None) -> str:
    if not m or m.get("mean") is None:
        return "—"
    if m.get("ci_low") is None:
        return f"{m['mean']:.3f}"
    return f"{m['mean']:.3f} [{m['ci_low']:.3f}, {m['ci_high']:.3f}]"


def _gain(g: dict[str, Any] | None) -> str:
    if not g:
        return "—"
    p = f" p={g['p_value']:.3g}" if g.get("p_value") is not None else ""
    df = f" df {g['df']:.1f}" if g.get("df") is not None else ""
    method = f" {METHODS[g['method']]}{df}" if g.get("method") in METHODS else ""
    left = f" ({g['seeds_left_out']} seed(s) left out)" if g.get("seeds_left_out") else ""
    return f"{g['gain']:+.3f} [{g['ci_low']:+.3f}, {g['ci_high']:+.3f}]{method}{p}{left}"


def markdown(content: dict[str, Any], ladder_id: str, unhashed: dict[str, Any] | None = None) -> str:
    stages = [r["stage"] for r in content["rungs"]]
    lines = [
        f"# Ladder {ladder_id}",
        "",
        f"Release `{content['release_id']}`, processor `{content['processor_id']}`, {content['seeds']} "
        "seed(s) "
        f"per rung, training {content['train'] or 'defaults'}, gate episodes "
        f"{content['episodes'] or 'gate file'}.",
        f"Approved rung: **{content['approved_stage'] or 'none'}** "
        f"(`{content['approved_checkpoint'] or '—'}`).",
        "",
        f"**Verdict:** {content['verdict']}",
        "",
        "| rung | own gates | promoted | " + " | ".join(SHOWN) + " | gain over approved | reason |",
        "|---|---|---|" + "---|" * len(SHOWN) + "---|---|",
    ]
    for r in content["rungs"]:
        cells = [_fmt(r["metrics"].get(k)) for k in SHOWN]
        lines.append(
            f"| {r['stage']} | {'pass' if r['own_gates'] else 'reject'} | "
            f"{'yes' if r['promoted'] else 'no'} | "
            + " | ".join(cells)
            + f" | {_gain(r.get('gain'))} | {md_text(r['reason'])} |"
        )
    rule = content.get("rule") or {}
    lines += [
        "",
        "Means with Student-t 95 % intervals across training seeds. A rung rejected by its own gates is "
        "never a baseline; the first approved rung is approved on value bounds only.",
        *([f"The rule: {rule['first_approval']}. The gain rule: {rule['gain']}."] if rule else []),
        *timing_markdown((unhashed or {}).get("timing") or []),
        "",
        "## Paired differences (for information)",
        "",
        "Success of each rung minus each lower rung on the same held-out seeds, with its 95 % interval "
        "(each cell names its method: Welch t over training seeds, exact McNemar p with one seed per rung, "
        "a paired t over episodes where one rung has one seed). Only the gain over the approved rung "
        "decides a promotion.",
        "",
        "| rung | " + " | ".join(f"- {s}" for s in stages[:-1]) + " |",
        "|---|" + "---|" * max(len(stages) - 1, 0),
    ]
    cells = {(p["stage"], p["over"]): p.get("gain") for p in content["pairwise"]}
    for i, s in enumerate(stages[1:], start=1):
        lines.append(f"| {s} | " + " | ".join(_gain(cells.get((s, o))) if j < i else "" for j, o in
                                                enumerate(stages[:-1])) + " |")
    lines += ["", "## Promotion checklist rows across the ladder (seed 004 §6)", ""]
    for c in content["checklist"]:
        mark = "x" if c["status"] == "evidence" else " "
        lines.append(f"- [{mark}] {c['text']} — *{c['status']}*")
        lines += [f"  - {md_text(e)}" for e in c["evidence"]]
    modes = content.get("mode_averaging")
    if modes and modes.get("rungs"):
        lines += [
            "",
            f"### Mode averaging ({modes['pairs']} held-out states matched to two operators)",
            "",
            "| rung | between the operators | at an operator | mean position (0 = nearer operator, 1 = "
            "other) |",
            "|---|---|---|---|",
        ]
        lines += [f"| {m['stage']} | {m['between']:.1%} | {m['at_operator']:.1%} | {m['mean_t']:.2f} |"
                  for m in modes["rungs"]]
    ab = content.get("aggregation_ablation")
    if ab:
        lines += ["", f"### Aggregation on/off ({ab['stage']}, {ab['episodes']} matched seeds)", "",
                  "| aggregation | success |", "|---|---|",
                  f"| off (as trained) | {ab['success_off']:.3f} |",
                  f"| on (λ = {ab['coefficient']:g}, a chunk every step) | {ab['success_on']:.3f} |",
                  "", f"on - off {ab['gain']:+.3f}, one-sided 95 % lower bound {ab['gain_lower']:+.3f}"
                      + (f", McNemar p {ab['p_value']:.3g}" if ab.get("p_value") is not None else "")
                      + (f". {ab['note']}" if ab.get("note") else "")]
    return "\n".join(lines) + "\n"


def plot(content: dict[str, Any]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.2), dpi=110)
    names = [r["stage"] for r in content["rungs"]]
    key = ".".join(PRIMARY)
    means = [r["metrics"].get(key, {}).get("mean") or 0.0 for r in content["rungs"]]
    colors = ["tab:green" if r["promoted"] else "tab:gray" for r in content["rungs"]]
    ax.bar(names, means, color=colors)
    for i, r in enumerate(content["rungs"]):
        m = r["metrics"].get(key, {})
        if m.get("ci_low") is not None:
            ax.errorbar(
                i,
                m["mean"],
                yerr=[[m["mean"] - m["ci_low"]], [m["ci_high"] - m["mean"]]],
                color="k",
                capsize=4,
            )
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("closed-loop success")
    ax.set_title("ladder: green = promoted")
    return png(fig)  # labels as written (dataset strings), no stamp in the bytes
