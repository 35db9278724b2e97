"""sequence_replay: are chunks and aggregation continuous on recorded test windows? (004 §5.2)

Each test-split episode is replayed open loop: at every tick the stored (observed) frame is the
plant's state, the policy predicts a chunk, and the chunk executor serves the ticks under the
checkpoint's own timing (request every H_e, replace or aggregate; a rejected or phase-invalidated
queue requests a new chunk at once, as in closed loop). Nothing moves, so what is measured is the
chunking itself. The baseline, when given, is replayed on the same episodes and ticks under its
own contract, so both arms are judged on what their executors would send:

- **jerk**: the action derivative's jump |a_t - a_{t-1}| (pose part) across a chunk boundary
  (the newest contributing chunk changed) against within a chunk, and against the expert's
  own change on the same ticks. OSC deltas act as velocity commands, so a jump is a step in
  commanded acceleration.
- **overlap disagreement**: chunks conditioned one tick apart predict the same future ticks;
  how far apart are those predictions (pose part, normalised OSC units)?
- **action age**: tick time - observation time of what ran (p50/p95/max, sim clock).
- **endpoint error**: over consecutive windows of ``horizon_steps`` ticks (the same windows for
  every arm, whatever its K and H_e), distance (m) between the displacement the executed actions
  command and the expert's over the same ticks.

A failure returns to the horizon/aggregation config (004 §5.2).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from ilgate.gates.base import Gate, GateResult, Metric, RunContext
from ilgate.gates.timing import (
    MotionScale,
    TimingOptions,
    age_metrics,
    fail_on_violations,
    histogram,
    keys,
    motion_scale,
    osc_position,
    policy_fn,
    timing_contract,
)
from ilgate.release.frames import read_frames
from ilgate.release.robot import RobotCard
from ilgate.report.plots import CANDIDATE, EXPERT, stairs, subplots, svg
from ilgate.report.section import Figure, ResultJson
from ilgate.runtime import ChunkPipeline, ConstantLatency, FaultProfile, PlantStep
from ilgate.sim.tasks import PHASE_KEY, POS_SCALE

TRACE_TICKS = 160  # ticks of the first episode kept for the report's trace plot


class SequenceReplayOptions(TimingOptions):
    windows: int | None = Field(4, ge=1, description="test episodes replayed (None = all of them)")
    max_ticks: int | None = Field(None, ge=2, description="replay at most this many ticks of each episode")
    latency_steps: int = Field(0, ge=0, description="ticks between a request and its chunk's arrival")
    horizon_steps: int = Field(10, ge=1, description="ticks per endpoint window, the same for every arm")


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


class SequenceReplayGate(Gate):
    name = "sequence_replay"
    owner = "horizon/aggregation config"
    Options = SequenceReplayOptions
    metrics = (
        Metric(
            "jerk.*",
            "motion units",
            "|a_t - a_(t-1)| over the motion dimensions (the card's unit, or train std when they differ): "
            ".boundary, .within, .expert; .ratio and .boundary_vs_expert are ratios",
        ),
        Metric(
            "overlap_disagreement*",
            "motion units",
            "chunks one tick apart on the ticks both predict (mean, _p95)",
        ),
        Metric("action_age_*", "s", "tick time minus observation time of what ran (p50/p95/max, sim clock)"),
        Metric(
            "endpoint_error*",
            "m / motion units",
            "displacement of the executed actions against the expert's over each window of horizon_steps "
            "ticks (mean, _p95): endpoint_error_m for OSC pose deltas, endpoint_error in motion units",
        ),
        Metric("tracking_l1", "card units", "mean |executed - expert| on ticks a chunk served"),
        Metric("underrun_rate", "fraction", "autonomous ticks served by the fallback"),
        Metric("stale_rejections", "count", "chunks the executor refused"),
        Metric(
            "invariant_violations",
            "count",
            "executed actions from an expired or rejected chunk (fails the gate)",
        ),
        Metric("windows", "count", "test episodes replayed"),
    )
    headline = ("jerk.boundary", "jerk.within", "jerk.ratio", "jerk.boundary_vs_expert",
                "overlap_disagreement", "action_age_p95_s", "endpoint_error_m", "underrun_rate")
    ladder_metric = "jerk.boundary"

    def cannot_report(self, metric: str, space: RobotCard) -> str | None:
        if metric.startswith("endpoint_error") and metric.endswith("_m") != osc_position(space):
            return ("endpoint_error_m / endpoint_error_p95_m are for OSC pose deltas, endpoint_error / "
                    "endpoint_error_p95 (motion units) for any other action space; this one is "
                    f"{space.action_kind}")
        return super().cannot_report(metric, space)

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(SequenceReplayOptions)
        test = ctx.release.split_episodes("test")
        if not test:
            return self.skip(ctx, "the release has no test split to replay")
        episodes = test if opts.windows is None else test[:opts.windows]
        state_key, env_key, action_key = keys(ctx)
        has_phase = PHASE_KEY in ctx.release.schema_
        columns = [
            state_key,
            *([env_key] if env_key else []),
            *(c.key for c in ctx.cameras),  # the test split's decoded frames, as the policy saw them
            action_key,
            *([PHASE_KEY] if has_phase else []),
        ]
        data = read_frames(ctx.release_path, columns, episodes)
        phases = list(ctx.release.task_card.phases) or ["task"]
        arms = [("candidate", ctx.candidate)] + ([("baseline", ctx.baseline)] if ctx.baseline else [])
        contracts = {arm: timing_contract(ctx, opts, policy) for arm, policy in arms}
        scale = motion_scale(ctx.release, contracts["candidate"].space)
        windows = []
        for e, (start, length) in enumerate(zip(data.starts, data.lengths, strict=True)):
            n = int(length) if opts.max_ticks is None else min(int(length), opts.max_ticks)
            rows = slice(int(start), int(start) + n)
            frames = [{k: data.columns[k][i] for k in columns if k not in (action_key, PHASE_KEY)}
                      for i in range(rows.start, rows.stop)]
            expert = data.columns[action_key][rows].astype(np.float64)  # (T, A)
            phase_of = ([phases[min(int(p), len(phases) - 1)] for p in data.columns[PHASE_KEY][rows, 0]]
                        if has_phase else [phases[0]] * n)
            windows.append((int(data.episode_index[e]), frames, expert, phase_of))

        scored: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {}
        with ctx.progress("sequence replay", len(arms) * len(windows)) as advance:
            for arm, policy in arms:
                eps = []
                for _, frames, expert, phase_of in windows:
                    eps.append(
                        self._replay(policy, contracts[arm].starting_at(expert[0]), frames, expert, phase_of,
                                     state_key, opts, scale)
                    )
                    advance(1)
                scored[arm] = self._score(eps, [w[0] for w in windows], contracts[arm], scale)
        metrics, details = scored["candidate"]
        violations = int(metrics["invariant_violations"])
        if "baseline" in scored:
            violations += int(scored["baseline"][0]["invariant_violations"])
            details["baseline"] = {k: scored["baseline"][1][k] for k in ("contract", "rejections")}
        artifact = ctx.write_artifact(
            "replay", {"contract": details["contract"], "episodes": details["episodes"]}
        )
        result = self.result(ctx, metrics, scored["baseline"][0] if "baseline" in scored else None,
                             details=details, artifacts=[artifact])
        return fail_on_violations(result, violations)

    def _score(
        self, eps: list[dict[str, Any]], episode_index: list[int], c, scale: MotionScale
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """One arm's replays as metrics and details."""
        acc: dict[str, list[float]] = {k: [] for k in (
            "boundary", "within", "expert_boundary", "expert_all", "overlap", "age", "endpoint", "tracking")}
        per_episode, trace = [], None
        underrun = autonomous = stale = violations = 0
        rejections: dict[str, int] = {}
        for index, ep in zip(episode_index, eps, strict=True):
            for k in acc:
                acc[k].extend(ep.pop(k))
            m = ep["metrics"]
            underrun += m.underrun_ticks
            autonomous += m.autonomous_ticks
            stale += m.stale_rejections
            for src in (m.rejected, m.dropped):
                for reason, count in src.items():
                    rejections[reason] = rejections.get(reason, 0) + count
            violations += len(ep["violations"])
            per_episode.append({"episode_index": index, "ticks": ep["ticks"],
                                "chunks": m.accepted, "underrun_ticks": m.underrun_ticks,
                                "boundaries": ep["boundaries"], "violations": ep["violations"][:5]})
            if trace is None:
                trace = ep["trace"] | {"episode": index}

        jerk_b, jerk_w = _mean(acc["boundary"]), _mean(acc["within"])
        expert_b = _mean(acc["expert_boundary"])
        metrics: dict[str, Any] = {
            "windows": len(per_episode),
            "jerk.boundary": jerk_b, "jerk.within": jerk_w,
            "jerk.ratio": jerk_b / jerk_w if jerk_b is not None and jerk_w else None,
            "jerk.expert": _mean(acc["expert_all"]),
            "jerk.boundary_vs_expert": jerk_b / expert_b if jerk_b is not None and expert_b else None,
            "overlap_disagreement": _mean(acc["overlap"]),
            "overlap_disagreement_p95": float(np.percentile(acc["overlap"], 95)) if acc["overlap"] else None,
            **age_metrics(acc["age"]),
            **self._endpoint(acc["endpoint"], c),
            "tracking_l1": _mean(acc["tracking"]),
            "underrun_rate": underrun / autonomous if autonomous else None,
            "stale_rejections": stale,
            "invariant_violations": violations,
        }
        jump_edges = np.linspace(0.0, max([0.5, *acc["boundary"], *acc["within"]]) + 1e-9, 21)
        age_edges = (np.arange(c.max_age_steps + 2) - 0.5) * c.period
        details = {
            "units": {**{k: scale.unit for k in ("jerk.boundary", "jerk.within", "jerk.expert",
                                                  "overlap_disagreement", "overlap_disagreement_p95")},
                      "jerk.ratio": "ratio", "jerk.boundary_vs_expert": "ratio",
                      **{k: "m" if _osc_metres(c) else scale.unit for k in self._endpoint([], c)},
                      "tracking_l1": ", ".join(dict.fromkeys(c.space.units))},
            "contract": c.record(), "episodes": per_episode, "rejections": dict(sorted(rejections.items())),
            "overlap_stride_steps": 1,
            "jump_histogram": {"boundary": histogram(acc["boundary"], jump_edges),
                               "within": histogram(acc["within"], jump_edges)},
            "age_histogram": histogram(acc["age"], age_edges), "trace": trace,
        }
        return metrics, details

    @staticmethod
    def _endpoint(values: list[float], c) -> dict[str, float | None]:
        name = "endpoint_error_m" if _osc_metres(c) else "endpoint_error"
        return {name: _mean(values),
                f"{name.removesuffix('_m')}_p95{'_m' if _osc_metres(c) else ''}":
                    float(np.percentile(values, 95)) if values else None}

    @staticmethod
    def _replay(policy, c, frames: list[dict], expert: np.ndarray, phases: list[str], state_key: str,
                opts: SequenceReplayOptions, scale: MotionScale) -> dict[str, Any]:
        n, k = len(frames), c.chunk_size
        policy.reset()
        predict = policy_fn(policy)
        # Every tick's chunk: the executor takes those of request ticks; the overlap metric all of them.
        chunks = [predict(frames[:t + 1]) for t in range(n)] if k > 1 else None  # n x (K, A)
        profile = FaultProfile(control_hz=c.control_hz, request_every=c.request_every,
                               latency=ConstantLatency(seconds=opts.latency_steps * c.period))

        def served(history):
            return chunks[len(history) - 1] if chunks is not None else predict(history)

        pipe = ChunkPipeline(served, profile, c.executor, c.stamp, seed=0, replan=True)
        executed = []
        for t in range(n):
            state = np.asarray(frames[t][state_key], dtype=np.float64)
            executed.append(pipe.step(PlantStep(obs=frames[t], state=state, phase=phases[t])))
        res = pipe.result()
        out: dict[str, list[float]] = {key: [] for key in (
            "boundary", "within", "expert_boundary", "expert_all", "overlap", "age", "endpoint", "tracking")}
        acts = np.stack([x.action for x in executed])  # (T, A)
        newest = [x.chunk_ids[-1] if x.chunk_ids else None for x in executed]
        _norm = scale.norm
        expert_jump = _norm(np.diff(expert, axis=0))  # (T-1,)
        out["expert_all"] = expert_jump.tolist()
        jump = _norm(np.diff(acts, axis=0))  # (T-1,)
        for t in range(1, n):
            if newest[t] is None or newest[t - 1] is None:
                continue  # a fallback tick is neither: underruns are counted on their own
            if newest[t] != newest[t - 1]:
                out["boundary"].append(float(jump[t - 1]))
                out["expert_boundary"].append(float(expert_jump[t - 1]))
            else:
                out["within"].append(float(jump[t - 1]))
        if chunks is not None:
            for t in range(n - 1):
                a, b = chunks[t][1:], chunks[t + 1][:-1]  # both predict ticks t+1 .. t+K-1
                m = min(len(a), len(b), n - 1 - t)
                if m > 0:
                    out["overlap"].append(float(_norm(a[:m] - b[:m]).mean()))
        out["age"] = [x.age for x in executed if x.age is not None]
        ran = np.array([cid is not None for cid in newest])
        out["tracking"] = np.abs(acts[ran] - expert[ran]).mean(axis=1).tolist() if ran.any() else []
        # Endpoint: the same windows of horizon_steps ticks for every arm, whatever ran in them
        # (a fallback tick commands no motion, and that counts against the arm).
        # A delta's displacement is its sum over the window; an absolute target's is where it ends.
        h = opts.horizon_steps
        for t in range(0, n, h):
            if _osc_metres(c):
                disp = POS_SCALE * (acts[t:t + h, :3].sum(0) - expert[t:t + h, :3].sum(0))  # (3,) m
                out["endpoint"].append(float(np.linalg.norm(disp)))
            elif c.space.absolute:
                last = min(t + h, n) - 1
                out["endpoint"].append(float(_norm(acts[last] - expert[last])))
            else:
                out["endpoint"].append(float(_norm(acts[t:t + h].sum(0) - expert[t:t + h].sum(0))))
        # Executed chunk segments: runs of ticks with the same newest chunk.
        boundaries = sum(
            1 for t in range(n) if newest[t] is not None and (t == 0 or newest[t] != newest[t - 1])
        )
        trace_n = min(n, TRACE_TICKS)
        trace = {"tick": list(range(trace_n)), "executed": acts[:trace_n].tolist(),
                 "expert": expert[:trace_n].tolist(), "chunk": [x.sequences[-1] if x.sequences else None
                                                               for x in executed[:trace_n]]}
        return {**out, "metrics": res.metrics, "violations": res.violations, "boundaries": boundaries,
                "trace": trace, "ticks": n}

    def figures(self, result: ResultJson) -> list[Figure]:
        d = result.get("details") or {}
        figs: list[Figure] = []
        jumps = d.get("jump_histogram") or {}
        if jumps:
            fig, ax = subplots(6.4, 2.4)
            ax = ax[0, 0]
            drawn = stairs(ax, jumps.get("boundary", {}), "across a chunk boundary", CANDIDATE)
            drawn |= stairs(ax, jumps.get("within", {}), "within a chunk", EXPERT)
            if drawn:
                unit = (d.get("units") or {}).get("jerk.boundary", "")
                ax.set_xlabel(f"|a_t - a_(t-1)| (motion dimensions, {unit})")
                ax.set_ylabel("tick pairs")
                ax.legend(fontsize=7)
                figs.append(("Action jump at chunk boundaries vs within chunks (test windows)", svg(fig)))
        age = d.get("age_histogram")
        if age and sum(age.get("counts") or []):
            fig, ax = subplots(6.4, 2.2)
            stairs(ax[0, 0], age, "executed actions", CANDIDATE, scale=1000.0)
            ax[0, 0].set_xlabel("action age (ms, sim clock)")
            ax[0, 0].set_ylabel("ticks")
            figs.append(("Action age on replay", svg(fig)))
        trace = d.get("trace")
        if trace and trace.get("executed"):
            ex, exp = np.asarray(trace["executed"]), np.asarray(trace["expert"])  # (T, A)
            t = np.asarray(trace["tick"])
            chunk = trace.get("chunk") or []
            bounds = [t[i] for i in range(1, len(chunk)) if chunk[i] is not None and chunk[i] != chunk[i - 1]]
            names = (d.get("contract") or {}).get("action_names") or []
            grip = set((d.get("contract") or {}).get("grippers") or [])
            picks = [i for i, n in enumerate(names) if n not in grip][:3] + [
                i for i, n in enumerate(names) if n in grip][:1]
            osc = [(0, "dx"), (1, "dy"), (2, "dz"), (6, "gripper")]
            dims = [(i, names[i]) for i in picks] if names else osc
            dims = (dims + [(10**6, "")] * 4)[:4]
            fig, axes = subplots(8.0, 3.2, 2, 2, sharex=True)
            for ax, (i, name) in zip(axes.flat, dims, strict=True):
                if i >= ex.shape[1]:
                    ax.axis("off")
                    continue
                for b in bounds:
                    ax.axvline(b, color="#bbbbbb", lw=0.5)
                ax.plot(t, exp[:, i], color=EXPERT, lw=1.2, label="expert")
                ax.plot(t, ex[:, i], color=CANDIDATE, lw=1.0, label="executed")
                ax.set_title(name)
            axes.flat[0].legend(fontsize=6)
            figs.append((f"Executed vs expert actions, test episode {trace.get('episode')} "
                         "(grey: chunk boundaries)", svg(fig)))
        return figs


def _osc_metres(c) -> bool:
    """Whether the endpoint is in metres: ilgate's OSC pose deltas (position first, 0.05 m a unit)."""
    return osc_position(c.space)
