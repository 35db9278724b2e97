"""shadow: are the candidate's proposals plausible on deployment states? (004 §2.3, §5.1 step 8)

The baseline moves the robot — the incumbent checkpoint when ``--baseline`` is given (through its
own chunk executor, fault-free), else the task's scripted expert as the validated classical
baseline — while the candidate only proposes: its chunks pass through the one rollout path
(``closed_loop.rollout``: chunk pipeline and executor exactly as in deployment), and what the
executor would send is its *proposal*. Four actions are kept apart on every tick (artifact
``shadow_actions``): ``proposal`` (candidate, executor output), ``projected`` (what the safety
projection would have made of it), ``sent`` (what the controller got: the baseline's action after
projection) and ``baseline`` (the baseline's own proposal).

Metrics:
- ``divergence_p50/_p95/_max``: |proposal - baseline| over the pose part (normalised OSC), on
  ticks where the candidate had a proposal; ``gripper_disagreement_rate``.
- ``projection_delta_mean/_p95`` (|projected - proposal|) and ``projection_rate`` of the proposals.
- ``ood_score_p50/_p95/_max``, ``ood_rate``: RMS distance (train-std units) of each visited
  observed state (state + environment state) to its nearest train-split frame, divided by the
  95th percentile of the same distance for held-out frames (the val split; train frames against
  the other train episodes when val is empty). 1.0 = as far as a typical held-out frame's tail.
- ``intervention_requests`` (and ``_per_episode``): runs of at least ``request_ticks``
  consecutive ticks on which divergence > ``divergence_threshold`` or the OOD score >
  ``ood_threshold`` — where the candidate, had it been driving, should have asked for help.
- ``new_safety_event_classes``: event classes the candidate's proposals would raise
  (``projection``, ``action_bounds``) that neither the baseline's run (``projection``,
  ``contact_force``, as in the simulation gate) nor the train demonstrations (their projection
  mask) raised.
- ``candidate_underrun_rate``, ``stale_rejections``, ``action_age_*``, ``baseline_success_rate``,
  ``invariant_violations`` (the executor's hard invariant; a violation fails the gate).

Only value bounds apply (the baseline drives, so there is no matched baseline arm). A failure
returns to the policy/data owner.

With ``source = "logged"`` (no simulator, issue 20) the recorded operator drives: the candidate
proposes on the test split's recorded stream at the recorded timestamps (``gates.logged_shadow``:
divergence from the recorded actions, would-be interventions, safety-envelope exits).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from ilgate.errors import ConfigError
from ilgate.gate_file import SEED_LIMIT, GateOptions
from ilgate.gates import logged_shadow
from ilgate.gates.base import Gate, GateSummary, Metric, RunContext
from ilgate.gates.closed_loop import rollout
from ilgate.gates.ood import OodScorer
from ilgate.gates.plant import make_expert_for
from ilgate.gates.timing import (
    MotionScale,
    TimingContract,
    TimingOptions,
    age_metrics,
    fail_on_violations,
    gripper_midpoints,
    held_out,
    held_out_epoch,
    histogram,
    keys,
    motion_scale,
    policy_fn,
    timing_contract,
)
from ilgate.parallel import WorkerLocal, map_jobs
from ilgate.release.frames import read_frames
from ilgate.release.manifest import SplitName
from ilgate.release.robot import RobotCard
from ilgate.report.plots import BASELINE, CANDIDATE, stairs, subplots, svg
from ilgate.report.section import Figure, ResultJson, Table
from ilgate.runtime import ChunkPipeline, ConstantLatency, FaultProfile
from ilgate.sim import registry
from ilgate.sim.tasks import PROJECTION_KEY
from ilgate.verdicts import GateResult, GateStatus


class ShadowOptions(TimingOptions):
    seed: int = Field(3_000_000, ge=0, lt=SEED_LIMIT,
                      description="first episode seed (release seeds are skipped)")
    episodes: int = Field(2, ge=1, description="shadow episodes")
    horizon: int | None = Field(None, ge=1, description="max control steps (None: the task card's)")
    baseline: Literal["auto", "expert", "checkpoint"] = Field(
        "auto", description="who drives: auto = the --baseline checkpoint if given, else the scripted expert")
    operator: str | None = Field(None, description="expert style; None = the test split's held-out operator")
    latency_steps: int = Field(0, ge=0, description="ticks between a request and its chunk's arrival")
    divergence_threshold: float = Field(
        0.5, gt=0, description="|proposal - baseline| over the motion dimensions that flags a tick "
                               "(normalised OSC; train std for any other robot)")
    ood_threshold: float = Field(2.0, gt=0, description="OOD score that flags a tick")
    request_ticks: int = Field(
        3, ge=1, description="consecutive flagged ticks that make one intervention request"
    )
    max_train_states: int = Field(
        4000, ge=10, description="train frames kept for the nearest-neighbour search"
    )
    record_ticks: int = Field(300, ge=1, description="ticks per episode kept in the shadow_actions artifact")
    # No "auto": the gate file states which evidence it asks for (see delay_drop's plant).
    source: Literal["sim", "logged"] = Field(
        "sim", description="sim: a baseline drives in robosuite; logged: the operator's recorded test "
                           "episodes (gates.logged_shadow; no success is measured)")
    test_episodes: int | None = Field(
        None, ge=1, description="logged: the first N test episodes (None: all of them)")
    envelope_margin: float = Field(
        0.1, ge=0, description="logged: the train range is widened by this fraction of its width where "
                               "the robot card gives no limits")


class ShadowSummary(GateSummary):
    """What the hardware card takes from shadow: its flag thresholds and what they saw."""

    ood_threshold: float
    request_ticks: int
    intervention_requests_per_episode: float | None
    ood_score_p95: float | None
    projection_rate: float | None  # of the candidate's proposals
    contact_force_p99: float | None  # N, the driving baseline's steps


@dataclass(frozen=True)
class _Run:
    """What every shadow episode of one gate run shares."""

    contract: TimingContract
    driver: str  # "expert" | "checkpoint"
    operator: str | None  # the driving expert's style
    epoch: str | None  # calibration epoch whose bias the observations carry
    state_key: str
    obs_keys: list[str]  # the observed vector scored for OOD: state (+ environment state)
    horizon: int | None  # max control steps (None: the simulator's own)
    scorer: OodScorer
    predict: Any  # history -> (K, A)
    profile: FaultProfile
    force_limit: float  # N; a baseline step above it is a contact_force event
    scale: MotionScale  # how a divergence over the motion dimensions is measured
    gripper_mid: np.ndarray  # (G,) each gripper's open/closed boundary
    # The driving checkpoint's own contract (driver "checkpoint").
    baseline_contract: TimingContract | None = None
    baseline_profile: FaultProfile | None = None  # it drives fault-free


class ShadowGate(Gate):
    name = "shadow"
    simulated = True
    owner = "policy/data"
    Options = ShadowOptions
    metrics = (
        Metric("divergence_*", "motion units", "|proposal - baseline| over the motion dimensions (normalised "
                                               "OSC; train std on any other robot): _p50, _p95, _max"),
        Metric("gripper_disagreement_rate", "fraction", "proposal ticks whose gripper sign differs"),
        Metric("projection_delta_*", "normalised OSC", "|projected - proposal|: _mean, _p95"),
        Metric("projection_rate", "fraction", "proposals the safety projection would have changed"),
        Metric(
            "ood_score_*", "held-out p95", "nearest-train-frame distance of visited states: _p50, _p95, _max"
        ),
        Metric("ood_rate", "fraction", "ticks with an OOD score above ood_threshold"),
        Metric("intervention_requests", "count", "runs of request_ticks flagged ticks"),
        Metric("intervention_requests_per_episode", "count", "the same per episode"),
        Metric("intervention_tick_rate", "fraction", "flagged ticks"),
        Metric(
            "new_safety_event_classes", "count", "classes the proposals raise that baseline and data do not"
        ),
        Metric("candidate_underrun_rate", "fraction", "ticks the candidate had no proposal for"),
        Metric("stale_rejections", "count", "candidate chunks refused by the executor"),
        Metric("action_age_*", "s", "age of the proposals (p50/p95/max, sim clock)"),
        Metric("baseline_success_rate", "fraction", "success of the driving baseline"),
        Metric(
            "invariant_violations", "count", "proposals from an expired or rejected chunk (fails the gate)"
        ),
        Metric("episodes", "count", "shadow episodes"),
        Metric("ticks", "count", "control ticks"),
        *logged_shadow.SHADOW_METRICS,
    )
    headline = ("divergence_p95", "projection_rate", "ood_score_p95", "intervention_requests",
                "new_safety_event_classes", "baseline_success_rate", "action_envelope_exits")
    checklist = ("no_new_safety_classes", "reported_together")
    ladder_metric = "intervention_requests_per_episode"
    Summary = ShadowSummary

    def needs_simulator(self, options: GateOptions) -> bool:
        return not (isinstance(options, ShadowOptions) and options.source == "logged")

    def cannot_report(self, metric: str, space: RobotCard) -> str | None:
        if metric == "gripper_disagreement_rate" and not space.grippers:
            return "the robot card names no gripper"
        return super().cannot_report(metric, space)

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(ShadowOptions)
        card = ctx.release.task_card
        if opts.source == "logged":
            state_key, env_key, _ = keys(ctx)
            obs_keys = [state_key, *([env_key] if env_key else [])]
            scorer = self._scorer(ctx, obs_keys, opts)
            return logged_shadow.run_shadow(self, ctx, opts, timing_contract(ctx, opts), scorer, obs_keys,
                                            self._data_classes(ctx))
        if not registry.has_simulator(card):
            return self.skip(
                ctx, f"task {card.task!r} has no simulator here (known: {', '.join(registry.known())}); "
                     'source = "logged" shadows the recorded test episodes instead'
            )
        driver = opts.baseline if opts.baseline != "auto" else ("checkpoint" if ctx.baseline else "expert")
        if driver == "checkpoint" and ctx.baseline is None:
            raise ConfigError("gate shadow: baseline = \"checkpoint\" needs --baseline CHECKPOINT")
        operator = opts.operator or held_out(ctx.release, "test", "operator")
        styles = registry.operators(card.task)
        if driver == "expert" and not styles:
            return self.skip(ctx, f"task {card.task!r} has no scripted expert to drive and no --baseline")
        if operator not in styles:
            operator = styles[0] if styles else None
        state_key, env_key, _ = keys(ctx)
        c = timing_contract(ctx, opts)
        obs_keys = [state_key, *([env_key] if env_key else [])]
        run = _Run(contract=c, driver=driver, operator=operator, epoch=held_out_epoch(ctx.release),
                   state_key=state_key, obs_keys=obs_keys, horizon=opts.horizon or card.horizon,
                   scorer=self._scorer(ctx, obs_keys, opts), predict=policy_fn(ctx.candidate),
                   profile=FaultProfile(control_hz=c.control_hz, request_every=c.request_every,
                                        latency=ConstantLatency(seconds=opts.latency_steps * c.period)),
                   force_limit=float(card.safety.contact_force_limit) if card.safety else float("inf"),
                   scale=motion_scale(ctx.release, c.space, in_std=True),
                   gripper_mid=gripper_midpoints(ctx.release, c.space))
        if driver == "checkpoint":
            b = timing_contract(ctx, opts, ctx.baseline)
            run = replace(run, baseline_contract=b, baseline_profile=b.nominal_profile())
        cameras = ctx.cameras
        sim_key = ("shadow", card.task, card.controller, run.horizon, tuple(c.key for c in cameras))

        def episode(seed: int, local: WorkerLocal) -> tuple[dict[str, Any], dict[str, Any]]:
            env = local.get(sim_key, lambda: registry.make_env(card.task, ctx.seeds[0], horizon=run.horizon,
                                                           controller=card.controller, cameras=cameras))
            return self._episode(ctx, env, seed, run, opts)

        with ctx.progress("shadow: episodes", len(ctx.seeds)) as advance:
            done = map_jobs(episode, list(ctx.seeds), ctx.parallel, advance)
        episodes, recorded = [ep for ep, _ in done], [rec for _, rec in done]

        metrics, classes = self._metrics(episodes, opts, self._data_classes(ctx))
        details = {
            "contract": c.record(), "driver": driver, "operator": operator if driver == "expert" else None,
            "baseline_checkpoint": ctx.baseline.manifest.checkpoint_id
            if driver == "checkpoint" and ctx.baseline is not None else None,
            "seeds": list(ctx.seeds), "calibration_epoch": run.epoch, "horizon": run.horizon,
            "ood_reference": {"p95_rms_std": run.scorer.reference, "source": run.scorer.reference_source,
                              "train_frames": int(len(run.scorer.train))},
            "thresholds": {"divergence": opts.divergence_threshold, "ood": opts.ood_threshold,
                           "request_ticks": opts.request_ticks},
            "safety_classes": classes,
            "episodes": [{k: v for k, v in e.items() if k not in ("divergence", "ood", "delta", "forces")}
                         for e in episodes],
            "divergence_histogram": histogram([d for e in episodes for d in e["divergence"]],
                                              np.linspace(0, 2.0, 21)),
            "ood_histogram": histogram([d for e in episodes for d in e["ood"]], np.linspace(0, 5.0, 26)),
            "contact_force_p99": float(np.percentile([f for e in episodes for f in e["forces"]], 99))
            if any(e["forces"] for e in episodes) else None,
        }
        artifact = ctx.write_artifact("shadow_actions", {
            "fields": {"proposal": "candidate, what the executor would send", "projected": "proposal after "
                       "the safety projection", "sent": "what the controller got (baseline after projection)",
                       "baseline": "the baseline's own proposal"},
            "episodes": recorded})
        result = self.result(ctx, metrics, details=details, artifacts=[artifact],
                             evidence=self._evidence(metrics, classes, driver, len(episodes)))
        return fail_on_violations(result, int(metrics["invariant_violations"]))

    def summarize(self, result: GateResult, artifacts_dir: Path) -> ShadowSummary | None:
        """Its flag thresholds and what they saw, from its own result (None: it did not run)."""
        if result.status == GateStatus.SKIPPED or "thresholds" not in result.details:
            return None
        m, d = result.metrics, result.details
        return ShadowSummary(
            ood_threshold=d["thresholds"]["ood"],
            request_ticks=d["thresholds"]["request_ticks"],
            intervention_requests_per_episode=m["intervention_requests_per_episode"],
            ood_score_p95=m["ood_score_p95"],
            projection_rate=m.get("projection_rate"),  # a logged source has no projection to ask
            contact_force_p99=d["contact_force_p99"],
        )

    # ---- pieces -----------------------------------------------------------------------------
    @staticmethod
    def _scorer(ctx: RunContext, columns: list[str], opts: ShadowOptions) -> OodScorer:
        def frames(split: SplitName):
            eps = ctx.release.split_episodes(split)
            if not eps:
                return None, None
            d = read_frames(ctx.release_path, columns, eps)
            x = np.concatenate([d.columns[k] for k in columns], axis=1)  # (N, D)
            return x, np.repeat(d.episode_index, d.lengths)

        train, train_ep = frames("train")
        if train is None:
            raise ConfigError("gate shadow: the release has no train split to score states against")
        val, _ = frames("val")
        stats = ctx.release.stats.features
        mean = np.concatenate([np.asarray(stats[k].mean) for k in columns])
        std = np.concatenate([np.asarray(stats[k].std) for k in columns])
        return OodScorer(train, train_ep, mean, std, val, opts.max_train_states)

    @staticmethod
    def _episode(ctx: RunContext, env, seed: int, run: _Run, opts: ShadowOptions
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
        card = ctx.release.task_card
        expert = make_expert_for(card.task, run.operator) if run.driver == "expert" else None
        rows: dict[str, list[Any]] = {k: [] for k in ("proposal", "projected", "baseline", "source", "phase")}
        states, fallback = [], []
        driver = None
        if run.driver == "checkpoint":
            # The incumbent drives through its own executor (the deployment path), on the same
            # observations; its chunks never meet the candidate's.
            # run() sets both, with a baseline, whenever the checkpoint drives.
            assert run.baseline_contract is not None and run.baseline_profile is not None
            assert ctx.baseline is not None
            b = run.baseline_contract.for_epoch(run.epoch)
            ctx.baseline.reset()
            driver = ChunkPipeline(
                policy_fn(ctx.baseline), run.baseline_profile, b.executor, b.stamp, seed=seed, replan=True
            )

        def send(tick, cur, out, plant):
            # Called before the plant steps: the projection is judged at the pose the proposal was made in.
            proposal = np.asarray(out.action, dtype=np.float64)
            projected, _active = env.project(proposal, env.eef_pos())
            base = (np.asarray(driver.step(cur).action, dtype=np.float64) if driver is not None
                    else np.asarray(plant.expert_action, dtype=np.float64))
            states.append(np.concatenate([np.asarray(cur.obs[k], dtype=np.float64).reshape(-1)
                                          for k in run.obs_keys]))
            rows["phase"].append(cur.phase)
            rows["proposal"].append(proposal)
            rows["projected"].append(np.asarray(projected, dtype=np.float64))
            rows["baseline"].append(base)
            rows["source"].append(str(out.source))
            fallback.append(out.is_fallback)
            return base

        ep_run = rollout(env, ctx.candidate, seed, run.contract, task_card=card, state_key=run.state_key,
                         epoch=run.epoch, profile=run.profile, predict=run.predict, expert=expert, send=send)
        res = ep_run.run
        records = ep_run.records
        rows["sent"] = [r.sent for r in records]
        prop, proj = np.stack(rows["proposal"]), np.stack(rows["projected"])  # (T, A)
        base = np.stack(rows["baseline"])  # (T, A)
        ran = ~np.asarray(fallback)  # (T,) ticks where the candidate had a proposal
        divergence = run.scale.norm(prop - base)  # (T,) over the motion dimensions
        grip = list(run.contract.space.gripper_indices)
        # A gripper's side: above or below the middle of its train range (OSC: the sign of +/-1).
        sides = [np.sign(x[ran][:, grip] - run.gripper_mid) for x in (prop, base)]
        delta = np.linalg.norm(proj - prop, axis=1)  # (T,)
        ood = run.scorer.score(np.stack(states))  # (T,)
        flag_div = (divergence > opts.divergence_threshold) & ran
        flag_ood = ood > opts.ood_threshold
        requests = logged_shadow.flag_runs((flag_div | flag_ood).tolist(), opts.request_ticks)
        reasons = {"divergence": 0, "ood": 0}
        for s, e in requests:
            reasons["divergence" if flag_div[s:e].any() else "ood"] += 1
        m = res.metrics
        ep = {
            "seed": seed, "ticks": len(prop), "baseline_success": bool(res.success),
            "candidate_ticks": int(ran.sum()), "underrun_ticks": m.underrun_ticks,
            "stale_rejections": m.stale_rejections, "rejections": {**m.rejected, **{
                f"dropped.{k}": v for k, v in m.dropped.items()}},
            "action_bounds_rejections": int(m.rejected.get("action_bounds", 0)),
            "gripper_disagreements": int((sides[0] != sides[1]).any(axis=1).sum()) if grip else 0,
            "candidate_projection_ticks": int((ran & (delta > 0)).sum()),
            "baseline_projection_ticks": int(sum(r.projection_active for r in records)),
            "contact_force_events": int(sum(r.contact_force > run.force_limit for r in records)),
            "intervention_requests": len(requests), "request_reasons": reasons,
            "request_spans": [list(r) for r in requests], "flagged_ticks": int((flag_div | flag_ood).sum()),
            "violations": res.violations[:5], "n_violations": len(res.violations),
            "ages": [x.age for x in res.trail if x.age is not None],
            "divergence": divergence[ran].tolist(), "ood": ood.tolist(), "delta": delta[ran].tolist(),
            "forces": [r.contact_force for r in records],
        }
        n = opts.record_ticks
        rec = {"seed": seed, "phase": rows["phase"][:n], "candidate_source": rows["source"][:n],
               **{k: np.stack(rows[k])[:n].tolist() for k in ("proposal", "projected", "sent", "baseline")},
               "divergence": divergence[:n].tolist(), "ood_score": ood[:n].tolist()}
        return ep, rec

    @staticmethod
    def _data_classes(ctx: RunContext) -> set[str]:
        """Safety-event classes already in the demonstrations (the train split's projection mask)."""
        train = ctx.release.split_episodes("train")
        if PROJECTION_KEY not in ctx.release.schema_ or not train:
            return set()
        d = read_frames(ctx.release_path, [PROJECTION_KEY], train)
        return {"projection"} if (d.columns[PROJECTION_KEY] > 0).any() else set()

    @staticmethod
    def _metrics(episodes: list[dict[str, Any]], opts: ShadowOptions,
                 data_classes: set[str]) -> tuple[dict[str, Any], dict[str, Any]]:
        div = [d for e in episodes for d in e["divergence"]]
        ood = [d for e in episodes for d in e["ood"]]
        delta = [d for e in episodes for d in e["delta"]]
        ages = [a for e in episodes for a in e.pop("ages")]
        ticks = sum(e["ticks"] for e in episodes)
        cand_ticks = sum(e["candidate_ticks"] for e in episodes)
        q = lambda v, p: float(np.percentile(v, p)) if v else None  # noqa: E731
        cand = ({"projection"} if any(e["candidate_projection_ticks"] for e in episodes) else set()) | (
            {"action_bounds"} if any(e["action_bounds_rejections"] for e in episodes) else set())
        run = ({"projection"} if any(e["baseline_projection_ticks"] for e in episodes) else set()) | (
            {"contact_force"} if any(e["contact_force_events"] for e in episodes) else set())
        base = run | data_classes  # what the validated baseline and the demonstrations already raise
        new = sorted(cand - base)
        requests = sum(e["intervention_requests"] for e in episodes)
        m: dict[str, Any] = {
            "episodes": len(episodes),
            "ticks": ticks,
            "divergence_p50": q(div, 50),
            "divergence_p95": q(div, 95),
            "divergence_max": max(div, default=None),
            "gripper_disagreement_rate": (
                sum(e["gripper_disagreements"] for e in episodes) / cand_ticks if cand_ticks else None
            ),
            "projection_delta_mean": float(np.mean(delta)) if delta else None,
            "projection_delta_p95": q(delta, 95),
            "projection_rate": (
                sum(e["candidate_projection_ticks"] for e in episodes) / cand_ticks if cand_ticks else None
            ),
            "ood_score_p50": q(ood, 50),
            "ood_score_p95": q(ood, 95),
            "ood_score_max": max(ood, default=None),
            "ood_rate": float(np.mean(np.asarray(ood) > opts.ood_threshold)) if ood else None,
            "intervention_requests": requests,
            "intervention_requests_per_episode": requests / len(episodes) if episodes else None,
            "intervention_tick_rate": sum(e["flagged_ticks"] for e in episodes) / ticks if ticks else None,
            "new_safety_event_classes": len(new),
            "candidate_underrun_rate": sum(e["underrun_ticks"] for e in episodes) / ticks if ticks else None,
            "stale_rejections": sum(e["stale_rejections"] for e in episodes),
            **age_metrics(ages),
            "baseline_success_rate": sum(e["baseline_success"] for e in episodes) / len(episodes)
            if episodes
            else None,
            "invariant_violations": sum(e["n_violations"] for e in episodes),
        }
        return m, {"candidate": sorted(cand), "baseline": sorted(base), "baseline_run": sorted(run),
                   "demonstrations": sorted(data_classes), "new": new}

    @staticmethod
    def _evidence(m: dict[str, Any], classes: dict[str, Any], driver: str, n: int) -> dict[str, str]:
        who = "the incumbent checkpoint" if driver == "checkpoint" else "the scripted expert"
        new = ", ".join(classes["new"]) or "none"
        fmt = lambda x: "n/a" if x is None else f"{x:.3g}"  # noqa: E731
        return {
            "no_new_safety_classes": (
                f"shadow ({n} episodes, {who} driving): new safety-event classes in the candidate's "
                "proposals: "
                f"{new} (candidate: {', '.join(classes['candidate']) or 'none'}; baseline: "
                f"{', '.join(classes['baseline']) or 'none'})"
            ),
            "reported_together": (
                f"shadow: {m['intervention_requests']} intervention request(s) the candidate would have "
                "raised, "
                f"projection rate of its proposals {fmt(m['projection_rate'])}, divergence p95 "
                f"{fmt(m['divergence_p95'])}, OOD p95 {fmt(m['ood_score_p95'])}; the baseline succeeded "
                f"{fmt(m['baseline_success_rate'])}"
            ),
        }

    # ---- its part of the report -------------------------------------------------------------
    def tables(self, result: ResultJson) -> list[Table]:
        d = result.get("details") or {}
        classes = d.get("safety_classes")
        if not classes:
            return []
        rows = [
            [who, ", ".join(classes.get(who) or []) or "none"] for who in ("candidate", "baseline", "new")
        ]
        return [(f"Shadow: safety-event classes ({d.get('driver')} driving)", ["arm", "classes"], rows)]

    def figures(self, result: ResultJson) -> list[Figure]:
        d = result.get("details") or {}
        figs: list[Figure] = []
        th = d.get("thresholds") or {}
        for key, label, limit in (
            ("divergence_histogram", "|proposal - baseline| (pose, normalised OSC)", th.get("divergence")),
            ("ood_histogram", "OOD score (1 = held-out p95 distance to train)", th.get("ood")),
        ):
            hist = d.get(key)
            if not hist or not sum(hist.get("counts") or []):
                continue
            fig, ax = subplots(6.4, 2.2)
            stairs(ax[0, 0], hist, "candidate", CANDIDATE)
            if limit is not None:
                ax[0, 0].axvline(limit, color=BASELINE, ls="--", lw=1.0, label="flag threshold")
            ax[0, 0].set_xlabel(label)
            ax[0, 0].set_ylabel("ticks")
            ax[0, 0].legend(fontsize=6)
            figs.append((f"Shadow: {label.split(' (')[0]}", svg(fig)))
        return figs
