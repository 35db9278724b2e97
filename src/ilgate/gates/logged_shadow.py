"""shadow on logged data: the candidate proposes on the operator's recorded stream (issue 20).

With ``source = "logged"`` the shadow gate needs no simulator: each test-split episode is replayed
on the logged plant (``gates.logged``) at its recorded timestamps (frame n at n / fps), the
candidate's chunks pass the same chunk pipeline and executor as in deployment (latency
``latency_steps``, nothing dropped), and what the executor would send on each tick is the
candidate's *proposal*; the recorded action is what the operator sent. Nothing moves: the
operator's recording is the driver, so no success is measured.

Metrics (the sim shadow's names and units where the meaning is the same):
- ``divergence_p50/_p95/_max``: per tick, |proposal - recorded| over the motion dimensions (the robot
  card's: every one but the grippers), as the sim shadow measures it against its driver
  (``timing.motion_scale(in_std=True)``: normalised OSC for ilgate's own actions, else each dimension
  in its train std), on ticks where the candidate had a proposal.
- ``gripper_disagreement_rate``: proposal ticks on which a gripper's proposal and recorded command
  are on different sides of its open/closed boundary (``timing.gripper_midpoints``: the middle of
  its train range; 0 for the OSC gripper's +/-1).
- ``ood_score_*``, ``ood_rate``: the recorded states' OOD score (as the sim shadow's; here a property
  of the held-out data, not of the candidate).
- ``intervention_requests`` (and ``_per_episode``, ``intervention_tick_rate``): runs of at least
  ``request_ticks`` consecutive ticks with divergence > ``divergence_threshold`` or OOD score >
  ``ood_threshold`` — where the candidate, had it been driving, should have asked for help.
- ``action_envelope_exits`` / ``_exit_rate``: proposal ticks with a dimension outside the safety
  envelope: the train split's action range widened by ``envelope_margin`` of its width, inside the
  robot card's limits (``timing.action_box``, the executor's refusal box with its own margin).
  ``state_envelope_exit_rate``: recorded ticks whose state
  leaves the train split's state range widened the same way (the data's, not the candidate's).
- ``new_safety_event_classes``: classes the proposals raise (``action_envelope``, ``action_bounds``)
  that neither the recorded operator's actions (``action_envelope``) nor the train demonstrations
  (their projection mask) raised.
- ``candidate_underrun_rate``, ``stale_rejections``, ``action_age_*``, ``invariant_violations``
  (the executor's hard invariant; a violation fails the gate), ``episodes``, ``ticks``.

No ``baseline_success_rate`` and no projection metrics: without a simulator there is no projection
to ask and no outcome to count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ilgate.gates.base import Gate, Metric, RunContext
from ilgate.gates.logged import (
    NO_SUCCESS,
    EpisodeChunks,
    RecordedEpisode,
    Replay,
    recorded_episodes,
    replay,
)
from ilgate.gates.ood import OodScorer
from ilgate.gates.timing import (
    MotionScale,
    TimingContract,
    action_box,
    age_metrics,
    fail_on_violations,
    gripper_midpoints,
    histogram,
    motion_scale,
)
from ilgate.parallel import WorkerLocal, map_jobs
from ilgate.release.manifest import ReleaseManifest
from ilgate.release.robot import RobotCard
from ilgate.runtime import ConstantLatency, FaultProfile
from ilgate.verdicts import GateResult

DRIVER = "recorded operator"

# What shadow declares for its logged source, beside its closed-loop metrics.
SHADOW_METRICS = (
    Metric(
        "action_envelope_exits",
        "count",
        "logged: proposal ticks outside the train action range widened by envelope_margin, inside the "
        "robot card's limits",
    ),
    Metric("action_envelope_exit_rate", "fraction", "logged: the same, per proposal tick"),
    Metric(
        "state_envelope_exit_rate",
        "fraction",
        "logged: recorded ticks whose state leaves the widened train "
        "state range (the data's, not the candidate's)",
    ),
)


class LoggedShadowOptions(Protocol):
    """What the logged shadow reads of the shadow gate's options."""

    @property
    def latency_steps(self) -> int: ...

    @property
    def divergence_threshold(self) -> float: ...

    @property
    def ood_threshold(self) -> float: ...

    @property
    def request_ticks(self) -> int: ...

    @property
    def envelope_margin(self) -> float: ...

    @property
    def test_episodes(self) -> int | None: ...

    @property
    def record_ticks(self) -> int: ...


@dataclass(frozen=True)
class Envelope:
    """Per-dimension [lo, hi] bounds and where each came from."""

    lo: np.ndarray  # (D,)
    hi: np.ndarray  # (D,)
    source: str  # where the bounds come from
    checked: np.ndarray | None = None  # (D,) bool: the dimensions the envelope bounds (None: all)

    def exits(self, x: np.ndarray) -> np.ndarray:
        """(T,) whether any checked dimension of each row of ``x`` (T, D) is outside."""
        out = (x < self.lo) | (x > self.hi)  # (T, D)
        if self.checked is not None:
            out = out[:, self.checked]
        return np.asarray(out.any(axis=1), dtype=bool)

    def record(self, names: list[str]) -> dict[str, Any]:
        checked = self.checked if self.checked is not None else np.ones(len(names), dtype=bool)
        rows = zip(names, self.lo, self.hi, checked, strict=True)
        return {"source": self.source,
                **{n: [float(a), float(b)] if c else "not bounded" for n, a, b, c in rows}}


def state_envelope(release: ReleaseManifest, key: str, margin: float) -> Envelope:
    """The train split's range of ``key`` widened by ``margin`` x its width (the std where it is a point)."""
    st = release.stats.features[key]
    lo, hi, std = (np.asarray(v, dtype=np.float64) for v in (st.min, st.max, st.std))
    width = np.where(hi > lo, hi - lo, std)
    return Envelope(lo - margin * width, hi + margin * width, f"train range + {margin:g} of it")


def action_envelope(release: ReleaseManifest, space: RobotCard, margin: float) -> Envelope:
    """The executor's kind of action box (``timing.action_box``), with the envelope's own margin."""
    box = action_box(release, space, margin)
    assert box is not None  # a margin is given, so the train range bounds every dimension
    inside = ", inside the robot card's limits" if space.limits else ""
    # A gripper's command past its recorded open or closed end is clipped by the gripper itself
    # (a regression of a binary command overshoots it); it is bounded only by limits the card gives.
    checked = np.array([i not in space.gripper_indices or space.names[i] in space.limits
                        for i in range(space.dim)])
    return Envelope(np.asarray(box[0]), np.asarray(box[1]),
                    f"train range + {margin:g} of it{inside}; grippers by the card's limits only", checked)


def flag_runs(flags: list[bool], min_len: int) -> list[tuple[int, int]]:
    """(start, end) of runs of True at least ``min_len`` long: one intervention request (both shadows)."""
    runs, start = [], None
    for t, f in enumerate([*flags, False]):
        if f and start is None:
            start = t
        elif not f and start is not None:
            if t - start >= min_len:
                runs.append((start, t))
            start = None
    return runs


@dataclass(frozen=True)
class _Run:
    """What every logged shadow episode of one gate run shares."""

    contract: TimingContract
    profile: FaultProfile
    scale: MotionScale  # the sim shadow's divergence scale (normalised OSC, else train std)
    grippers: list[int]
    gripper_mid: np.ndarray  # (G,) each gripper's open/closed boundary (the sim shadow's)
    actions: Envelope
    states: Envelope
    obs_keys: list[str]
    scorer: OodScorer


def run_shadow(
    gate: Gate,
    ctx: RunContext,
    opts: LoggedShadowOptions,
    c: TimingContract,
    scorer: OodScorer,
    obs_keys: list[str],
    data_classes: set[str],
) -> GateResult:
    """The shadow gate on the test split's recorded episodes (see the module doc)."""
    release, space = ctx.release, c.space
    state_key = obs_keys[0]
    run = _Run(
        contract=c,
        profile=FaultProfile(
            control_hz=c.control_hz,
            request_every=c.request_every,
            latency=ConstantLatency(seconds=opts.latency_steps * c.period),
        ),
        scale=motion_scale(release, space, in_std=True),
        grippers=list(space.gripper_indices),
        gripper_mid=gripper_midpoints(release, space),
        actions=action_envelope(release, space, opts.envelope_margin),
        states=state_envelope(release, state_key, opts.envelope_margin),
        obs_keys=obs_keys,
        scorer=scorer,
    )
    episodes = recorded_episodes(ctx, opts.test_episodes)
    candidate = ctx.candidate

    def episode(ep: RecordedEpisode, local: WorkerLocal) -> tuple[dict[str, Any], dict[str, Any]]:
        candidate.reset()
        return _episode(
            ep, replay(ep, run.contract, run.profile, EpisodeChunks(candidate, None), 0), run, opts
        )

    with ctx.progress("shadow (logged): episodes", len(episodes)) as advance:
        done = map_jobs(episode, episodes, ctx.parallel, advance)
    rows, recorded = [e for e, _ in done], [r for _, r in done]
    metrics, classes = _metrics(rows, data_classes, opts.ood_threshold)
    if not run.grippers:
        # A robot with no gripper has no gripper disagreement, not a rate of 0: a bound on it is
        # skipped where the gate file marks it optional, refused where it does not.
        metrics.pop("gripper_disagreement_rate")
    details = {
        "plant": "logged",
        "note": NO_SUCCESS,
        "driver": DRIVER,
        "contract": c.record(),
        "episodes_replayed": [e.episode_index for e in episodes],
        "units": {
            "divergence": f"{run.scale.unit}, norm over {[space.names[i] for i in run.scale.dims]}",
            "gripper": "side of "
            + str({space.names[g]: float(m) for g, m in zip(run.grippers, run.gripper_mid, strict=True)}),
        },
        "envelope": {"action": run.actions.record(list(space.names)), "state_margin": opts.envelope_margin},
        "ood_reference": {
            "p95_rms_std": scorer.reference,
            "source": scorer.reference_source,
            "train_frames": int(len(scorer.train)),
        },
        "thresholds": {
            "divergence": opts.divergence_threshold,
            "ood": opts.ood_threshold,
            "request_ticks": opts.request_ticks,
        },
        "safety_classes": classes,
        "episodes": [{k: v for k, v in e.items() if k not in ("divergence", "ood", "ages")} for e in rows],
        "divergence_histogram": histogram(
            [d for e in rows for d in e["divergence"]], np.linspace(0, 2.0, 21)
        ),
        "ood_histogram": histogram([d for e in rows for d in e["ood"]], np.linspace(0, 5.0, 26)),
        "contact_force_p99": None,
    }
    artifact = ctx.write_artifact(
        "shadow_actions",
        {
            "fields": {
                "proposal": "candidate, what the executor would send",
                "recorded": "the operator's recorded action (what was sent)",
            },
            "episodes": recorded,
        },
    )
    m = metrics
    fmt = lambda x: "n/a" if x is None else f"{x:.3g}"  # noqa: E731
    evidence = {
        "no_new_safety_classes": (
            f"shadow on logged data ({len(rows)} recorded test episodes; {NO_SUCCESS}): new safety-event "
            f"classes in the candidate's proposals: {', '.join(classes['new']) or 'none'} (candidate: "
            f"{', '.join(classes['candidate']) or 'none'}; recorded operator and data: "
            f"{', '.join(classes['baseline']) or 'none'})"
        ),
        "reported_together": (
            f"shadow on logged data: {m['intervention_requests']} intervention request(s) the candidate "
            f"would have raised, divergence from the recorded actions p95 {fmt(m['divergence_p95'])} "
            f"{run.scale.unit}, "
            f"gripper disagreement {fmt(m.get('gripper_disagreement_rate'))}, {m['action_envelope_exits']} "
            f"proposal(s) outside the envelope, OOD p95 {fmt(m['ood_score_p95'])}; {NO_SUCCESS}"
        ),
    }
    result = gate.result(ctx, metrics, details=details, artifacts=[artifact], evidence=evidence)
    return fail_on_violations(result, int(metrics["invariant_violations"]))


def _episode(
    ep: RecordedEpisode, r: Replay, run: _Run, opts: LoggedShadowOptions
) -> tuple[dict[str, Any], dict[str, Any]]:
    res = r.run
    prop, rec = np.stack(r.plant.sent), r.plant.recorded  # (T, A) each
    ran = np.asarray([not x.is_fallback for x in res.trail])  # (T,) the candidate had a proposal
    divergence = run.scale.norm(prop - rec)  # (T,) over the motion dimensions, as the sim shadow's
    # A gripper's side: above or below its open/closed boundary (OSC: the sign of +/-1).
    sides = [np.sign(x[ran][:, run.grippers] - run.gripper_mid) for x in (prop, rec)]  # (T_ran, G) each
    observed = np.concatenate(
        [ep.obs[k].reshape(ep.length, -1).astype(np.float64) for k in run.obs_keys], axis=1
    )  # (T, D)
    ood = run.scorer.score(observed)  # (T,)
    flag_div = (divergence > opts.divergence_threshold) & ran
    flag_ood = ood > opts.ood_threshold
    requests = flag_runs((flag_div | flag_ood).tolist(), opts.request_ticks)
    reasons = {"divergence": 0, "ood": 0}
    for s, e in requests:
        reasons["divergence" if flag_div[s:e].any() else "ood"] += 1
    m = res.metrics
    row = {
        "episode_index": ep.episode_index,
        "ticks": len(prop),
        "candidate_ticks": int(ran.sum()),
        "underrun_ticks": m.underrun_ticks,
        "stale_rejections": m.stale_rejections,
        "rejections": {**m.rejected, **{f"dropped.{k}": v for k, v in m.dropped.items()}},
        "action_bounds_rejections": int(m.rejected.get("action_bounds", 0)),
        "gripper_disagreements": int((sides[0] != sides[1]).any(axis=1).sum()) if run.grippers else 0,
        "action_envelope_exits": int((run.actions.exits(prop) & ran).sum()),
        "recorded_envelope_exits": int(run.actions.exits(rec).sum()),
        "state_envelope_exits": int(run.states.exits(ep.state).sum()),
        "intervention_requests": len(requests),
        "request_reasons": reasons,
        "request_spans": [list(x) for x in requests],
        "flagged_ticks": int((flag_div | flag_ood).sum()),
        "violations": res.violations[:5],
        "n_violations": len(res.violations),
        "ages": [x.age for x in res.trail if x.age is not None],
        "divergence": divergence[ran].tolist(),
        "ood": ood.tolist(),
    }
    n = opts.record_ticks
    rec_out = {
        "episode_index": ep.episode_index,
        "phase": list(ep.phases[:n]),
        "proposal": prop[:n].tolist(),
        "recorded": rec[:n].tolist(),
        "candidate_ran": ran[:n].tolist(),
        "divergence": divergence[:n].tolist(),
        "ood_score": ood[:n].tolist(),
    }
    return row, rec_out


def _metrics(
    rows: list[dict[str, Any]], data_classes: set[str], ood_threshold: float
) -> tuple[dict[str, Any], dict[str, Any]]:
    div = [d for e in rows for d in e["divergence"]]
    ood = [d for e in rows for d in e["ood"]]
    ages = [a for e in rows for a in e["ages"]]
    ticks = sum(e["ticks"] for e in rows)
    cand_ticks = sum(e["candidate_ticks"] for e in rows)
    exits = sum(e["action_envelope_exits"] for e in rows)
    q = lambda v, p: float(np.percentile(v, p)) if v else None  # noqa: E731
    cand = ({"action_envelope"} if exits else set()) | (
        {"action_bounds"} if any(e["action_bounds_rejections"] for e in rows) else set()
    )
    recorded = {"action_envelope"} if any(e["recorded_envelope_exits"] for e in rows) else set()
    base = recorded | data_classes
    new = sorted(cand - base)
    requests = sum(e["intervention_requests"] for e in rows)
    m: dict[str, Any] = {
        "episodes": len(rows),
        "ticks": ticks,
        "divergence_p50": q(div, 50),
        "divergence_p95": q(div, 95),
        "divergence_max": max(div, default=None),
        "gripper_disagreement_rate": sum(e["gripper_disagreements"] for e in rows) / cand_ticks
        if cand_ticks
        else None,
        "ood_score_p50": q(ood, 50),
        "ood_score_p95": q(ood, 95),
        "ood_score_max": max(ood, default=None),
        "ood_rate": float(np.mean(np.asarray(ood) > ood_threshold)) if ood else None,
        "intervention_requests": requests,
        "intervention_requests_per_episode": requests / len(rows) if rows else None,
        "intervention_tick_rate": sum(e["flagged_ticks"] for e in rows) / ticks if ticks else None,
        "new_safety_event_classes": len(new),
        "action_envelope_exits": exits,
        "action_envelope_exit_rate": exits / cand_ticks if cand_ticks else None,
        "state_envelope_exit_rate": sum(e["state_envelope_exits"] for e in rows) / ticks if ticks else None,
        "candidate_underrun_rate": sum(e["underrun_ticks"] for e in rows) / ticks if ticks else None,
        "stale_rejections": sum(e["stale_rejections"] for e in rows),
        **age_metrics(ages),
        "invariant_violations": sum(e["n_violations"] for e in rows),
    }
    return m, {
        "candidate": sorted(cand),
        "baseline": sorted(base),
        "recorded_operator": sorted(recorded),
        "demonstrations": sorted(data_classes),
        "new": new,
    }
