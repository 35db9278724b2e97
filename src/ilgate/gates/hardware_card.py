"""hardware_card: the human-reviewed card for a bounded hardware trial — written, never executed.

Nothing in ilgate can move hardware. This gate writes ``reports/<run_id>/trial_card.json`` and
``trial_card.md`` (both hashed into the report as artifacts) with status ``not executed``:

- the checkpoint, release and processor with their digests, and the evidence of earlier gates;
- a **reduced envelope** derived from the train split with margins: the end-effector workspace
  (train q01/q99 of the observed position, widened by ``workspace_margin_m``, inside the task's
  safety box), the end-effector speed (train p99 x ``speed_factor``), per-dimension action
  limits (train p99 |action| x ``speed_factor``, inside the projection's max_delta) and the
  contact-force limit (the task card's x ``force_factor``);
- **independent stop authority**: the cell's E-stop and controller watchdog, outside ilgate and
  the policy, with the watchdog deadline and fallback from the timing contract;
- **abort thresholds** from the delay_drop and shadow summaries (``needs``, handed over typed by
  the runner), each naming the metric and value it came from;
- the **rollback**: the ledger's previous approved checkpoint (``ctx.previous_approved``: the
  same one the decision names, ``ilgate.ledger.previous_approved``), and the classical fallback;
- blank **sign-off** fields.

Metrics: ``abort_thresholds`` (count), ``abort_thresholds_missing`` (thresholds whose source
gate did not run), ``rollback_available`` (1 when the ledger has a previous approved
checkpoint), ``envelope.*`` and ``executed`` (always 0). A failure returns to the previous
approved checkpoint.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field

from ilgate.fsio import atomic_write_json, atomic_write_text
from ilgate.gates.base import ArtifactRef, Gate, GateResult, Metric, RunContext
from ilgate.gates.delay_drop import DelayDropSummary
from ilgate.gates.shadow import ShadowSummary
from ilgate.gates.timing import GRIPPER, TimingContract, TimingOptions, keys, timing_contract
from ilgate.hashing import canonical, file_sha256
from ilgate.release.frames import read_frames
from ilgate.report.markdown import md_text
from ilgate.report.provenance import tree_refs
from ilgate.report.section import ResultJson, Table, cell
from ilgate.sim.tasks import POS_SCALE

CARD_FORMAT = "ilgate.trial_card/1"
STATUS = "not executed"
SIGN_OFF_ROLES = ("cell safety owner", "trial operator (holds the E-stop)", "policy owner")


class HardwareCardOptions(TimingOptions):
    workspace_margin_m: float = Field(0.02, ge=0, description="widening of the train q01/q99 eef box (m)")
    speed_factor: float = Field(
        0.5, gt=0, le=1, description="fraction of the train p99 speed / action allowed"
    )
    force_factor: float = Field(
        0.5, gt=0, le=1, description="fraction of the task card's contact-force limit"
    )
    abort_margin: float = Field(
        0.05, ge=0, description="absolute slack on rate thresholds taken from simulation"
    )


class HardwareCardGate(Gate):
    name = "hardware_card"
    owner = "previous approved checkpoint"
    Options = HardwareCardOptions
    metrics = (
        Metric("abort_thresholds", "count", "abort thresholds on the card"),
        Metric("abort_thresholds_missing", "count", "thresholds not derived: their source gate did not run"),
        Metric("rollback_available", "0/1", "1 when the ledger has a previous approved checkpoint"),
        Metric("envelope.*", "m/s, N, m^3", "the reduced envelope: max_eef_speed_m_s, contact_force_limit_n, "
                                            "workspace_volume_m3"),
        Metric("executed", "0/1", "always 0: ilgate executes nothing on hardware"),
    )
    headline = ("abort_thresholds", "abort_thresholds_missing", "rollback_available", "executed")
    checklist = ("stop_authority",)
    needs = ("delay_drop", "shadow")  # their summaries become abort thresholds

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(HardwareCardOptions)
        card = ctx.release.task_card
        c = timing_contract(ctx, opts)
        envelope = self._envelope(ctx, opts)
        aborts, missing = self._aborts(ctx, opts, c, envelope)
        prev = ctx.previous_approved
        trial = {
            "format": CARD_FORMAT,
            "status": STATUS,
            "statement": (
                "ilgate has no hardware interface and executes nothing from this card. It is a "
                "proposal for a bounded hardware trial, to be reviewed and signed by people."
            ),
            "task": {"task": card.task, "robot": card.robot, "controller": card.controller, "fps": card.fps},
            "checkpoint": self._checkpoint(ctx),
            "release": {
                "id": ctx.release.release_id,
                "manifest_sha256": self._sha(ctx.workspace.manifest_path("datasets", ctx.release.release_id)),
            },
            "processor": {
                "id": ctx.processor.processor_id,
                "manifest_sha256": self._sha(
                    ctx.workspace.manifest_path("processors", ctx.processor.processor_id)
                ),
            },
            "evidence": {
                name: {
                    "status": str(r.status),
                    "owner": r.owner,
                    "artifacts": [{"path": a.path, "sha256": a.sha256} for a in r.artifacts],
                }
                for name, r in ctx.earlier.items()
            },
            "timing": c.record(),
            "envelope": envelope,
            "stop_authority": {
                "independent_stop": (
                    "hardware E-stop held by the trial operator, and the controller's own "
                    "watchdog and force/collision gates; none is owned by ilgate or the policy"
                ),
                "watchdog_deadline_s": c.deadline_s,
                "on_deadline_miss": f"the controller's validated fallback ({c.executor.default_fallback}: "
                "zero motion, gripper held); never the last action",
                "authority_change": "a takeover or stop purges every queued chunk (chunk executor)",
                "stop_tested_by": "",
                "stop_test_date": "",
            },
            "abort_thresholds": aborts,
            "rollback": {
                "previous_approved_checkpoint": prev.checkpoint_id if prev else None,
                "ledger": None
                if prev is None
                else {
                    "ladder": prev.ladder,
                    "seq": prev.seq,
                    "run_id": prev.run_id,
                    "stage": prev.stage,
                    "digest": prev.digest,
                },
                "instruction": (
                    f"redeploy {prev.checkpoint_id} (the ledger's previous approved checkpoint; "
                    "`ilgate ladder status` shows the chain)"
                )
                if prev
                else "no previous approved checkpoint: roll back to the classical fallback",
                "classical_fallback": "the task's scripted controller, or hold (zero motion, gripper held)",
            },
            "sign_off": [
                {"role": r, "name": "", "date": "", "decision": "", "signature": ""} for r in SIGN_OFF_ROLES
            ],
        }
        artifacts = self._write(ctx, trial)
        metrics = {
            "abort_thresholds": len(aborts), "abort_thresholds_missing": len(missing),
            "rollback_available": int(prev is not None), "executed": 0,
            "envelope.max_eef_speed_m_s": envelope["max_eef_speed_m_s"],
            "envelope.contact_force_limit_n": envelope["contact_force_limit_n"],
            "envelope.workspace_volume_m3": float(np.prod(np.subtract(envelope["workspace_m"]["hi"],
                                                                      envelope["workspace_m"]["lo"]))),
        }
        gaps = f" (not derived: {', '.join(missing)} did not run)" if missing else ""
        evidence = {
            "stop_authority": (
                f"trial card {artifacts[0].path} (sha256 {artifacts[0].sha256[:12]}) lists independent stop "
                "authority (E-stop and controller watchdog outside ilgate and the policy) and "
                f"{len(aborts)} abort thresholds from delay_drop and shadow{gaps}; status \"{STATUS}\", "
                "sign-off fields blank: "
                "approval is a human step before any bounded trial"
            )
        }
        return self.result(ctx, metrics, details={"card": trial, "missing": missing}, artifacts=artifacts,
                           evidence=evidence)

    # ---- pieces -----------------------------------------------------------------------------
    @staticmethod
    def _sha(path) -> str | None:
        return file_sha256(path) if path.is_file() else None

    def _checkpoint(self, ctx: RunContext) -> dict[str, Any]:
        m, ws = ctx.candidate_manifest, ctx.workspace
        return {"id": m.checkpoint_id, "stage": m.stage, "content_digest": m.content_digest,
                "manifest_sha256": self._sha(ws.manifest_path("checkpoints", m.checkpoint_id)),
                "files": tree_refs(ws.root, ws.checkpoint_dir(m.checkpoint_id))}

    @staticmethod
    def _envelope(ctx: RunContext, opts: HardwareCardOptions) -> dict[str, Any]:
        card = ctx.release.task_card
        state_key, _, action_key = keys(ctx)
        safety = card.safety
        names = card.observation_layout.get(state_key, [])
        eef = (
            [names.index(f"eef_pos.{a}") for a in "xyz"]
            if all(f"eef_pos.{a}" in names for a in "xyz")
            else None
        )
        st = ctx.release.stats.features[state_key]
        box_lo = np.asarray(safety.workspace_lo) if safety else np.full(3, -np.inf)
        box_hi = np.asarray(safety.workspace_hi) if safety else np.full(3, np.inf)
        if eef is not None:
            lo = np.maximum(np.asarray(st.q01)[eef] - opts.workspace_margin_m, box_lo)
            hi = np.minimum(np.asarray(st.q99)[eef] + opts.workspace_margin_m, box_hi)
            ws_source = (f"train q01/q99 of the observed eef position -/+ {opts.workspace_margin_m} m, "
                         "inside the task's safety box")
        else:
            lo, hi, ws_source = box_lo, box_hi, "the task's safety box (no eef position in the state layout)"
        data = read_frames(ctx.release_path, [state_key, action_key], ctx.release.split_episodes("train"))
        speeds = []
        if eef is not None:
            pos = data.columns[state_key][:, eef].astype(np.float64)  # (N, 3)
            for s, n in zip(data.starts, data.lengths, strict=True):
                if n > 1:
                    speeds.append(
                        np.linalg.norm(np.diff(pos[s : s + n], axis=0), axis=1) * card.fps
                    )  # (n-1,) m/s
        speed_p99 = float(np.percentile(np.concatenate(speeds), 99)) if speeds else None
        act_p99 = np.percentile(np.abs(data.columns[action_key].astype(np.float64)), 99, axis=0)  # (A,)
        max_delta = np.asarray(safety.max_delta) if safety else np.ones_like(act_p99)
        factor = np.full(len(act_p99), opts.speed_factor)
        factor[GRIPPER:] = 1.0  # open/close is not a speed: the gripper keeps its full command
        force = float(safety.contact_force_limit) * opts.force_factor if safety else None
        shadow = ctx.summary("shadow", ShadowSummary)
        force_p99 = shadow.contact_force_p99 if shadow else None
        return {
            "workspace_m": {"lo": lo.tolist(), "hi": hi.tolist(), "source": ws_source},
            "max_eef_speed_m_s": None if speed_p99 is None else speed_p99 * opts.speed_factor,
            "speed_source": (
                f"train p99 eef speed {speed_p99 if speed_p99 is None else round(speed_p99, 4)} m/s "
                f"x speed_factor {opts.speed_factor}"
            ),
            "max_action": np.minimum(act_p99 * factor, max_delta).tolist(),
            "max_action_units": f"normalised OSC_POSE; 1.0 = {POS_SCALE} m / step",
            "action_source": f"train p99 |action| x speed_factor {opts.speed_factor} (motion dims), inside "
            "the projection's max_delta",
            "contact_force_limit_n": force,
            "force_source": f"task card limit x force_factor {opts.force_factor}"
            + (f"; the baseline's p99 contact force in shadow was {force_p99:.3g} N" if force_p99 else ""),
            "warnings": (
                [f"the baseline needed {force_p99:.3g} N (p99) in shadow, above the reduced limit"]
                if force_p99 and force is not None and force_p99 > force
                else []
            ),
        }

    @staticmethod
    def _aborts(ctx: RunContext, opts: HardwareCardOptions, c: TimingContract, envelope: dict[str, Any]
                ) -> tuple[list[dict[str, Any]], list[str]]:
        aborts: list[dict[str, Any]] = [
            {
                "condition": "an executed action comes from an expired or rejected chunk",
                "limit": 0,
                "source": "chunk executor hard invariant",
                "action": "stop",
            },
            {
                "condition": "end-effector leaves the reduced workspace",
                "limit": envelope["workspace_m"],
                "source": "envelope",
                "action": "stop",
            },
            {
                "condition": "contact force above the reduced limit (N)",
                "limit": envelope["contact_force_limit_n"],
                "source": "envelope",
                "action": "stop",
            },
            {
                "condition": "end-effector speed above the reduced limit (m/s)",
                "limit": envelope["max_eef_speed_m_s"],
                "source": "envelope",
                "action": "stop",
            },
        ]
        missing: list[str] = []
        dd = ctx.summary("delay_drop", DelayDropSummary)
        if dd is not None:
            # The trial runs without injected drops: its reference is the in-budget latencies at the
            # grid's lowest drop rate.
            profiles = list(dd.profiles)
            lowest = min((p.drop_rate for p in profiles), default=0.0)
            budget = [p for p in profiles if p.in_budget and p.drop_rate == lowest] or profiles

            def worst(key: str) -> float:
                return max((v for v in (getattr(p, key) for p in budget) if v is not None), default=0.0)

            for key, what in (("deadline_miss_rate", "deadline-miss rate over the last 20 requests"),
                              ("underrun_rate", "underrun (fallback) rate over the last 100 ticks")):
                value = worst(key)
                aborts.append({"condition": f"{what} above the limit", "limit": value + opts.abort_margin,
                               "source": f"delay_drop: worst in-budget {key} at drop {lowest:g}: {value:.3g} "
                                         f"+ {opts.abort_margin}",
                               "action": "stop"})
            cap = c.max_age_s  # the executor's own limit
            age = worst("action_age_max_s")
            aborts.append(
                {
                    "condition": "executed action age above the limit (s)",
                    "limit": min(age, cap) if age else cap,
                    "source": f"delay_drop: worst in-budget action_age_max_s {age:.3g}, capped by max_age",
                    "action": "stop",
                }
            )
        else:
            missing.append("delay_drop")
        sh = ctx.summary("shadow", ShadowSummary)
        if sh is not None:
            per_ep = sh.intervention_requests_per_episode or 0.0
            aborts += [
                {
                    "condition": "OOD score of the observed state above the limit for "
                    f"{sh.request_ticks} consecutive ticks",
                    "limit": sh.ood_threshold,
                    "source": f"shadow: ood_threshold; shadow p95 was {_fmt(sh.ood_score_p95)}",
                    "action": "takeover",
                },
                {
                    "condition": "intervention requests per episode above the limit",
                    "limit": per_ep + 1.0,
                    "source": f"shadow: {per_ep:.3g} per episode + 1",
                    "action": "stop trial",
                },
                {
                    "condition": "projection rate of the policy's actions above the limit",
                    "limit": (sh.projection_rate or 0.0) + opts.abort_margin,
                    "source": f"shadow: projection_rate {_fmt(sh.projection_rate)} + {opts.abort_margin}",
                    "action": "stop trial",
                },
            ]
        else:
            missing.append("shadow")
        return aborts, missing

    def _write(self, ctx: RunContext, trial: dict[str, Any]) -> list[ArtifactRef]:
        # The card sits beside report.json (reports/<run_id>/), not under artifacts/: it is the
        # document a reviewer signs. Both files are hashed into the report like any artifact.
        root = ctx.report_dir or ctx.artifacts_dir.parent
        atomic_write_json(root / "trial_card.json", canonical(trial))
        atomic_write_text(root / "trial_card.md", render_trial_card(trial))
        return [ArtifactRef(name=name, path=file, sha256=file_sha256(root / file))
                for name, file in (("trial_card", "trial_card.json"), ("trial_card_md", "trial_card.md"))]

    # ---- its part of the report -------------------------------------------------------------
    def tables(self, result: ResultJson) -> list[Table]:
        card = (result.get("details") or {}).get("card")
        if not card:
            return []
        rows = [
            [
                a["condition"],
                cell(a["limit"]) if not isinstance(a["limit"], dict) else "see card",
                a["action"],
                a["source"],
            ]
            for a in card.get("abort_thresholds", [])
        ]
        return [(f"Hardware trial card — status: {card['status']} (abort thresholds)",
                 ["condition", "limit", "action", "source"], rows)]


def _fmt(x: Any) -> str:
    return "n/a" if x is None else f"{x:.3g}"


# ---- trial_card.md: the card as a reviewer reads it (a pure function of its JSON, so its sha256
# is reproducible like the report's) ---------------------------------------------------------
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
        # Task, robot and controller are the release's task card: from the dataset, drawn as written.
        f"- task {md_text(card['task']['task'])} on {md_text(card['task']['robot'])} / "
        f"{md_text(card['task']['controller'])} at {card['task']['fps']} Hz",
        "- evidence: " + (", ".join(f"{g} {e['status']}" for g, e in card["evidence"].items()) or "none"), "",
        "## Reduced envelope", "",
        "| limit | value | derived from |", "|---|---|---|",
        f"| workspace | {_v(env['workspace_m'])} | {env['workspace_m']['source']} |",
        f"| end-effector speed | {_v(env['max_eef_speed_m_s'])} m/s | {env['speed_source']} |",
        f"| action per step | {_v(env['max_action'])} | {env['action_source']} ({env['max_action_units']}) |",
        f"| contact force | {_v(env['contact_force_limit_n'])} N | {env['force_source']} |",
    ]
    lines += [f"\n**Warning:** {md_text(w)}" for w in env.get("warnings", [])]
    lines += [
        "",
        "## Independent stop authority",
        "",
        f"- {stop['independent_stop']}",
        f"- watchdog deadline {_v(stop['watchdog_deadline_s'])} s; on a miss: {stop['on_deadline_miss']}",
        f"- {stop['authority_change']}",
        "- stop tested by: ______________________  date: ____________",
        "",
        "## Abort thresholds",
        "",
        "| condition | limit | action | source |",
        "|---|---|---|---|",
        *[
            f"| {a['condition']} | {_v(a['limit'])} | {a['action']} | {a['source']} |"
            for a in card["abort_thresholds"]
        ],
        "",
        "## Rollback",
        "",
        f"- {rb['instruction']}",
        f"- classical fallback: {rb['classical_fallback']}",
        "",
        "## Timing contract",
        "",
        ", ".join(f"{k} {_v(v)}" for k, v in sorted(card["timing"].items())),
        "",
        "## Sign-off (all required before any trial)",
        "",
        "| role | name | date | decision | signature |",
        "|---|---|---|---|---|",
        *[f"| {s['role']} | | | | |" for s in card["sign_off"]],
        "",
    ]
    return "\n".join(lines)
