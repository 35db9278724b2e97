"""delay_drop on the logged plant (``plant = "logged"``; issue 20: a promotion path without a simulator).

delay_drop's fault grid (latency x drop, reorder, duplicates, jitter: the gate's own profiles) runs on
the test split's recorded episodes (``gates.logged.LoggedPlant``), open loop, through the same chunk
pipeline, executor and invariant monitor as in simulation, with the same per-profile metric names
where they mean the same (``deadline_miss_rate``, ``stale_rejections``, ``rejections.<reason>``,
``replans``, ``underrun_rate``, ``fallback_activations``, ``action_age_*``, ``invariant_violations``,
``ticks_checked`` and their summaries). Instead of success: the error of what the executor sent
against what the operator sent, in train std (|sent - recorded| / the train split's std of each
action dimension, averaged over every dimension and tick): ``action_l1.<profile>``, ``.nominal``,
``.worst``, and ``action_l1_increase.in_budget`` (the worst in-budget profile's minus the nominal
one's; in budget as in simulation: latency <= the deadline and drop <= ``budget_drop_rate``).
No ``success_rate`` and no ``projection_rate`` (no simulator to ask) are reported, and the evidence
says so. Every episode runs every profile with the same fault seed, so drops nest as the rate grows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ilgate.gates.base import Gate, Metric, RunContext
from ilgate.gates.closed_loop import REASONS, default_fault_seed
from ilgate.gates.logged import (
    NO_SUCCESS,
    STD_UNIT,
    EpisodeChunks,
    RecordedEpisode,
    Replay,
    action_scale,
    recorded_episodes,
    replay,
)
from ilgate.gates.timing import LatencyTimer, TimingContract, age_metrics, fail_on_violations
from ilgate.parallel import WorkerLocal, map_jobs
from ilgate.report.plots import BASELINE, CANDIDATE, EXPERT, subplots, svg
from ilgate.report.section import Figure, ResultJson, Table
from ilgate.report.section import cell as table_cell
from ilgate.runtime import FaultProfile
from ilgate.verdicts import GateResult

# What delay_drop declares for its logged plant, beside its closed-loop metrics.
DELAY_DROP_METRICS = (
    Metric(
        "action_l1.*",
        STD_UNIT,
        "logged plant: mean |sent - recorded action| / train std, every dimension "
        "and tick, per profile; .nominal, .worst",
    ),
    Metric(
        "action_l1_increase.*",
        STD_UNIT,
        "logged plant, .in_budget: the worst in-budget profile's action_l1 minus the nominal one's",
    ),
)




class GridOptions(Protocol):
    """What the logged delay_drop reads of delay_drop's options."""

    @property
    def latency_steps(self) -> list[int]: ...

    @property
    def drop_rates(self) -> list[float]: ...

    @property
    def budget_drop_rate(self) -> float: ...

    @property
    def measure_latency(self) -> bool: ...

    @property
    def test_episodes(self) -> int | None: ...


@dataclass(frozen=True)
class Cell:
    name: str  # "lat{L}_drop{pct}"
    latency_steps: int
    drop_rate: float
    profile: FaultProfile


COUNTS = (
    "ticks",
    "autonomous",
    "underrun",
    "fallback",
    "stale",
    "misses",
    "delivered",
    "accepted",
    "dropped_in_transport",
    "violations",
    "replans",
)


def _episode_stats(ep: RecordedEpisode, r: Replay, scale: np.ndarray) -> dict[str, Any]:
    res, plant = r.run, r.plant
    m, p = res.metrics, res.pipeline
    err = np.abs(np.stack(plant.sent) - plant.recorded) / scale  # (T, A) train-std units
    rejections = {r: m.rejected.get(r, 0) + m.dropped.get(r, 0) for r in REASONS}
    return {
        "episode_index": ep.episode_index,
        "epoch": ep.epoch,
        "ticks": res.ticks,
        "autonomous": m.autonomous_ticks,
        "underrun": m.underrun_ticks,
        "fallback": m.fallback_activations,
        "stale": m.stale_rejections,
        "misses": m.deadline_misses,
        "delivered": p.delivered,
        "accepted": m.accepted,
        "dropped_in_transport": p.dropped,
        "violations": len(res.violations),
        "replans": r.replans,
        "violation_examples": list(res.violations[:3]),
        "rejections": rejections,
        "ages": [x.age for x in res.trail if x.age is not None],
        "l1_sum": float(err.sum()),
        "l1_n": int(err.size),
    }


def _summarise(cell: Cell, runs: list[dict[str, Any]], c: TimingContract) -> dict[str, Any]:
    n = {k: sum(r[k] for r in runs) for k in COUNTS}
    rejections: dict[str, int] = {}
    for r in runs:
        for reason, count in r["rejections"].items():
            if count:
                rejections[reason] = rejections.get(reason, 0) + count
    ages = [a for r in runs for a in r["ages"]]
    l1_n = sum(r["l1_n"] for r in runs)
    return {
        "latency_steps": cell.latency_steps,
        "drop_rate": cell.drop_rate,
        "episodes": len(runs),
        "in_budget": c.in_budget(cell.latency_steps),
        **n,
        "rejections": dict(sorted(rejections.items())),
        "ages": ages,
        "action_l1": sum(r["l1_sum"] for r in runs) / l1_n if l1_n else None,
        "deadline_miss_rate": n["misses"] / n["delivered"] if n["delivered"] else None,
        "underrun_rate": n["underrun"] / n["autonomous"] if n["autonomous"] else None,
        **age_metrics(ages),
        "violation_examples": [x for r in runs for x in r["violation_examples"]][:5],
        "per_episode": [
            {
                "episode_index": r["episode_index"],
                "epoch": r["epoch"],
                "ticks": r["ticks"],
                "underrun_ticks": r["underrun"],
                "deadline_misses": r["misses"],
                "replans": r["replans"],
                "violations": r["violations"],
                "action_l1": r["l1_sum"] / r["l1_n"] if r["l1_n"] else None,
            }
            for r in runs
        ],
    }


def run_delay_drop(
    gate: Gate,
    ctx: RunContext,
    opts: GridOptions,
    c: TimingContract,
    cells: list[Cell],
    *,
    on_latency: Callable[[LatencyTimer, TimingContract], None] | None = None,
) -> GateResult:
    """delay_drop's fault grid ``cells`` (in grid order) on the logged plant: the test split's recorded
    episodes under the candidate's contract ``c``; ``on_latency`` gets the measured predict_chunk times."""
    episodes = recorded_episodes(ctx, opts.test_episodes)
    scale = action_scale(ctx.release)
    candidate = ctx.candidate

    def episode(ep: RecordedEpisode, local: WorkerLocal) -> tuple[list[dict[str, Any]], list[float]]:
        timer = LatencyTimer() if opts.measure_latency else None
        chunks = EpisodeChunks(candidate, timer)
        candidate.reset()
        stats = []
        for cell in cells:  # every profile on this episode, sharing its chunks
            r = replay(ep, c, cell.profile, chunks, default_fault_seed(ep.episode_index))
            stats.append(_episode_stats(ep, r, scale))
        return stats, timer.samples if timer is not None else []

    with ctx.progress("delay/drop (logged plant): episodes x profiles", len(episodes)) as advance:
        done = map_jobs(episode, episodes, ctx.parallel, advance)
    timer = LatencyTimer()
    per_cell: dict[str, list[dict[str, Any]]] = {cell.name: [] for cell in cells}
    for stats, samples in done:
        for cell, s in zip(cells, stats, strict=True):
            per_cell[cell.name].append(s)
        timer.samples.extend(samples)
    rows = {cell.name: _summarise(cell, per_cell[cell.name], c) for cell in cells}
    metrics = _metrics(rows, cells, opts)
    details = {
        "plant": "logged",
        "note": NO_SUCCESS,
        "contract": c.record(),
        "episodes": [e.episode_index for e in episodes],
        "timestamps": "frame n at n / fps (checked against the recorded timestamps)",
        "action_error_unit": "train std of each action dimension (the release's train statistics)",
        "profiles": {k: {kk: vv for kk, vv in v.items() if kk != "ages"} for k, v in rows.items()},
        "grid": {"latency_steps": opts.latency_steps, "drop_rates": opts.drop_rates},
        "measured_latency": "beside the artifacts: wall clock, outside the report hash"
        if opts.measure_latency
        else "not measured (measure_latency = false)",
    }
    artifact = ctx.write_artifact(
        "profiles", {"contract": c.record(), "plant": "logged", "profiles": details["profiles"]}
    )
    if on_latency is not None and opts.measure_latency:
        on_latency(timer, c)
    result = gate.result(
        ctx,
        metrics,
        details=details,
        artifacts=[artifact],
        evidence=_evidence(metrics, rows, c, len(episodes)),
    )
    return fail_on_violations(result, int(metrics["invariant_violations"]))


def profile_metrics(name: str, r: dict[str, Any]) -> dict[str, Any]:
    """The contract's metrics of one fault profile ``name``, closed loop or logged alike."""
    m: dict[str, Any] = {
        f"deadline_miss_rate.{name}": r["deadline_miss_rate"], f"stale_rejections.{name}": r["stale"],
        **{f"rejections.{reason}.{name}": r["rejections"].get(reason, 0) for reason in REASONS},
        f"replans.{name}": r["replans"], f"underrun_rate.{name}": r["underrun_rate"],
        f"fallback_activations.{name}": r["fallback"], f"invariant_violations.{name}": r["violations"]}
    m.update(age_metrics(r["ages"], f".{name}"))
    return m


def _metrics(rows: dict[str, dict[str, Any]], cells: list[Cell], opts: GridOptions) -> dict[str, Any]:
    m: dict[str, Any] = {}
    for name, r in rows.items():
        m[f"action_l1.{name}"] = r["action_l1"]
        m.update(profile_metrics(name, r))
    nominal = rows[cells[0].name]  # the grid is sorted: the lowest latency and drop rate
    budget = [r for r in rows.values() if r["in_budget"] and r["drop_rate"] <= opts.budget_drop_rate]

    def worst(key: str, rs: Sequence[dict[str, Any]]) -> float | None:
        vals = [r[key] for r in rs if r[key] is not None]
        return max(vals) if vals else None

    m["action_l1.nominal"] = nominal["action_l1"]
    m["action_l1.worst"] = worst("action_l1", list(rows.values()))
    in_budget = worst("action_l1", budget)
    m["action_l1_increase.in_budget"] = (
        in_budget - nominal["action_l1"]
        if in_budget is not None and nominal["action_l1"] is not None
        else 0.0
    )
    m["deadline_miss_rate.nominal"] = nominal["deadline_miss_rate"]
    m["underrun_rate.nominal"] = nominal["underrun_rate"]
    m["deadline_miss_rate.max"] = worst("deadline_miss_rate", list(rows.values()))
    m["underrun_rate.max"] = worst("underrun_rate", list(rows.values()))
    m["action_age_max_s.max"] = worst("action_age_max_s", list(rows.values()))
    m["action_age_p95_s.max"] = worst("action_age_p95_s", list(rows.values()))
    m["stale_rejections.total"] = sum(r["stale"] for r in rows.values())
    m["fallback_activations.total"] = sum(r["fallback"] for r in rows.values())
    m["invariant_violations"] = sum(r["violations"] for r in rows.values())
    m["ticks_checked"] = sum(r["ticks"] for r in rows.values())
    return m


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def _evidence(
    m: dict[str, Any], rows: dict[str, dict[str, Any]], c: TimingContract, episodes: int
) -> dict[str, str]:
    reasons: dict[str, int] = {}
    for r in rows.values():
        for k, v in r["rejections"].items():
            reasons[k] = reasons.get(k, 0) + v
    by_reason = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "none"
    held = (
        "never executed"
        if m["invariant_violations"] == 0
        else f"EXECUTED {m['invariant_violations']} time(s)"
    )
    return {
        "no_expired_chunk": (
            f"logged plant ({episodes} recorded test episodes, open loop): {m['ticks_checked']} control "
            f"ticks over {len(rows)} fault profiles, each checked by the invariant monitor: an expired or "
            f"rejected chunk was {held}; refused or dropped chunks by reason: {by_reason}; oldest executed "
            f"action {_fmt(m['action_age_max_s.max'])} s, max_age {c.max_age_steps} ticks "
            f"({c.max_age_steps * c.period:g} s)"
        ),
        "reported_together": (
            f"{NO_SUCCESS}. Per fault profile: |sent - recorded action| in train std (nominal "
            f"{_fmt(m['action_l1.nominal'])}, worst {_fmt(m['action_l1.worst'])}, in-budget increase "
            f"{_fmt(m['action_l1_increase.in_budget'])}), deadline misses (max rate "
            f"{_fmt(m['deadline_miss_rate.max'])}), underruns/fallback, stale rejections and action age"
        ),
    }


def delay_drop_tables(result: ResultJson) -> list[Table]:
    profiles = (result.get("details") or {}).get("profiles") or {}
    header = [
        "latency (steps)",
        "drop",
        "in budget",
        "|sent - recorded| (train std)",
        "deadline misses",
        "stale rejections (by reason)",
        "underrun rate",
        "fallbacks",
        "age p50/p95/max (ms)",
        "invariant violations",
    ]
    rows = []
    for p in sorted(profiles.values(), key=lambda p: (p["latency_steps"], p["drop_rate"])):
        reasons = ", ".join(f"{k} {v}" for k, v in sorted((p.get("rejections") or {}).items())) or "none"
        rows.append(
            [
                str(p["latency_steps"]),
                f"{p['drop_rate']:g}",
                "yes" if p.get("in_budget") else "no",
                table_cell(p.get("action_l1")),
                f"{p['misses']}/{p['delivered']}",
                f"{p['stale']} ({reasons})",
                table_cell(p.get("underrun_rate")),
                str(p["fallback"]),
                "/".join(table_cell(p.get(f"action_age_{q}_s"), 1000.0) for q in ("p50", "p95", "max")),
                str(p["violations"]),
            ]
        )
    return [(f"Delay/drop on the logged plant ({NO_SUCCESS})", header, rows)] if rows else []


def delay_drop_figures(result: ResultJson) -> list[Figure]:
    profiles = (result.get("details") or {}).get("profiles") or {}
    if not profiles:
        return []
    fig, axes = subplots(8.0, 2.6, 1, 3)
    colors = [CANDIDATE, BASELINE, EXPERT, "#2ca02c", "#9467bd"]
    for j, drop in enumerate(sorted({p["drop_rate"] for p in profiles.values()})):
        rows = sorted(
            (p for p in profiles.values() if p["drop_rate"] == drop), key=lambda p: p["latency_steps"]
        )
        for ax, key in zip(axes.flat, ("action_l1", "deadline_miss_rate", "underrun_rate"), strict=True):
            ax.plot(
                [p["latency_steps"] for p in rows],
                [np.nan if p.get(key) is None else p[key] for p in rows],
                "o-",
                ms=3,
                color=colors[j % len(colors)],
                label=f"drop {drop:g}",
            )
    for ax, name in zip(
        axes.flat, ("|sent - recorded| (train std)", "deadline-miss rate", "underrun rate"), strict=True
    ):
        ax.set_xlabel("injected latency (control steps)")
        ax.set_title(name)
    axes.flat[0].legend(fontsize=6)
    return [("Logged plant under latency and drop (open loop: no success measured)", svg(fig))]
