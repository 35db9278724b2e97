"""Gate ``simulation``: does the policy recover from deviations? (seed 004 §5.2)

Closed-loop robosuite rollouts of the release's task, through the same ``SimEnv`` (safety
projection, features, success rule) the data was collected with, and through the same path a
deployment uses: the policy's chunks pass the chunk executor on the simulated clock
(``closed_loop.rollout``) under the checkpoint's own timing contract, in the nominal profile
(latency 0, nothing dropped) at the task's control rate. This gate *is* delay_drop's fault-free
profile: on the same seeds the two give the same episodes. Evaluation seeds start at ``seed``
and skip every seed that produced the release, so each rollout's placement is new; each rollout
is classified into its initial-state bin. The observations the policy sees carry the held-out
(test split) calibration epoch's bias, as at collection. Candidate and baseline run on the same
seeds and epochs (a matched arm), each under its own contract, so their difference is paired.

Metrics per arm: success rate overall and per bin with 95 % Wilson intervals, episode length,
safety events (control steps whose max contact force exceeded the task card's
``contact_force_limit``; steps where the safety projection changed the proposal); what the
executor did in the nominal profile (``underrun_rate``, ``rejections.<reason>`` for every
reason, ``replans``, ``policy_calls``, ``invariant_violations``: an executed action from an
expired or rejected chunk fails the gate); and where failed rollouts died,
``failed_in.<phase>``: the furthest phase (task order, from the task's state-based phase
tracker) each failed rollout reached.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from ilgate.errors import ConfigError
from ilgate.fsio import loads_json
from ilgate.gate_file import SEED_LIMIT
from ilgate.gates.base import Gate, GateSummary, Metric, Metrics, RunContext, conditioned
from ilgate.gates.closed_loop import REASONS, Episode, episode_epoch, rollout
from ilgate.gates.rung import is_plain_bc, uses_vae
from ilgate.gates.steerability import fit_styles, label_instruction, steerability, trajectory_features
from ilgate.gates.steerability import table as steer_table
from ilgate.gates.steering import KEY as STEERING_KEY
from ilgate.gates.steering import steering_metrics, steering_table
from ilgate.gates.stopping import StoppingRule
from ilgate.gates.timing import (
    TimingOptions,
    check_epochs,
    fail_on_violations,
    held_out_epochs,
    keys,
    timing_contract,
)
from ilgate.parallel import WorkerLocal, map_jobs
from ilgate.report.plots import BASELINE, CANDIDATE, subplots, svg
from ilgate.report.section import Figure, ResultJson, Table
from ilgate.sequential import success_sequence
from ilgate.sim import registry
from ilgate.statistics import VALUE_ALPHA, detectable_difference, exact_interval, t_interval, wilson
from ilgate.verdicts import Frozen, GateResult, GateStatus, PairedValues

EPISODES_ARTIFACT = "episodes"  # artifacts/simulation/episodes.json: every rollout, per arm

__all__ = ["SimulationGate", "SimulationOptions", "SimulationSummary", "EpisodeOutcome", "held_out_epochs",
           "wilson"]

class SimulationOptions(TimingOptions):
    seed: int = Field(1_000_000, ge=0, lt=SEED_LIMIT,
                      description="first evaluation seed (release seeds are skipped)")
    episodes: int = Field(20, ge=1, description="rollouts per arm")
    scene: str = Field("default", description="simulator scene variant")
    horizon: int | None = Field(None, ge=1, description="max control steps (None: the task card's)")
    epochs: list[str] | None = Field(
        None, description="calibration epochs to bias observations with, cycled over episodes "
                          "(None: the release's held-out test epochs)")
    sequential: bool = Field(False, description="roll out in batches and stop once every success bound is "
                                                "decided (anytime-valid); episodes is then the maximum")
    batch: int = Field(10, ge=1, description="sequential: episodes per arm between two looks")
    steer_episodes: int = Field(
        10, ge=0, description="a conditioned candidate's rollouts per learned label, for steerability "
                              "(the first of the gate's seeds; 0: not measured)")


class EpisodeOutcome(Frozen):
    seed: int
    init_bin: str
    success: bool


class SimulationSummary(GateSummary):
    """The candidate's rollouts in seed order: what `ilgate ladder run` pairs across rungs (every
    rung is rolled out on the same held-out seeds)."""

    episodes: tuple[EpisodeOutcome, ...]

    @property
    def successes(self) -> list[bool]:
        return [e.success for e in self.episodes]


def episode_row(ep: Episode, limit: float, phases: list[str]) -> dict[str, Any]:
    """One rollout as the gate's artifact and summaries count it."""
    m = ep.run.metrics
    forces = [r.contact_force for r in ep.records]
    return {"seed": ep.seed, "init_bin": ep.init_bin, "epoch": ep.epoch, "success": bool(ep.success),
            "length": len(ep.records), "contact_events": sum(f > limit for f in forces),
            "projection_steps": sum(r.projection_active for r in ep.records),
            "max_contact_force": max(forces, default=0.0),
            "autonomous_ticks": m.autonomous_ticks, "underrun_ticks": m.underrun_ticks,
            "rejections": {k: v for k, v in ep.rejections().items() if v},
            "replans": ep.replans, "policy_calls": ep.policy_calls, "violations": len(ep.run.violations),
            "furthest_phase": ep.furthest_phase(phases), "final_phase": ep.phases[-1] if ep.phases else None,
            **({STEERING_KEY: ep.policy_log} if ep.policy_log else {})}


def summarise(
    rows: list[dict[str, Any]], bins: list[str], phases: list[str], *, attempts: int = 1,
    sequential_bound: bool = False,
) -> tuple[Metrics, dict[str, Any]]:
    """The arm's metrics. ``success_rate.ci_low`` / ``.ci_high``: the exact (Clopper-Pearson) bounds
    at a one-sided 2.5 % / ``attempts`` each, or (sequential) the anytime-valid sequence at that
    level (per-bin rates: the exact bounds)."""
    n = len(rows)
    k = sum(r["success"] for r in rows)
    alpha = VALUE_ALPHA / attempts
    if sequential_bound:
        lo, hi = success_sequence([bool(r["success"]) for r in rows], alpha)
    else:
        lo, hi = exact_interval(k, n, alpha)
    steps = sum(r["length"] for r in rows)
    lengths_ok = [r["length"] for r in rows if r["success"]]
    m: Metrics = {
        "episodes": n, "successes": k, "success_rate": k / n if n else None,
        "success_rate.ci_low": lo, "success_rate.ci_high": hi,
        "episode_length_mean": steps / n if n else None,
        "episode_length_success_mean": float(np.mean(lengths_ok)) if lengths_ok else None,
        "steps": steps,
        "contact_force_events": sum(r["contact_events"] for r in rows),
        "contact_force_episodes": sum(r["contact_events"] > 0 for r in rows),
        "max_contact_force": max((r["max_contact_force"] for r in rows), default=0.0),
        "projection_activations": sum(r["projection_steps"] for r in rows),
        "projection_rate": sum(r["projection_steps"] for r in rows) / steps if steps else None,
        "detectable_difference": detectable_difference(n),
    }
    autonomous = sum(r["autonomous_ticks"] for r in rows)
    m["underrun_rate"] = sum(r["underrun_ticks"] for r in rows) / autonomous if autonomous else None
    # The upper bound over episodes (one-sided 97.5 %, Student t of the per-episode rates): ticks
    # within an episode are not independent, episodes are.
    rates = [r["underrun_ticks"] / r["autonomous_ticks"] for r in rows if r["autonomous_ticks"]]
    m["underrun_rate.ci_high"] = min(1.0, t_interval(rates)[2]) if rates else None
    for reason in REASONS:
        m[f"rejections.{reason}"] = sum(r["rejections"].get(reason, 0) for r in rows)
    m["replans"] = sum(r["replans"] for r in rows)
    m["policy_calls"] = sum(r["policy_calls"] for r in rows)
    m["invariant_violations"] = sum(r["violations"] for r in rows)
    failed_in = {p: 0 for p in phases}
    for r in rows:
        if not r["success"]:
            failed_in[r["furthest_phase"]] = failed_in.get(r["furthest_phase"], 0) + 1
    m.update({f"failed_in.{p}": n_p for p, n_p in failed_in.items()})
    per_bin: dict[str, Any] = {}
    for b in sorted(set(bins) | {r["init_bin"] for r in rows}):
        sel = [r for r in rows if r["init_bin"] == b]
        kb, nb = sum(r["success"] for r in sel), len(sel)
        blo, bhi = exact_interval(kb, nb, alpha)
        m[f"episodes.bin.{b}"] = nb
        m[f"success_rate.bin.{b}"] = kb / nb if nb else None
        m[f"success_rate.bin.{b}.ci_low"] = blo
        m[f"success_rate.bin.{b}.ci_high"] = bhi
        per_bin[b] = {"n": nb, "successes": kb, "rate": kb / nb if nb else None, "ci": [blo, bhi]}
    steer_m, steer_d = steering_metrics(rows)
    m.update(steer_m)
    return m, {
        "bins": per_bin,
        "overall": {"n": n, "successes": k, "rate": m["success_rate"], "ci": [lo, hi]},
        "failed_in": failed_in,
        **({STEERING_KEY: steer_d} if steer_d else {}),
    }


def paired_outcomes(cand: list[dict[str, Any]], base: list[dict[str, Any]],
                    sequential: bool = False) -> dict[str, PairedValues]:
    """Both arms' per-episode values on the same seeds: what the change bounds are tested on
    (success, sequential: by the anytime-valid test, in seed order)."""
    seeds = [r["seed"] for r in cand]

    def values(key: str, **kw: Any) -> PairedValues:
        return PairedValues(unit="episode", keys=seeds, candidate=[float(r[key]) for r in cand],
                            baseline=[float(r[key]) for r in base], **kw)

    return {"success_rate": values("success", binary=True, design="sequential" if sequential else "fixed"),
            "contact_force_events": values("contact_events", aggregate="sum"),
            "projection_activations": values("projection_steps", aggregate="sum"),
            "episode_length_mean": values("length")}


def safety_classes(m: Metrics) -> set[str]:
    return ({"contact_force"} if m["contact_force_events"] else set()) | (
        {"projection"} if m["projection_activations"] else set())


class SimulationGate(Gate):
    name = "simulation"
    simulated = True
    owner = "coverage/model"
    Options = SimulationOptions
    episodes_override = True
    metrics = (
        Metric("episodes", "count", "rollouts per arm"),
        Metric("successes", "count", "rollouts that met the task's success rule"),
        Metric("success_rate", "fraction", "unassisted closed-loop success", paired=True),
        Metric("success_rate.ci_low", "fraction", "lower bound, one-sided 2.5 % / attempts allowed: "
                                                  "Clopper-Pearson (fixed) or the anytime-valid sequence"),
        Metric("success_rate.ci_high", "fraction", "upper bound, the same level"),
        Metric("episode_length_mean", "control steps", "mean rollout length", paired=True),
        Metric("episode_length_success_mean", "control steps", "mean length of the successful rollouts"),
        Metric("steps", "control steps", "every rollout together"),
        Metric(
            "contact_force_events",
            "count",
            "steps whose max contact force exceeded the card's limit",
            paired=True,
        ),
        Metric("contact_force_episodes", "count", "rollouts with at least one contact-force event"),
        Metric("max_contact_force", "N", "largest contact force of any step"),
        Metric(
            "projection_activations",
            "count",
            "steps where the safety projection changed the proposal",
            paired=True,
        ),
        Metric("projection_rate", "fraction", "projection activations per step"),
        Metric("episodes.bin.*", "count", "rollouts per initial-state bin"),
        Metric("success_rate.bin.*", "fraction", "success per initial-state bin (and .ci_low / .ci_high)"),
        Metric(
            "paired.*",
            "count",
            "matched seeds where candidate_only, baseline_only, both or neither succeeded",
        ),
        Metric(
            "underrun_rate",
            "fraction",
            "autonomous ticks the executor served with the fallback (nominal profile)",
        ),
        Metric("underrun_rate.ci_high", "fraction",
               "one-sided 97.5 % upper bound of the per-episode underrun rate (Student t over episodes)"),
        Metric("episodes_planned", "count", "the most rollouts per arm this run could have used (sequential: "
                                            "the maximum; fixed: the episodes run)"),
        Metric(
            "rejections.*", "count", "chunks refused or dropped by the executor, per reason (every reason)"
        ),
        Metric("replans", "count", "chunks requested at once because nothing queued could serve a tick"),
        Metric("policy_calls", "count", "predict_chunk calls (scheduled requests and replans)"),
        Metric(
            "invariant_violations",
            "count",
            "executed actions from an expired or rejected chunk (fails the gate)",
        ),
        Metric("failed_in.*", "count", "failed rollouts by the furthest task phase they reached"),
        Metric(
            "detectable_difference",
            "fraction",
            "smallest paired success gain these episodes detect "
            "(one-sided 5 %, 80 % power, worst-case spread): a smaller change was not measured",
        ),
        Metric("steerability.labels", "count", "labels a conditioned candidate was told in turn"),
        Metric("steerability.followed_rate", "fraction",
               "rollouts the style classifier assigns to the label they were told"),
        Metric("steerability.followed_rate.*", "fraction", "the same, per instructed label"),
        Metric("steerability.followed_ci_low", "fraction", "95% Wilson lower bound of the followed rate"),
        Metric("steerability.chance", "fraction", "the followed rate of a rung that ignores its label"),
        Metric("steerability.success_rate.*", "fraction", "success of the rollouts told this label"),
        Metric("steerability.classifier_accuracy", "fraction",
               "the style classifier's accuracy on held-out demonstrations"),
        Metric("steering.*", "mixed", "a steered checkpoint's choices: decisions, policy/primitive chosen "
                                      "rates, chosen.<source>, agreement_rate (predicted progress realised)"),
    )
    paired_binary = ("success_rate",)
    headline = ("success_rate", "success_rate.ci_low", "success_rate.ci_high", "episodes",
                "episode_length_mean", "contact_force_events", "projection_rate")
    checklist = ("bc_failure", "act_gain_separated", "no_new_safety_classes", "reported_together")
    ladder_metric = "success_rate"
    Summary = SimulationSummary

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(SimulationOptions)
        card = ctx.release.task_card
        if not registry.has_simulator(card):
            return self.skip(
                ctx, f"task {card.task!r} has no simulator here (known: {', '.join(registry.known())})")
        if card.safety is None:
            return self.skip(
                ctx, f"task card of {ctx.release.release_id} has no safety limits to count events against")
        epochs = list(opts.epochs) if opts.epochs is not None else held_out_epochs(ctx.release)
        check_epochs(self.name, epochs, card)
        state_key = keys(ctx)[0]
        phases = list(card.phases) or ["task"]
        limit = float(card.safety.contact_force_limit)
        arms = [("candidate", ctx.candidate)] + ([("baseline", ctx.baseline)] if ctx.baseline else [])
        contracts = {arm: timing_contract(ctx, opts, policy) for arm, policy in arms}
        horizon = opts.horizon or card.horizon
        sim_card = registry.task_card(card.task, card.controller)  # what the simulator runs
        for field in ("env_name", "controller", "action_key", "state_key", "env_state_key"):
            if getattr(sim_card, field) != getattr(card, field):
                raise ConfigError(
                    f"gate simulation: the simulator's {field} is {getattr(sim_card, field)!r}, "
                    f"the release's task card says {getattr(card, field)!r}"
                )
        policies = dict(arms)
        cameras = ctx.cameras  # rendered each tick when a policy reads them
        env_key = ("simulation", card.task, card.controller, opts.scene, horizon, *(c.key for c in cameras))

        def episode(job: tuple[str, int, int], local: WorkerLocal) -> dict[str, Any]:
            arm, i, seed = job
            env = local.get(env_key, lambda: registry.make_env(card.task, ctx.seeds[0], scene=opts.scene,
                                                           horizon=horizon, controller=card.controller,
                                                           cameras=cameras))
            ep = rollout(env, policies[arm], seed, contracts[arm], task_card=card, state_key=state_key,
                         epoch=episode_epoch(epochs, i))
            return episode_row(ep, limit, phases)

        rows, stopping = self._roll_out(ctx, opts, arms, episode)
        bins = sorted(card.init_bins)
        seq = stopping is not None
        metrics, details = summarise(rows["candidate"], bins, phases, attempts=ctx.attempts,
                                     sequential_bound=seq)
        metrics["episodes_planned"] = len(ctx.seeds)
        base_metrics = base_details = per_episode = None
        if "baseline" in rows:
            per_episode = paired_outcomes(rows["candidate"], rows["baseline"], sequential=seq)
            base_metrics, base_details = summarise(rows["baseline"], bins, phases, attempts=ctx.attempts,
                                                   sequential_bound=seq)
            base_metrics["episodes_planned"] = len(ctx.seeds)
            pairs = list(zip(rows["candidate"], rows["baseline"], strict=True))
            paired = {"candidate_only": sum(c["success"] and not b["success"] for c, b in pairs),
                      "baseline_only": sum(b["success"] and not c["success"] for c, b in pairs),
                      "both": sum(c["success"] and b["success"] for c, b in pairs),
                      "neither": sum(not c["success"] and not b["success"] for c, b in pairs)}
            metrics.update({f"paired.{k}": v for k, v in paired.items()})
            base_metrics.update({f"paired.{k}": v for k, v in paired.items()})
        merged = {"seeds": [r["seed"] for r in rows["candidate"]], "epochs": epochs,
                  "design": stopping if stopping is not None
                  else {"kind": "fixed", "episodes": len(ctx.seeds)},
                  "scene": opts.scene,
                  "contact_force_limit": limit, "profile": "nominal: latency 0, drop 0, replan on",
                  "contract": {arm: c.record() for arm, c in contracts.items()},
                  "phases": phases,
                  "failed_in": {"candidate": details["failed_in"],
                                "baseline": base_details["failed_in"] if base_details else None},
                  "bins": {b: {"candidate": details["bins"][b],
                               "baseline": base_details["bins"].get(b) if base_details else None}
                           for b in details["bins"]},
                  "overall": {"candidate": details["overall"],
                              "baseline": base_details["overall"] if base_details else None}}
        steered = {a: d[STEERING_KEY] for a, d in (("candidate", details), ("baseline", base_details))
                   if d and STEERING_KEY in d}
        if steered:
            merged[STEERING_KEY] = steered
        if conditioned(ctx.candidate):
            merged["instruction"] = ctx.candidate.instruction_source() or ""
            if opts.steer_episodes:
                steer_m, merged["steerability"] = self._steer(
                    ctx, opts, env_key, horizon, contracts["candidate"], card, state_key, epochs, cameras)
                metrics.update(steer_m)
        artifact = ctx.write_artifact(EPISODES_ARTIFACT, rows)
        result = self.result(ctx, metrics, base_metrics, details=merged, artifacts=[artifact],
                             evidence=self._evidence(ctx, metrics, base_metrics, rows), paired=per_episode)
        violations = metrics["invariant_violations"]
        assert isinstance(violations, int), "_arm_metrics counts violations"
        return fail_on_violations(result, violations)

    @staticmethod
    def _steer(ctx: RunContext, opts: SimulationOptions, env_key: tuple, horizon: int | None, contract: Any,
               card: Any, state_key: str, epochs: list[str],
               cameras: list) -> tuple[dict[str, Any], dict[str, Any]]:
        """The candidate told each label it learned, on the gate's first ``steer_episodes`` seeds."""
        group = ctx.candidate.label_group()
        try:
            styles = fit_styles(ctx.release, ctx.release_path, card.action_key, group or "")
        except ConfigError as exc:
            return {}, {"note": f"no style classifier over {group!r}: {exc}"}
        told = {n: ctx.candidate.instructed(label_instruction(n)) for n in ctx.candidate.labels()}

        def one(job: tuple[str, int, int], local: WorkerLocal) -> dict[str, Any]:
            label, i, seed = job
            env = local.get(env_key, lambda: registry.make_env(card.task, ctx.seeds[0], scene=opts.scene,
                                                           horizon=horizon, controller=card.controller,
                                                           cameras=cameras))
            ep = rollout(env, told[label], seed, contract, task_card=card, state_key=state_key,
                         epoch=episode_epoch(epochs, i))
            proposals = np.stack([r.proposal for r in ep.records])  # (T, A) what the policy asked for
            return {"success": ep.success, "features": trajectory_features(proposals).tolist()}

        seeds = list(ctx.seeds[: opts.steer_episodes])
        total = len(seeds) * len(told)
        with ctx.progress("simulation: steerability", total) as advance:
            return steerability(ctx.candidate, styles, seeds,
                                lambda jobs: map_jobs(one, jobs, ctx.parallel, advance))

    @staticmethod
    def _roll_out(ctx: RunContext, opts: SimulationOptions, arms: list[tuple[str, Any]],
                  episode: Any) -> tuple[dict[str, list[dict[str, Any]]], dict[str, Any] | None]:
        """Every arm's rollouts, in seed order: all of ``ctx.seeds`` (fixed design), or batches
        until the stopping rule decides (sequential; the design record says where it stopped)."""
        rows: dict[str, list[dict[str, Any]]] = {arm: [] for arm, _ in arms}
        seeds = list(ctx.seeds)
        rule = None
        if opts.sequential:
            rule = StoppingRule.for_gate(ctx.config.thresholds, ctx.rules,
                                         has_baseline=ctx.baseline is not None)
            rule.check(len(seeds), "simulation")
        looks: list[dict[str, Any]] = []
        total = len(seeds) * len(arms)
        with ctx.progress("simulation: rollouts" + (" (sequential)" if rule else ""), total) as advance:
            start = 0
            while start < len(seeds):
                stop = len(seeds) if rule is None else min(len(seeds), start + opts.batch)
                jobs = [(arm, i, seeds[i]) for arm, _ in arms for i in range(start, stop)]
                done = map_jobs(episode, jobs, ctx.parallel, advance)
                for (arm, _, _), row in zip(jobs, done, strict=True):
                    rows[arm].append(row)
                start = stop
                if rule is not None:
                    look = rule.look([r["success"] for r in rows["candidate"]],
                                     [r["success"] for r in rows["baseline"]] if "baseline" in rows else None)
                    looks.append({"episodes": look.episodes, "decided": look.decided})
                    if look.stop:
                        break
        if rule is None:
            return rows, None
        used = len(rows["candidate"])
        return rows, {"kind": "sequential", "batch": opts.batch, "max_episodes": len(seeds), "episodes": used,
                      "saved": 1.0 - used / len(seeds), "stopped_early": used < len(seeds), "looks": looks,
                      "value_alpha": rule.value_alpha, "change_alpha": rule.change_alpha}

    def summarize(self, result: GateResult, artifacts_dir: Path) -> SimulationSummary | None:
        """The candidate's outcomes, from the episodes artifact (None: the gate did not roll out)."""
        episodes = artifacts_dir / f"{EPISODES_ARTIFACT}.json"
        if result.status == GateStatus.SKIPPED or not episodes.is_file():
            return None
        rows = loads_json(episodes.read_bytes()).get("candidate", [])
        return SimulationSummary(episodes=tuple(
            EpisodeOutcome(seed=r["seed"], init_bin=r["init_bin"], success=r["success"]) for r in rows))

    @staticmethod
    def _evidence(ctx: RunContext, m: Metrics, b: Metrics | None,
                  rows: dict[str, list[dict[str, Any]]]) -> dict[str, str]:
        manifest = ctx.candidate_manifest
        stage = manifest.stage  # named in the evidence; what applies is decided by the rung's facts
        out = {}
        if is_plain_bc(manifest):
            failed = [r for r in rows["candidate"] if not r["success"]]
            by_bin: dict[str, int] = {}
            for r in failed:
                by_bin[r["init_bin"]] = by_bin.get(r["init_bin"], 0) + 1
            out["bc_failure"] = (f"{len(failed)}/{m['episodes']} held-out rollouts failed"
                                 + (f" (by bin: {', '.join(f'{k} {v}' for k, v in sorted(by_bin.items()))})"
                                    if by_bin else "")
                                 + "; naming the failure chunking should fix is a reviewer's call")
        else:
            out["bc_failure"] = f"not applicable: candidate stage {stage}"
        if uses_vae(manifest) and b is not None:
            out["act_gain_separated"] = (
                f"paired on {m['episodes']} seeds: candidate-only successes "
                f"{m['paired.candidate_only']}, baseline-only {m['paired.baseline_only']}"
            )
        elif uses_vae(manifest):
            out["act_gain_separated"] = "open: no baseline arm"
        else:
            out["act_gain_separated"] = f"not applicable: candidate stage {stage}"
        cand = safety_classes(m)
        if b is None:
            out["no_new_safety_classes"] = (f"open: no baseline to compare; classes seen: "
                                            f"{', '.join(sorted(cand)) or 'none'}")
        else:
            new = cand - safety_classes(b)
            out["no_new_safety_classes"] = (
                f"open: new safety-event classes vs baseline: {', '.join(sorted(new))}"
                if new
                else f"no new safety-event classes vs baseline "
                f"(candidate: {', '.join(sorted(cand)) or 'none'})"
            )
        refused = ", ".join(f"{k.split('.', 1)[1]} {v}" for k, v in sorted(m.items())
                            if k.startswith("rejections.") and v) or "none"
        underrun = m["underrun_rate"]
        out["reported_together"] = (
            f"unassisted success {m['successes']}/{m['episodes']} (no interventions in simulation), "
            f"projection rate {m['projection_rate']:.3g}, contact-force events {m['contact_force_events']}; "
            f"through the chunk executor, nominal profile: underrun rate "
            f"{'n/a' if underrun is None else f'{underrun:.3g}'}, chunks refused by reason: {refused}; "
            "deadline misses under latency come from delay_drop")
        return out

    def tables(self, result: ResultJson) -> list[Table]:
        d = result.get("details") or {}
        out: list[Table] = []
        design = d.get("design") or {}
        if design.get("kind") == "sequential":
            # One row per look: what each success bound was after that batch (pass / fail / open).
            looks = design.get("looks") or []
            bounds = list(looks[-1]["decided"]) if looks else []
            out.append((f"Simulation, sequential: {design['episodes']} of at most {design['max_episodes']} "
                        f"episodes per arm ({design['saved']:.0%} saved against the fixed design)",
                        ["episodes", *bounds],
                        [[str(look["episodes"]), *(look["decided"].get(b, "") for b in bounds)]
                         for look in looks]))
        steer = steer_table(d.get("steerability") or {})
        if steer is not None:
            out.append(steer)
        steering = steering_table(d.get(STEERING_KEY) or {})
        if steering is not None:
            out.append(steering)
        failed, phases = d.get("failed_in") or {}, d.get("phases") or []
        if not failed.get("candidate"):
            return out
        arms = [a for a in ("candidate", "baseline") if failed.get(a) is not None]
        rows = [[p, *(str(failed[a].get(p, 0)) for a in arms)] for p in phases]
        return [*out, ("Simulation: failed rollouts by the furthest phase they reached",
                       ["phase reached", *(f"{a} failed" for a in arms)], rows)]

    def figures(self, result: ResultJson) -> list[Figure]:
        bins = (result.get("details") or {}).get("bins") or {}
        if not bins:
            return []
        names = sorted(bins)
        fig, ax = subplots(6.4, 2.6)
        ax = ax[0, 0]
        x = np.arange(len(names) + 1)
        labels = [f"{n}\n(n={bins[n]['candidate']['n']})" for n in names] + ["overall"]
        overall = (result.get("details") or {}).get("overall", {})
        for arm, color, dx in (("candidate", CANDIDATE, -0.12), ("baseline", BASELINE, 0.12)):
            rows = [bins[n].get(arm) for n in names] + [overall.get(arm)]
            if not any(rows):
                continue
            ran = [r if r and r.get("rate") is not None else None for r in rows]  # a bin may have no rollouts
            rate = np.array([r["rate"] if r else np.nan for r in ran], dtype=float)
            lo = np.array([r["ci"][0] if r else np.nan for r in ran], dtype=float)
            hi = np.array([r["ci"][1] if r else np.nan for r in ran], dtype=float)
            ax.errorbar(x + dx, rate, yerr=[rate - lo, hi - rate], fmt="o", color=color, capsize=3,
                        label=arm)
        ax.set_xticks(x, labels)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("success (95% Wilson)")
        ax.legend(fontsize=7)
        return [("Closed-loop success per initial-state bin", svg(fig))]
