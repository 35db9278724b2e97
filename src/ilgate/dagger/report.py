"""dagger.md and dagger.png: pure functions of the journal's rounds."""

from __future__ import annotations

from ilgate.dagger.records import POLICY, RECOVERY, TAKEOVER, RoundRecord
from ilgate.report.plots import png
from ilgate.statistics import wilson

__all__ = ["markdown", "plot"]


def markdown(dagger_id: str, inputs: dict, rounds: list[RoundRecord], stopped: str | None) -> str:
    o = inputs["options"]
    lines = [
        f"# DAgger {dagger_id}",
        "",
        f"From checkpoint `{inputs['checkpoint_id']}`: {o['rounds']} round(s) of {o['episodes']} rollout(s), "
        f"β = {o['beta']:g}; bound: OOD score > {o['ood_threshold']:g} for {o['request_ticks']} tick(s), "
        f"takeover {o['response_ticks']} tick(s) after the request, {o['recovery_ticks']} recovery tick(s).",
        "",
        "| round | release | checkpoint | decision | success (gate, unassisted) | ci_low | rollouts assisted "
        "| rollouts unassisted | gain over previous [95 % lower] | query / takeover / recovery frames "
        "| takeover p95 s | stale | novel states | stop signals |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
    for r in rounds:
        s = r.signals
        lines.append(
            f"| {r.round} | `{r.release_id}` | `{r.checkpoint_id}` | {r.decision} | {fmt(r.success_rate)} "
            f"| {fmt(r.ci_low)} | {fmt(r.rollout_success_assisted)} | {fmt(r.rollout_success_unassisted)} "
            f"| {'—' if r.gain is None else f'{r.gain.gain:+.3f} [{fmt(r.gain.gain_lower)}]'} "
            f"| {r.frames[POLICY]} / {r.frames[TAKEOVER]} / {r.frames[RECOVERY]} | "
            f"{fmt(s.takeover_latency_p95_s)} "
            f"| {s.stale_actions_after_transition} | {fmt(s.novel_fraction)} | "
            f"{'; '.join(s.reasons) or 'none'} |"
        )
    lines += [
        "",
        f"Stopped early: {stopped}" if stopped else "Ran every round.",
        "",
        "Success (gate) is the simulation gate's unassisted closed-loop success on held-out placements under "
        "the held-out calibration bias; the rollout columns are the DAgger rollouts themselves, with and "
        "without the expert's help. Lineage: each release's parent is the previous one (`ilgate show`).",
    ]
    return "\n".join(lines) + "\n"


def _interval(rate: float | None, n: int | None) -> tuple[float, float] | None:
    return None if rate is None or not n else wilson(round(rate * n), n)


def plot(checkpoint_id: str, rounds: list[RoundRecord]) -> bytes:
    """Unassisted closed-loop success (the simulation gate, held-out seeds) against the round:
    round 0 is the starting checkpoint on the first round's seeds; Wilson 95 % bars where the
    journal records the episodes; the x labels add the frames aggregated so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs, ys, bars, labels, frames = [], [], [], [], 0
    if rounds:
        first = rounds[0]
        xs.append(0)
        ys.append(first.signals.success_rate_baseline)
        bars.append(_interval(first.signals.success_rate_baseline, first.episodes))
        labels.append("0\n(start)")
    for r in rounds:
        frames += sum(r.frames.get(k, 0) for k in (POLICY, TAKEOVER, RECOVERY))
        xs.append(r.round)
        ys.append(r.success_rate)
        bars.append(_interval(r.success_rate, r.episodes))
        labels.append(f"{r.round}\n+{frames} frames")
    fig, ax = plt.subplots(figsize=(5.5, 3.2), dpi=110)
    shown = [(x, y, b) for x, y, b in zip(xs, ys, bars, strict=True) if y is not None]
    if shown:
        ax.plot([x for x, _, _ in shown], [y for _, y, _ in shown], "o-", color="tab:blue")
        for x, y, b in shown:
            if b is not None:
                ax.errorbar(x, y, yerr=[[y - b[0]], [b[1] - y]], color="k", capsize=4)
    ax.set_xticks(xs, labels)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("DAgger round")
    ax.set_ylabel("closed-loop success")
    ax.set_title(f"DAgger from {checkpoint_id}")
    return png(fig)  # labels as written (dataset strings), no stamp in the bytes
