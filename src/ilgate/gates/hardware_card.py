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
from ilgate.gates.timing import TimingContract, TimingOptions, keys, timing_contract
from ilgate.hashing import canonical, file_sha256
from ilgate.release.frames import read_frames
from ilgate.release.robot import OSC_UNIT
from ilgate.report.markdown import md_text
from ilgate.report.provenance import tree_refs
from ilgate.report.section import ResultJson, Table, cell
from ilgate.sim.tasks import POS_SCALE

CARD_FORMAT = "ilgate.trial_card/1"
STATUS = "not executed"
SIGN_OFF_ROLES = ("cell safety owner", "trial operator (holds the E-stop)", "policy owner")


class HardwareCardOptions(TimingOptions):
    workspace_margin_m: float = Field(0.02, ge=0, description="widening of the train q01/q99 eef box (m)")
    state_margin_frac: float = Field(
        0.05, ge=0, le=1, description="widening of each state (and absolute command) dimension's train "
                                      "q01/q99 range, as a fraction of it")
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
                                            "workspace_volume_m3 (None / absent where the robot has none)"),
        Metric("executed", "0/1", "always 0: ilgate executes nothing on hardware"),
    )
    headline = ("abort_thresholds", "abort_thresholds_missing", "rollback_available", "executed")
    checklist = ("stop_authority",)
    needs = ("delay_drop", "shadow")  # their summaries become abort thresholds

    def run(self, ctx: RunContext) -> GateResult:
        opts = ctx.options_for(HardwareCardOptions)
        card = ctx.release.task_card
        c = timing_contract(ctx, opts)
        envelope = self._envelope(ctx, opts, c)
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
                + ("hold the last command sent; never a command to 0)" if c.executor.absolute else
                   "zero motion, grippers held); never the last action"),
                "authority_change": "a takeover or stop purges every queued chunk (chunk executor)",
                "stop_tested_by": "",
                "stop_test_date": "",
            },
            "abort_thresholds": aborts,
            "closed_loop": self._closed_loop(ctx),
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
                "classical_fallback": ("the task's scripted controller, or " if card.env_name else "")
                + "hold (" + ("the last command" if c.executor.absolute else "zero motion, grippers held")
                + ")",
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
        }
        if envelope["workspace_m"] is not None:
            ws = envelope["workspace_m"]
            metrics["envelope.workspace_volume_m3"] = float(np.prod(np.subtract(ws["hi"], ws["lo"])))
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
    def _closed_loop(ctx: RunContext) -> dict[str, Any]:
        """Whether closed-loop success was measured before this card, and the trial that measures it."""
        sim = ctx.earlier.get("simulation")
        measured = sim is not None and str(sim.status) == "pass"
        statement = ("closed-loop success was measured in simulation (gate simulation: pass)"
                     if measured else
                     "NO closed-loop success was measured: no simulation gate passed in this run (a robot "
                     "with no simulator is judged on its recorded data only: offline error, replayed chunks, "
                     "the contract under faults on a logged plant, and shadow on the operator's stream). The "
                     "trial below is the first closed-loop test of this checkpoint.")
        procedure = [
            "Check every sign-off below is filled in, and that the E-stop and the controller watchdog work: "
            "trigger each once with the robot powered and the policy not running.",
            "Place the robot inside the state envelope above; start from the start state of a held-out "
            "episode of the release.",
            "Run the checkpoint with the reduced limits loaded in the controller, the trial operator holding "
            "the E-stop; stop at once on any abort threshold.",
            "Record each attempt (success, abort and its reason, duration); a bounded trial is a handful of "
            "attempts, not an evaluation: decide on more only after review.",
        ]
        return {"measured": measured, "statement": statement, "procedure": procedure}

    @staticmethod
    def _sha(path) -> str | None:
        return file_sha256(path) if path.is_file() else None

    def _checkpoint(self, ctx: RunContext) -> dict[str, Any]:
        m, ws = ctx.candidate_manifest, ctx.workspace
        return {"id": m.checkpoint_id, "stage": m.stage, "content_digest": m.content_digest,
                "manifest_sha256": self._sha(ws.manifest_path("checkpoints", m.checkpoint_id)),
                "files": tree_refs(ws.root, ws.checkpoint_dir(m.checkpoint_id))}

    @staticmethod
    def _envelope(ctx: RunContext, opts: HardwareCardOptions, c: TimingContract) -> dict[str, Any]:
        """The reduced envelope, from the train split's observed range and the robot card; every
        limit is finite or absent (a robot with no end-effector position has no workspace box, and
        is bounded by its state envelope instead)."""
        card = ctx.release.task_card
        space = c.space
        state_key, _, action_key = keys(ctx)
        safety = card.safety
        names = card.observation_layout.get(state_key, [])
        eef = (
            [names.index(f"eef_pos.{a}") for a in "xyz"]
            if all(f"eef_pos.{a}" in names for a in "xyz")
            else None
        )
        st = ctx.release.stats.features[state_key]
        workspace = None
        if eef is not None:
            lo = np.asarray(st.q01)[eef] - opts.workspace_margin_m
            hi = np.asarray(st.q99)[eef] + opts.workspace_margin_m
            ws_source = f"train q01/q99 of the observed eef position -/+ {opts.workspace_margin_m} m"
            if safety is not None:
                lo, hi = np.maximum(lo, safety.workspace_lo), np.minimum(hi, safety.workspace_hi)
                ws_source += ", inside the task's safety box"
            workspace = {"lo": lo.tolist(), "hi": hi.tolist(), "unit": "m", "source": ws_source}
        elif safety is not None:
            workspace = {"lo": list(safety.workspace_lo), "hi": list(safety.workspace_hi), "unit": "m",
                         "source": "the task's safety box (no eef position in the state layout)"}
        # The state envelope: every proprioceptive dimension inside its train range, widened by
        # workspace_margin_frac of that range (joints for a joint-space robot).
        q01, q99 = np.asarray(st.q01, dtype=np.float64), np.asarray(st.q99, dtype=np.float64)
        widen = (q99 - q01) * opts.state_margin_frac
        # A state component named like an action dimension (a joint's measured position) is in
        # that dimension's unit; anything else in the task card's observation units, if any.
        state_units = card.observation_units.get(state_key) or [
            space.unit(n) if n in space.names else "state units" for n in (names or [""] * len(q01))]
        state_box = {"names": list(names) or [f"s{i}" for i in range(len(q01))],
                     "lo": (q01 - widen).tolist(), "hi": (q99 + widen).tolist(), "units": list(state_units),
                     "source": f"train q01/q99 of {state_key}, widened by {opts.state_margin_frac:g} of "
                               "the range"}
        data = read_frames(ctx.release_path, [state_key, action_key], ctx.release.split_episodes("train"))
        track = eef if eef is not None else list(range(len(q01)))
        x = data.columns[state_key][:, track].astype(np.float64)  # (N, 3) eef, else (N, S) the state
        steps = [np.abs(np.diff(x[s:s + n], axis=0)) * card.fps  # (n-1, D) per second
                 for s, n in zip(data.starts, data.lengths, strict=True) if n > 1]
        speed_p99 = state_speed = None
        if steps and eef is not None:
            speed_p99 = float(np.percentile(np.concatenate([np.linalg.norm(v, axis=1) for v in steps]), 99))
        elif steps:
            state_speed = (np.percentile(np.concatenate(steps), 99, axis=0) * opts.speed_factor).tolist()
        actions = data.columns[action_key].astype(np.float64)  # (N, A)
        motion = [i for i in range(space.dim) if i not in space.gripper_indices]
        if space.absolute:
            # Targets: the commanded range (train q01/q99, widened like the state) and the largest
            # change between ticks (train p99 x speed_factor).
            a_lo, a_hi = np.percentile(actions, 1, axis=0), np.percentile(actions, 99, axis=0)
            a_widen = (a_hi - a_lo) * opts.state_margin_frac
            a_lo, a_hi = a_lo - a_widen, a_hi + a_widen
            diffs = [np.abs(np.diff(actions[s:s + n], axis=0))
                     for s, n in zip(data.starts, data.lengths, strict=True) if n > 1]
            step_p99 = np.percentile(np.concatenate(diffs), 99, axis=0) if diffs else np.zeros(space.dim)
            max_action = step_p99 * opts.speed_factor
            action_source = (f"train p99 |change of the command per tick| x speed_factor {opts.speed_factor}"
                             "; "
                             f"commands inside train q01/q99 widened by {opts.state_margin_frac:g}")
        else:
            act_p99 = np.percentile(np.abs(actions), 99, axis=0)  # (A,)
            factor = np.ones(space.dim)
            factor[motion] = opts.speed_factor  # open/close is not a speed: a gripper keeps its command
            max_action = act_p99 * factor
            if safety is not None and len(safety.max_delta) == space.dim:
                max_action = np.minimum(max_action, safety.max_delta)
            a_lo = a_hi = None
            action_source = (f"train p99 |action| x speed_factor {opts.speed_factor} (motion dims)"
                             + (", inside the projection's max_delta" if safety is not None else ""))
        for name, (lo_lim, hi_lim) in space.limits.items():  # the card's limits always bound
            i = space.names.index(name)
            if a_lo is not None and a_hi is not None:
                a_lo[i], a_hi[i] = max(a_lo[i], lo_lim), min(a_hi[i], hi_lim)
            if not space.absolute:
                max_action[i] = min(max_action[i], max(abs(lo_lim), abs(hi_lim)))
        units = (f"{OSC_UNIT}; 1.0 = {POS_SCALE} m / step" if {space.units[i] for i in motion} == {OSC_UNIT}
                 else ", ".join(f"{n} {u}" for n, u in zip(space.names, space.units, strict=True)))
        force = float(safety.contact_force_limit) * opts.force_factor if safety else None
        shadow = ctx.summary("shadow", ShadowSummary)
        force_p99 = shadow.contact_force_p99 if shadow else None
        return {
            "workspace_m": workspace,
            "state_box": state_box,
            "max_eef_speed_m_s": None if speed_p99 is None else speed_p99 * opts.speed_factor,
            "max_state_speed": state_speed,
            "speed_source": (
                f"train p99 eef speed {round(speed_p99, 4)} m/s x speed_factor {opts.speed_factor}"
                if speed_p99 is not None else
                f"train p99 |change per second| of each {state_key} dimension x speed_factor "
                f"{opts.speed_factor} (no eef position in the state layout)"
            ),
            "action_names": list(space.names),
            "max_action": [float(v) for v in max_action],
            "command_range": (None if a_lo is None or a_hi is None
                              else {"lo": a_lo.tolist(), "hi": a_hi.tolist()}),
            "max_action_units": units,
            "action_kind": space.action_kind,
            "action_source": action_source,
            "contact_force_limit_n": force,
            "force_source": (f"task card limit x force_factor {opts.force_factor}" if safety is not None else
                             "not derived: the task card gives no contact-force limit (the robot's own "
                             "force/torque limits apply)")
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
        ]
        # The envelope's limits, each only where the robot has it (a limit of None is no limit).
        box = envelope["state_box"]
        for condition, limit, unit in (
            ("end-effector leaves the reduced workspace", envelope["workspace_m"], ""),
            ("a state dimension leaves the state envelope", {"lo": box["lo"], "hi": box["hi"]}, ""),
            ("contact force above the reduced limit", envelope["contact_force_limit_n"], " (N)"),
            ("end-effector speed above the reduced limit", envelope["max_eef_speed_m_s"], " (m/s)"),
            ("a state dimension's speed above the reduced limit", envelope["max_state_speed"], " (units/s)"),
            ("a command outside the reduced command range", envelope["command_range"], ""),
        ):
            if limit is not None:
                aborts.append({"condition": condition + unit, "limit": limit, "source": "envelope",
                               "action": "stop"})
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
        unit = x.get("unit", "")
        return f"lo {[round(v, 4) for v in x['lo']]}, hi {[round(v, 4) for v in x['hi']]}" + (
            f" {unit}" if unit else "")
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
        *([f"| workspace | {_v(env['workspace_m'])} | {env['workspace_m']['source']} |"]
          if env.get("workspace_m") else []),
        f"| state ({', '.join(env['state_box']['names'])}) | "
        f"{_v({'lo': env['state_box']['lo'], 'hi': env['state_box']['hi']})} "
        f"({', '.join(dict.fromkeys(env['state_box']['units']))}) | {env['state_box']['source']} |",
        *([f"| end-effector speed | {_v(env['max_eef_speed_m_s'])} m/s | {env['speed_source']} |"]
          if env.get("max_eef_speed_m_s") is not None else
          [f"| state speed | {_v(env.get('max_state_speed'))} per s | {env['speed_source']} |"]),
        f"| action per step | {_v(env['max_action'])} | {env['action_source']} ({env['max_action_units']}) |",
        *([f"| command range | {_v(env['command_range'])} | {env['action_source']} |"]
          if env.get("command_range") else []),
        f"| contact force | {_v(env['contact_force_limit_n'])} N | {env['force_source']} |",
    ]
    closed = card.get("closed_loop")
    if closed:
        lines += ["", "## Closed-loop evidence", "", f"- {md_text(closed['statement'])}", "",
                  "## What the trial asks of a person on the robot", "",
                  *[f"{i}. {md_text(step)}" for i, step in enumerate(closed["procedure"], 1)]]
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
