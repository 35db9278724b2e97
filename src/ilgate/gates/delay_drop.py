"""delay_drop: are stale chunks rejected safely under latency and loss? (004 §4, §5.2)

Closed-loop robosuite rollouts through the one rollout path (``closed_loop.rollout``: the
policy's chunks pass ``runtime.ChunkPipeline``, the simulated clock and fault model, into the
``ChunkExecutor`` under the checkpoint's own timing, and a rejection or phase change that leaves
nothing to run requests a new chunk at once), over a grid of fault profiles: injected inference
latency of 0-8 control steps x chunk drop rates (the grid is the gate file's). Latency exists
only in the runner, as arrival times; the policy is called synchronously and never sleeps. Every
profile runs the same episode seeds (matched) and calibration epochs, and the same fault seed per
episode, so drop draws nest as the rate grows (per request index; replans shift the index). The
fault-free profile (latency 0, drop 0) is the simulation gate's: the same seeds give the same
episodes.

Per profile ("lat{L}_drop{pct}", e.g. ``lat4_drop25``): ``success_rate``,
``deadline_miss_rate`` (chunks arriving after obs_time + deadline, per delivery),
``stale_rejections`` (stale, reordered, duplicate, phase-changed, state-diverged),
``rejections.<reason>`` (every reason the executor knows, refused at arrival or dropped from
the queue, zeros included), ``replans``, ``underrun_rate`` (autonomous ticks served by the
fallback), ``fallback_activations``,
``action_age_p50_s/_p95_s/_max_s`` (tick time - observation time of what ran, sim clock),
``projection_rate`` and ``invariant_violations``.

Summaries: ``success_rate.nominal``, ``deadline_miss_rate.nominal`` and ``underrun_rate.nominal``
(the lowest latency and drop), ``success_rate.worst``,
``success_loss.in_budget`` (nominal minus the worst profile in budget: latency <= the deadline,
request_every = H_e ticks, and drop <= ``budget_drop_rate``; see ``gates.timing``),
``deadline_miss_rate.max``, ``underrun_rate.max``, ``action_age_max_s.max``, ``stale_rejections.total``,
``fallback_activations.total``, ``invariant_violations`` and ``ticks_checked``.

The hard invariant — no executed action comes from an expired or rejected chunk — is checked
by ``runtime.InvariantMonitor`` after every tick; any violation fails the gate whatever the
thresholds say.

Hashed metrics use the injected latencies only. The policy's measured ``predict_chunk`` wall
time on this machine (also in control steps, floor(latency / period)) is written to
``measured_latency.unhashed.json`` beside the artifacts, outside the report's hash, with
whether the grid covers its p95. A failure returns to the client/server contract.

With ``plant = "logged"`` (no simulator, issue 20) the same grid runs on the test split's recorded
episodes, open loop (``gates.logged``): the same timing metrics, and instead of success the
executed-vs-recorded action error in train-std units (``action_l1.*``, ``action_l1_increase.in_budget``);
no ``success_rate`` or ``projection_rate`` is reported, and the evidence says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from ilgate.fsio import atomic_write_json
from ilgate.gate_file import SEED_LIMIT, GateOptions
from ilgate.gates import camera_faults as camf
from ilgate.gates import logged_delay_drop as logged
from ilgate.gates.base import Gate, GateSummary, Metric, RunContext, reads
from ilgate.gates.closed_loop import Episode, default_fault_seed, episode_epoch, rollout
from ilgate.gates.timing import (
    LatencyTimer,
    TimingOptions,
    age_metrics,
    check_epochs,
    fail_on_violations,
    held_out_epochs,
    histogram,
    keys,
    policy_fn,
    timing_contract,
)
from ilgate.parallel import WorkerLocal, map_jobs
from ilgate.report.plots import BASELINE, CANDIDATE, EXPERT, stairs, subplots, svg
from ilgate.report.section import Figure, ResultJson, Table, cell
from ilgate.runtime import ConstantLatency, FaultProfile, LogNormalLatency
from ilgate.sim import registry
from ilgate.verdicts import Frozen, GateResult, GateStatus

MEASURED_FILE = "measured_latency.unhashed.json"


class DelayDropOptions(TimingOptions):
    seed: int = Field(2_000_000, ge=0, lt=SEED_LIMIT,
                      description="first episode seed (release seeds are skipped)")
    episodes: int = Field(2, ge=1, description="episodes per fault profile (the same seeds in every profile)")
    horizon: int | None = Field(None, ge=1, description="max control steps (None: the task card's)")
    latency_steps: list[int] = Field(
        [0, 2, 4, 8], min_length=1, description="injected inference latency, ticks"
    )
    drop_rates: list[float] = Field([0.0, 0.25], min_length=1, description="chance a chunk never arrives")
    latency_sigma: float = Field(0.0, ge=0, description="> 0: log-normal latency with median latency_steps")
    jitter_steps: float = Field(0.0, ge=0, description="extra transport delay, uniform in [0, jitter] ticks")
    reorder_prob: float = Field(
        0.0, ge=0, le=1, description="chance a chunk is held back 1-2 request periods"
    )
    duplicate_prob: float = Field(0.0, ge=0, le=1, description="chance a chunk arrives twice")
    budget_drop_rate: float = Field(0.0, ge=0, le=1, description="largest drop rate inside the design budget")
    measure_latency: bool = Field(True, description="time predict_chunk (recorded outside the hash)")
    # No "auto": the gate file states which evidence it asks for. A release without a simulator
    # is skipped under "sim" (it blocks promotion) rather than quietly judged open loop.
    plant: Literal["sim", "logged"] = Field(
        "sim", description="sim: closed loop in robosuite; logged: the recorded test episodes, open loop "
                           "(gates.logged; no success is measured)")
    test_episodes: int | None = Field(
        None, ge=1, description="logged plant: the first N test episodes (None: all of them)")
    camera_faults: list[Literal["stale", "drop", "swap"]] = Field(
        ["stale", "drop", "swap"], description="camera faults run at the nominal profile when the checkpoint "
                                               "reads cameras (gates.camera_faults); [] for none")
    camera_stale_steps: int = Field(4, ge=1, description="stale: ticks by which every frame lags the state")
    camera_drop_rate: float = Field(0.25, gt=0, lt=1, description="drop: chance a tick's frame is lost")

    @field_validator("latency_steps")
    @classmethod
    def _latencies(cls, v: list[int]) -> list[int]:
        if any(x < 0 for x in v) or len(set(v)) != len(v):
            raise ValueError(f"latency_steps must be distinct and >= 0, got {v}")
        return sorted(v)

    @field_validator("drop_rates")
    @classmethod
    def _drops(cls, v: list[float]) -> list[float]:
        if any(not 0 <= x < 1 for x in v) or len(set(v)) != len(v):
            raise ValueError(f"drop_rates must be distinct and in [0, 1), got {v}")
        return sorted(v)


class ProfileOutcome(Frozen):
    """One fault profile's closed loop, as the hardware card derives abort thresholds from it."""

    latency_steps: int
    drop_rate: float
    in_budget: bool  # latency <= the contract's deadline
    deadline_miss_rate: float | None
    underrun_rate: float | None
    action_age_max_s: float | None


class DelayDropSummary(GateSummary):
    profiles: tuple[ProfileOutcome, ...]  # in grid order (latency, then drop rate)


def cell_name(latency: int, drop: float) -> str:
    return f"lat{latency}_drop{round(drop * 100):02d}"


COUNTS = (
    "success",
    "ticks",
    "autonomous",
    "underrun",
    "fallback",
    "stale",
    "misses",
    "delivered",
    "accepted",
    "dropped_in_transport",
    "projection",
    "violations",
    "replans",
)


def episode_stats(ep: Episode) -> dict[str, Any]:
    """What a profile adds up from one rollout (computed where the rollout ran: a worker)."""
    res = ep.run
    m, p = res.metrics, res.pipeline
    return {"seed": ep.seed, "epoch": ep.epoch,
            "success": int(bool(res.success)), "ticks": res.ticks, "autonomous": m.autonomous_ticks,
            "underrun": m.underrun_ticks, "fallback": m.fallback_activations, "stale": m.stale_rejections,
            "misses": m.deadline_misses, "delivered": p.delivered, "accepted": m.accepted,
            "dropped_in_transport": p.dropped, "projection": sum(r.projection_active for r in ep.records),
            "violations": len(res.violations), "replans": ep.replans,
            "violation_examples": list(res.violations[:3]), "rejections": ep.rejections(),
            "ages": [x.age for x in res.trail if x.age is not None]}


class DelayDropGate(Gate):
    name = "delay_drop"
    simulated = True
    owner = "client/server contract"
    Options = DelayDropOptions
    # Per profile ".lat{L}_drop{pct}"; summaries ".nominal", ".worst", ".in_budget", ".max", ".total".
    metrics = (
        Metric("success_rate.*", "fraction", "unassisted success per profile; .nominal, .worst"),
        Metric(
            "success_loss.*", "fraction", ".in_budget: nominal success minus the worst in-budget profile's"
        ),
        Metric("deadline_miss_rate.*", "fraction", "chunks arriving after obs_time + deadline, per delivery"),
        Metric(
            "stale_rejections.*",
            "count",
            "chunks refused as stale, reordered, duplicate, phase- or state-changed",
        ),
        Metric("rejections.*", "count", ".<reason>.<profile>: chunks refused or dropped for that reason"),
        Metric("replans.*", "count", "chunks requested at once because nothing queued could serve a tick"),
        Metric("underrun_rate.*", "fraction", "autonomous ticks served by the fallback"),
        Metric("fallback_activations.*", "count", "times the fallback took over"),
        Metric("action_age_*", "s", "tick time minus observation time of what ran (p50/p95/max, sim clock)"),
        Metric("projection_rate.*", "fraction", "ticks where the safety projection changed the action"),
        Metric(
            "invariant_violations",
            "count",
            "executed actions from an expired or rejected chunk (fails the gate)",
        ),
        Metric("invariant_violations.*", "count", "the same, per profile"),
        Metric("ticks_checked", "count", "control ticks the invariant monitor checked"),
        *logged.DELAY_DROP_METRICS,
    )
    # A metric a run did not report is left out of its headline: the logged plant has action_l1, not success.
    headline = ("invariant_violations", "ticks_checked", "success_rate.nominal", "success_rate.worst",
                "success_loss.in_budget", "action_l1.nominal", "action_l1_increase.in_budget",
                "deadline_miss_rate.max", "underrun_rate.max")
    checklist = ("no_expired_chunk", "reported_together")
    ladder_metric = "success_loss.in_budget"
    Summary = DelayDropSummary

    def needs_simulator(self, options: GateOptions) -> bool:
        return not (isinstance(options, DelayDropOptions) and options.plant == "logged")

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(DelayDropOptions)
        card = ctx.release.task_card
        if opts.plant == "logged":
            c = timing_contract(ctx, opts)
            grid = [logged.Cell(cell_name(lat, drop), lat, drop, self._profile(opts, c, lat, drop))
                    for lat in opts.latency_steps for drop in opts.drop_rates]
            def on_latency(timer: LatencyTimer, c) -> None:
                self._write_measured(ctx, timer, c, opts)

            return logged.run_delay_drop(self, ctx, opts, c, grid, on_latency=on_latency)
        if not registry.has_simulator(card):
            return self.skip(
                ctx, f"task {card.task!r} has no simulator here (known: {', '.join(registry.known())}); "
                     'plant = "logged" replays the recorded test episodes instead'
            )
        c = timing_contract(ctx, opts)
        state_key, _, _ = keys(ctx)
        epochs = held_out_epochs(ctx.release)
        check_epochs(self.name, epochs, card)
        horizon = opts.horizon or card.horizon
        cells = [(lat, drop) for lat in opts.latency_steps for drop in opts.drop_rates]
        timer = LatencyTimer()
        profiles = {cell_name(lat, drop): self._profile(opts, c, lat, drop) for lat, drop in cells}
        candidate = ctx.candidate
        cameras = ctx.cameras
        env_key = ("delay_drop", card.task, card.controller, horizon, tuple(c.key for c in cameras))

        def episode(job: tuple[str, int, int], local: WorkerLocal) -> tuple[dict[str, Any], list[float]]:
            cell, i, seed = job
            env = local.get(env_key, lambda: registry.make_env(card.task, ctx.seeds[0], horizon=horizon,
                                                           controller=card.controller, cameras=cameras))
            mine = LatencyTimer()  # this job's samples; the worker's own clock, merged in job order
            predict = mine.wrap(policy_fn(candidate)) if opts.measure_latency else policy_fn(candidate)
            ep = rollout(env, candidate, seed, c, task_card=card, state_key=state_key,
                         epoch=episode_epoch(epochs, i), profile=profiles[cell],
                         fault_seed=default_fault_seed(seed), predict=predict)
            return episode_stats(ep), mine.samples

        jobs = [(cell_name(lat, drop), i, seed) for lat, drop in cells for i, seed in enumerate(ctx.seeds)]
        with ctx.progress("delay/drop: profiles x episodes", len(jobs)) as advance:
            done = map_jobs(episode, jobs, ctx.parallel, advance)
        per_cell: dict[str, list[dict[str, Any]]] = {name: [] for name in profiles}
        for (profile, _, _), (stats, samples) in zip(jobs, done, strict=True):
            per_cell[profile].append(stats)
            timer.samples.extend(samples)
        rows: dict[str, dict[str, Any]] = {
            cell_name(lat, drop): self._summarise(lat, drop, per_cell[cell_name(lat, drop)], c)
            for lat, drop in cells
        }
        camera_rows, camera_skipped = self._camera_faults(
            ctx, opts, c, profiles, episode_env=(env_key, cameras), state_key=state_key, epochs=epochs,
            horizon=horizon)

        metrics = self._metrics(rows, c, opts)
        metrics.update(self._camera_metrics(camera_rows, metrics))
        violations = int(metrics["invariant_violations"])
        details = {
            "contract": c.record(),
            "seeds": list(ctx.seeds),
            "calibration_epochs": epochs,
            "horizon": horizon,
            "profiles": {k: {kk: vv for kk, vv in v.items() if kk not in ("ages",)} for k, v in rows.items()},
            "grid": {"latency_steps": opts.latency_steps, "drop_rates": opts.drop_rates},
            "age_histogram": {
                k: histogram(v["ages"], (np.arange(c.max_age_steps + 2) - 0.5) * c.period)
                for k, v in rows.items()
            },
            "measured_latency": f"{MEASURED_FILE} beside the artifacts: wall clock, outside the report hash"
            if opts.measure_latency
            else "not measured (measure_latency = false)",
        }
        if camera_rows or camera_skipped:
            details["camera_faults"] = {k: {kk: vv for kk, vv in v.items() if kk != "ages"}
                                        for k, v in camera_rows.items()}
            details["camera_faults_not_run"] = camera_skipped
        artifact = ctx.write_artifact("profiles", {"contract": c.record(), "profiles": details["profiles"]})
        if opts.measure_latency:
            self._write_measured(ctx, timer, c, opts)
        result = self.result(ctx, metrics, details=details, artifacts=[artifact],
                             evidence=self._evidence(metrics, rows, c, len(ctx.seeds)))
        return fail_on_violations(result, violations)

    def summarize(self, result: GateResult, artifacts_dir: Path) -> DelayDropSummary | None:
        """Each profile's outcome in grid order, from the result's profiles (None: it did not run)."""
        if result.status == GateStatus.SKIPPED or "profiles" not in result.details:
            return None
        grid, profiles = result.details["grid"], result.details["profiles"]
        return DelayDropSummary(profiles=tuple(
            ProfileOutcome(**{k: profiles[cell_name(lat, drop)][k] for k in ProfileOutcome.model_fields})
            for lat in grid["latency_steps"] for drop in grid["drop_rates"]))

    # ---- camera faults ----------------------------------------------------------------------
    def _camera_faults(self, ctx: RunContext, opts: DelayDropOptions, c, profiles, *, episode_env,
                       state_key: str, epochs, horizon: int | None) -> tuple[dict[str, dict], dict[str, str]]:
        """Each camera fault at the nominal profile, on the same seeds: rows like a profile's, plus the
        frames withheld; and the faults that do not apply, with why."""
        env_key, cameras = episode_env
        shapes: dict[str, tuple[int, ...]] = {cam.key: (cam.height, cam.width) for cam in cameras
                  if cam.key in reads(ctx.candidate)}
        skipped: dict[str, str] = {f: why for f in opts.camera_faults
                                   if (why := camf.applicable(f, shapes)) is not None}
        faults = [f for f in opts.camera_faults if f not in skipped]
        if not faults:
            return {}, skipped if shapes else {}
        card, candidate = ctx.release.task_card, ctx.candidate
        lat0, drop0 = opts.latency_steps[0], opts.drop_rates[0]
        nominal = profiles[cell_name(lat0, drop0)]

        def episode(job: tuple[str, int, int], local: WorkerLocal) -> dict[str, Any]:
            fault, i, seed = job
            env = local.get(env_key, lambda: registry.make_env(card.task, ctx.seeds[0], horizon=horizon,
                                                           controller=card.controller, cameras=cameras))
            faulty = camf.CameraFaultEnv(env, fault, list(shapes), seed, stale_steps=opts.camera_stale_steps,
                                         drop_rate=opts.camera_drop_rate)
            ep = rollout(faulty, candidate, seed, c, task_card=card, state_key=state_key,  # type: ignore[arg-type]
                         epoch=episode_epoch(epochs, i), profile=nominal, fault_seed=default_fault_seed(seed),
                         predict=policy_fn(candidate))
            return {**episode_stats(ep), "lost_frames": faulty.lost, "shown_frames": faulty.shown}

        jobs = [(f, i, seed) for f in faults for i, seed in enumerate(ctx.seeds)]
        with ctx.progress("delay/drop: camera faults x episodes", len(jobs)) as advance:
            done = map_jobs(episode, jobs, ctx.parallel, advance)
        rows = {}
        for f in faults:
            runs = [d for (g, _, _), d in zip(jobs, done, strict=True) if g == f]
            row = self._summarise(lat0, drop0, runs, c)
            row.update(camera_fault=f, lost_frames=sum(r["lost_frames"] for r in runs),
                       shown_frames=sum(r["shown_frames"] for r in runs),
                       stale_steps=opts.camera_stale_steps if f == "stale" else None,
                       frame_drop_rate=opts.camera_drop_rate if f == "drop" else None)
            rows[camf.cell_name(f, opts.camera_stale_steps, opts.camera_drop_rate)] = row
        return rows, skipped

    @staticmethod
    def _camera_metrics(rows: dict[str, dict[str, Any]], m: dict[str, Any]) -> dict[str, Any]:
        if not rows:
            return {}
        out: dict[str, Any] = {}
        for name, r in rows.items():
            out[f"success_rate.{name}"] = r["success_rate"]
            out.update(logged.profile_metrics(name, r))
        out["success_loss.camera"] = m["success_rate.nominal"] - min(r["success_rate"] for r in rows.values())
        # One invariant over every tick the gate ran, camera faults included.
        out["invariant_violations"] = m["invariant_violations"] + sum(r["violations"] for r in rows.values())
        out["ticks_checked"] = m["ticks_checked"] + sum(r["ticks"] for r in rows.values())
        return out

    # ---- pieces -----------------------------------------------------------------------------
    @staticmethod
    def _profile(opts: DelayDropOptions, c, lat: int, drop: float) -> FaultProfile:
        seconds = lat * c.period
        latency = (LogNormalLatency(median=seconds, sigma=opts.latency_sigma)
                   if opts.latency_sigma > 0 and lat > 0 else ConstantLatency(seconds=seconds))
        return FaultProfile(control_hz=c.control_hz, request_every=c.request_every, latency=latency,
                            jitter=opts.jitter_steps * c.period, drop_prob=drop,
                            reorder_prob=opts.reorder_prob, duplicate_prob=opts.duplicate_prob)

    @staticmethod
    def _summarise(lat: int, drop: float, runs: list[dict[str, Any]], c) -> dict[str, Any]:
        """One profile's episodes (``episode_stats`` rows, in seed order) added up."""
        ages: list[float] = []
        rejections: dict[str, int] = {}
        n = {k: 0 for k in COUNTS}
        examples: list[str] = []
        episodes = []
        for ep in runs:
            for k in COUNTS:
                n[k] += ep[k]
            examples += ep["violation_examples"]
            for reason, count in ep["rejections"].items():
                if count:
                    rejections[reason] = rejections.get(reason, 0) + count
            ages += ep["ages"]
            episodes.append({"seed": ep["seed"], "epoch": ep["epoch"], "success": bool(ep["success"]),
                             "ticks": ep["ticks"], "underrun_ticks": ep["underrun"],
                             "deadline_misses": ep["misses"], "replans": ep["replans"],
                             "violations": ep["violations"]})
        row = {"latency_steps": lat, "drop_rate": drop, "episodes": len(runs), "in_budget": c.in_budget(lat),
               **n, "rejections": dict(sorted(rejections.items())), "ages": ages,
               "success_rate": n["success"] / len(runs) if runs else None,
               "deadline_miss_rate": n["misses"] / n["delivered"] if n["delivered"] else None,
               "underrun_rate": n["underrun"] / n["autonomous"] if n["autonomous"] else None,
               "projection_rate": n["projection"] / n["ticks"] if n["ticks"] else None,
               **age_metrics(ages), "violation_examples": examples[:5], "per_episode": episodes}
        return row

    @staticmethod
    def _metrics(rows: dict[str, dict[str, Any]], c, opts: DelayDropOptions) -> dict[str, Any]:
        m: dict[str, Any] = {}
        for name, r in rows.items():
            m[f"success_rate.{name}"] = r["success_rate"]
            m[f"projection_rate.{name}"] = r["projection_rate"]
            m.update(logged.profile_metrics(name, r))
        nominal = rows[cell_name(opts.latency_steps[0], opts.drop_rates[0])]
        budget = [r for r in rows.values() if r["in_budget"] and r["drop_rate"] <= opts.budget_drop_rate]
        rates = [r["success_rate"] for r in rows.values()]

        def worst(key: str) -> float | None:
            vals = [r[key] for r in rows.values() if r[key] is not None]
            return max(vals) if vals else None

        m["success_rate.nominal"] = nominal["success_rate"]
        # The lowest-latency, lowest-drop profile: it misses a deadline or runs dry only when the
        # grid's first latency (the inference time the gate file assumes) is beyond the deadline.
        m["deadline_miss_rate.nominal"] = nominal["deadline_miss_rate"]
        m["underrun_rate.nominal"] = nominal["underrun_rate"]
        m["success_rate.worst"] = min(rates)
        m["success_loss.in_budget"] = (nominal["success_rate"] - min(r["success_rate"] for r in budget)
                                       if budget else 0.0)
        m["deadline_miss_rate.max"] = worst("deadline_miss_rate")
        m["underrun_rate.max"] = worst("underrun_rate")
        m["action_age_max_s.max"] = worst("action_age_max_s")
        m["action_age_p95_s.max"] = worst("action_age_p95_s")
        m["stale_rejections.total"] = sum(r["stale"] for r in rows.values())
        m["fallback_activations.total"] = sum(r["fallback"] for r in rows.values())
        m["invariant_violations"] = sum(r["violations"] for r in rows.values())
        m["ticks_checked"] = sum(r["ticks"] for r in rows.values())
        return m

    @staticmethod
    def _evidence(m: dict[str, Any], rows: dict[str, dict[str, Any]], c, episodes: int) -> dict[str, str]:
        reasons: dict[str, int] = {}
        for r in rows.values():
            for k, v in r["rejections"].items():
                reasons[k] = reasons.get(k, 0) + v
        by_reason = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "none"
        held = "never executed" if m["invariant_violations"] == 0 else \
            f"EXECUTED {m['invariant_violations']} time(s)"
        nominal = next(iter(rows.values()))
        return {
            "no_expired_chunk": (
                f"{m['ticks_checked']} control ticks over {len(rows)} fault profiles x {episodes} episodes, "
                f"each checked by the invariant monitor: an expired or rejected chunk was {held}; "
                f"refused or dropped chunks by reason: {by_reason}; oldest executed action "
                f"{_fmt(m['action_age_max_s.max'])} s, max_age {c.max_age_steps} ticks "
                f"({c.max_age_steps * c.period:g} s)"),
            "reported_together": (
                f"per fault profile: unassisted success, deadline misses, underruns/fallback, stale "
                f"rejections, projection rate and action age (nominal {nominal['latency_steps']} ticks: "
                f"success {_fmt(nominal['success_rate'])}, worst profile {_fmt(m['success_rate.worst'])}, "
                f"max deadline-miss rate {_fmt(m['deadline_miss_rate.max'])})"),
        }

    @staticmethod
    def _write_measured(ctx: RunContext, timer: LatencyTimer, c, opts: DelayDropOptions) -> None:
        summary = timer.summary(c.period)
        covered = summary.get("p95_steps") is not None and summary["p95_steps"] <= max(opts.latency_steps)
        atomic_write_json(ctx.artifacts_dir / MEASURED_FILE, {
            "what": "wall time of predict_chunk on this machine; not hashed (it varies run to run)",
            "clock_domain": "monotonic (time.perf_counter) on this host",
            "control_period_s": c.period, "summary": summary,
            "grid_covers_p95": covered, "grid_latency_steps": opts.latency_steps,
            "samples_s": timer.samples[:2000]})


    # ---- its part of the report -------------------------------------------------------------
    def tables(self, result: ResultJson) -> list[Table]:
        if (result.get("details") or {}).get("plant") == "logged":
            return logged.delay_drop_tables(result)
        profiles = (result.get("details") or {}).get("profiles") or {}
        if not profiles:
            return []
        header = ["latency (steps)", "drop", "in budget", "success", "deadline misses",
                  "stale rejections (by reason)", "underrun rate", "fallbacks", "age p50/p95/max (ms)",
                  "invariant violations"]
        rows = []
        for p in sorted(profiles.values(), key=lambda p: (p["latency_steps"], p["drop_rate"])):
            reasons = ", ".join(f"{k} {v}" for k, v in sorted((p.get("rejections") or {}).items())) or "none"
            rows.append(
                [
                    str(p["latency_steps"]),
                    f"{p['drop_rate']:g}",
                    "yes" if p.get("in_budget") else "no",
                    f"{p['success']}/{p['episodes']}",
                    f"{p['misses']}/{p['delivered']}",
                    f"{p['stale']} ({reasons})",
                    cell(p.get("underrun_rate")),
                    str(p["fallback"]),
                    "/".join(cell(p.get(f"action_age_{q}_s"), 1000.0) for q in ("p50", "p95", "max")),
                    str(p["violations"]),
                ]
            )
        tables = [("Delay/drop: closed loop per fault profile", header, rows)]
        cams = (result.get("details") or {}).get("camera_faults") or {}
        if cams:
            cam_header = ["camera fault", "frames withheld", "success", "deadline misses",
                          "stale rejections", "underrun rate", "invariant violations"]
            cam_rows = [[name, f"{p['lost_frames']}/{p['shown_frames']}" if p["camera_fault"] == "drop"
                         else "-", f"{p['success']}/{p['episodes']}", f"{p['misses']}/{p['delivered']}",
                         str(p["stale"]), cell(p.get("underrun_rate")), str(p["violations"])]
                        for name, p in sorted(cams.items())]
            title = "Delay/drop: camera faults at the nominal profile (the executor's rules unchanged)"
            tables.append((title, cam_header, cam_rows))
        return tables

    def figures(self, result: ResultJson) -> list[Figure]:
        d = result.get("details") or {}
        if d.get("plant") == "logged":
            return logged.delay_drop_figures(result)
        profiles = d.get("profiles") or {}
        if not profiles:
            return []
        figs: list[Figure] = []
        drops = sorted({p["drop_rate"] for p in profiles.values()})
        fig, axes = subplots(8.0, 2.6, 1, 3)
        colors = [CANDIDATE, BASELINE, EXPERT, "#2ca02c", "#9467bd"]
        for j, drop in enumerate(drops):
            rows = sorted(
                (p for p in profiles.values() if p["drop_rate"] == drop), key=lambda p: p["latency_steps"]
            )
            lat = [p["latency_steps"] for p in rows]
            for ax, key in zip(
                axes.flat, ("success_rate", "deadline_miss_rate", "underrun_rate"), strict=True
            ):
                y = [np.nan if p.get(key) is None else p[key] for p in rows]
                ax.plot(lat, y, "o-", ms=3, color=colors[j % len(colors)], label=f"drop {drop:g}")
        for ax, name in zip(axes.flat, ("success rate", "deadline-miss rate", "underrun rate"), strict=True):
            ax.set_xlabel("injected latency (control steps)")
            ax.set_title(name)
            ax.set_ylim(-0.05, 1.05)
        axes.flat[0].legend(fontsize=6)
        budget = (d.get("contract") or {}).get("absorbable_latency_steps")
        if budget is not None:
            for ax in axes.flat:
                ax.axvline(budget + 0.5, color="#bbbbbb", ls="--", lw=0.8)
        figs.append(("Closed loop under latency and drop (dashed: latency the chunk can absorb)", svg(fig)))
        hists = d.get("age_histogram") or {}
        nominal_drop = drops[0]
        fig, ax = subplots(6.4, 2.4)
        drawn = False
        for j, (name, p) in enumerate(sorted(profiles.items(), key=lambda kv: kv[1]["latency_steps"])):
            if p["drop_rate"] == nominal_drop and name in hists:
                drawn |= stairs(
                    ax[0, 0],
                    hists[name],
                    f"latency {p['latency_steps']}",
                    colors[j % len(colors)],
                    scale=1000.0,
                )
        if drawn:
            ax[0, 0].set_xlabel("end-to-end action age (ms, sim clock)")
            ax[0, 0].set_ylabel("ticks")
            ax[0, 0].legend(fontsize=6)
            figs.append((f"Executed action age per injected latency (drop {nominal_drop:g})", svg(fig)))
        return figs


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"
