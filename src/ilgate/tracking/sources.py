"""A gate run or a ladder run, verified, as a :class:`~ilgate.tracking.record.TrackedRun`.

Nothing is exported that ilgate has not verified first:

- a **gate run** (``reports/run-…``) goes through :func:`ilgate.report.verify.check_decision`,
  the verification `gate check` makes (every digest and referenced file, the verdict re-derived,
  the ledger, and with ``trusted_keys`` the signatures); any problem refuses it, a reject is
  exported as a reject. Its checkpoint manifest is read with its own digest checked.
- a **ladder run** (``reports/ladder-…``): ``ladder.json``'s digest and id, and every seed's gate
  run (and matched run) as above, each naming the checkpoint and decision ``ladder.json`` records
  for it; a seed's promotion need not be in the ledger (the ladder records only the rung it
  approves; the others are checked as unrecorded decisions, their ``ilgate.ledger_seq`` none).

What goes where (the README's "Runs where teams look"): params are the run's inputs (release,
processor, checkpoint ids, the gate file's path and sha256, run options, the checkpoint's policy
and train configs); metrics every gate metric as ``<gate>.<metric>`` (the baseline's as
``baseline.<gate>.<metric>``), training curves as ``train/<loss>`` and ``val/<loss>`` per step;
tags ``ilgate.*`` (verdict, first approval, signing key id, ledger sequence, each gate's status);
artifacts report.html, report.json and decision.json. A ladder is a parent run (its settings,
each rung's metrics over seeds, its verdict; ladder.json) with one child per rung x
seed and one per matched run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from ilgate.decision import Decision
from ilgate.errors import IlgateError, IntegrityError, NotFoundError
from ilgate.fsio import read_json
from ilgate.hashing import digest_without, short_id
from ilgate.ladder import Rung
from ilgate.policies.checkpoint import CheckpointManifest, read_manifest
from ilgate.report.digest import UNHASHED
from ilgate.report.provenance import resolve
from ilgate.report.verify import CheckOptions, CheckResult, check_decision
from ilgate.tracking.record import (
    Kind,
    TrackedArtifact,
    TrackedRun,
    artifact,
    flatten,
    metric_value,
    param_value,
    rekey,
    tag_value,
)
from ilgate.workspace import ID_PATTERN, Workspace

KINDS = {"run": "gate run", "ladder": "ladder run"}


def resolve_report(ws: Workspace, ident: str) -> Path:
    """``reports/<id>`` for a gate-run id (run-…) or ladder id (ladder-…), or an unambiguous prefix."""
    if not isinstance(ident, str) or not ID_PATTERN.fullmatch(ident):
        raise NotFoundError(f"{str(ident)[:100]!r} is not a gate-run or ladder id (run-1f2e… or "
                            "ladder-1f2e…: letters, digits, '-' and '_' only)")
    hits = sorted({p for prefix in ("", "run-", "ladder-") for p in ws.reports.glob(f"{prefix}{ident}*")
                   if p.is_dir() and p.name.partition("-")[0] in KINDS})
    if not hits:
        raise NotFoundError(f"no gate run or ladder run {ident!r} in {ws.reports} (`gate run` writes "
                            "run-…, `ladder run` ladder-…)")
    if len(hits) > 1:
        raise NotFoundError(f"{ident!r} is ambiguous: " + ", ".join(h.name for h in hits))
    return hits[0]


def tracked_run(ws: Workspace, ident: str, options: CheckOptions | None = None) -> TrackedRun:
    """The verified gate run or ladder run ``ident`` (id or prefix) as a tracked run."""
    options = options or CheckOptions()
    folder = resolve_report(ws, ident)
    if folder.name.startswith("ladder-"):
        return ladder_run(ws, folder, options)
    return gate_run(ws, folder / "decision.json", options)


# ---- a gate run -----------------------------------------------------------------------------
def _verified(path: Path, options: CheckOptions) -> CheckResult:
    if not path.is_file():
        raise NotFoundError(f"{path} is missing: not a finished gate run")
    result = check_decision(path, options)
    if result.problems or result.parsed is None or result.report is None:
        raise IntegrityError(f"{path.parent.name} does not verify, so it is not exported: "
                             + "; ".join(result.problems or ["unreadable"]))
    return result


def _checkpoint_params(m: CheckpointManifest) -> dict[str, Any]:
    return {"checkpoint.seed": m.seed, "checkpoint.steps": m.steps, "checkpoint.family": m.family,
            "checkpoint.device": m.device, "n_obs_steps": m.n_obs_steps, "chunk_size": m.chunk_size,
            "n_action_steps": m.n_action_steps, "aggregation": m.aggregation,
            **flatten("policy", m.policy_config), **flatten("train", m.train_config)}


def _curves(m: CheckpointManifest) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for split, curve in (("train", m.curves.train), ("val", m.curves.val)):
        for name, values in curve.values.items():
            points = [(int(s), v) for s, raw in zip(curve.step, values, strict=False)
                      if (v := metric_value(raw)) is not None]
            if points:
                out[f"{split}/{name}"] = points
    return out


def _gate_metrics(report: Mapping[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for g in report["gates"]:
        for prefix, values in (("", g.get("metrics")), ("baseline.", g.get("baseline_metrics"))):
            for name, raw in (values or {}).items():
                if (v := metric_value(raw)) is not None:
                    out[f"{prefix}{g['gate']}.{name}"] = v
    return out


def _signature_tags(result: CheckResult, d: Decision) -> dict[str, str]:
    sig = result.entry.signature if result.entry is not None else d.signature
    if sig is None:
        return {"ilgate.signing_key_id": "unsigned", "ilgate.signature": "unsigned"}
    state = "verified" if result.signed_by else "not verified (exported without --trusted-keys)"
    return {"ilgate.signing_key_id": sig.key_id, "ilgate.signature": state}


def gate_run(ws: Workspace, decision_path: Path, options: CheckOptions, *, key: str | None = None,
             kind: Kind = "gate_run", name: str | None = None, extra_tags: Mapping[str, str] | None = None,
             group: str | None = None) -> TrackedRun:
    result = _verified(decision_path, options)
    d, report = result.parsed, result.report
    assert d is not None and report is not None  # _verified refuses anything else
    candidate = read_manifest(ws, d.checkpoint_id)
    code = d.inputs.get("code") or {}
    params: dict[str, Any] = {
        "release_id": d.release_id, "processor_id": d.processor_id, "checkpoint_id": d.checkpoint_id,
        "baseline_id": d.baseline_id, "stage": d.stage, "task": d.task, "ladder": d.ladder,
        "gate_file.path": d.inputs["gate_file"]["path"], "gate_file.sha256": d.gate_file_digest,
        "evaluator_version": d.inputs.get("evaluator_version"), "code.commit": code.get("commit"),
        "code.source_digest": code.get("source_digest"), **flatten("run_options", d.run_options or {}),
        **_checkpoint_params(candidate)}
    tags = {
        "ilgate.id": key or d.run_id, "ilgate.kind": kind, "ilgate.run_id": d.run_id,
        "ilgate.verdict": d.decision, "ilgate.summary": result.summary(),
        "ilgate.first_approval": str(d.first_approval).lower(), **_signature_tags(result, d),
        "ilgate.ledger_seq": str(result.entry.seq) if result.entry is not None else "none",
        "ilgate.decision_digest": d.digest, "ilgate.report_digest": d.report.digest,
        "ilgate.rollback_target": d.rollback_target.checkpoint_id if d.rollback_target else "none",
        "ilgate.blocking": "; ".join(d.blocking) or "none",
        **{f"ilgate.gate.{g.gate}": str(g.status) for g in d.gates}, **(extra_tags or {})}
    files = [("report.html", d.rendered["report.html"].path), ("report.json", d.report.path)]
    artifacts = [artifact(n, resolve(ws.root, p)) for n, p in files]
    artifacts.append(artifact("decision.json", decision_path))
    written = (report.get(UNHASHED) or {}).get("written_at")
    return TrackedRun(
        key=key or d.run_id, kind=kind, name=name or d.run_id,
        started_at=written if isinstance(written, str) else None,
        params={k: param_value(v) for k, v in rekey(params).items()}, metrics=rekey(_gate_metrics(report)),
        curves=rekey(_curves(candidate)), tags={k: tag_value(v) for k, v in rekey(tags).items()},
        labels=[d.decision, kind, d.stage] + (["first-approval"] if d.first_approval else []),
        artifacts=artifacts, group=group)


# ---- a ladder run ---------------------------------------------------------------------------
def _read_ladder(folder: Path) -> dict[str, Any]:
    path = folder / "ladder.json"
    raw = read_json(path, error=IntegrityError)
    # the measured timing table sits in the unhashed part (wall clock, outside the ladder's digest)
    hashed = digest_without(raw, "ladder_id", "digest", UNHASHED) if isinstance(raw, dict) else None
    if not isinstance(raw, dict) or hashed != raw.get("digest") \
            or short_id("ladder", str(raw.get("digest"))) != raw.get("ladder_id") \
            or raw["ladder_id"] != folder.name:
        raise IntegrityError(f"{path} was altered (its digest or id no longer matches its content), so it is "
                             "not exported")
    return raw


def _rungs(raw: Mapping[str, Any]) -> list[Rung]:
    try:
        return [Rung.model_validate(r) for r in raw["rungs"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise IntegrityError(f"ladder {raw['ladder_id']}: ladder.json holds rungs ilgate does not read "
                             f"({' '.join(str(exc).split())[:200]})") from None


def _run_folder(ws: Workspace, run_id: str, ladder_id: str) -> Path:
    if not ID_PATTERN.fullmatch(run_id) or not run_id.startswith("run-"):
        raise IntegrityError(f"ladder {ladder_id} names {run_id[:100]!r} as a gate run")
    return ws.reports / run_id


def _matched_path(ws: Workspace, stored: str, ladder_id: str) -> Path:
    path = resolve(ws.root, stored)
    if path.name != "decision.json" or path.parent.parent != ws.reports:
        raise IntegrityError(f"ladder {ladder_id} names {stored[:200]!r} as a matched decision")
    return _run_folder(ws, path.parent.name, ladder_id) / "decision.json"


def _children(ws: Workspace, ladder_id: str, rung: Rung, options: CheckOptions) -> list[TrackedRun]:
    if rung.seed_runs is None:
        raise IlgateError(f"ladder {ladder_id} was written before ilgate recorded each seed's gate run in "
                          "ladder.json: run the ladder again (finished trainings and gate runs are reused) "
                          "and export the new ladder id")
    if len(rung.seed_runs) != len(rung.checkpoints):
        raise IntegrityError(f"ladder {ladder_id}: rung {rung.stage} lists {len(rung.checkpoints)} "
                             f"checkpoints and {len(rung.seed_runs)} gate runs")
    out = []
    base = {"ilgate.ladder_id": ladder_id, "ilgate.rung": rung.stage}
    # A seed's own gate run is not in the ledger unless the ladder approved it (gated with record=False).
    options = replace(options, require_recorded=False)
    for seed, (run_id, ckpt) in enumerate(zip(rung.seed_runs, rung.checkpoints, strict=True)):
        tags = {**base, "ilgate.seed": str(seed),
                "ilgate.representative": str(ckpt == rung.representative).lower()}
        child = gate_run(ws, _run_folder(ws, run_id, ladder_id) / "decision.json", options,
                         key=f"{ladder_id}/{rung.stage}/seed{seed}", kind="ladder_seed",
                         name=f"{rung.stage} seed {seed}", extra_tags=tags, group=ladder_id)
        _same(child, ladder_id, ckpt, rung.seed_decisions[seed] if seed < len(rung.seed_decisions) else None)
        out.append(child)
    if rung.matched_decision:
        child = gate_run(ws, _matched_path(ws, rung.matched_decision, ladder_id), options,
                         key=f"{ladder_id}/{rung.stage}/matched", kind="ladder_matched",
                         name=f"{rung.stage} matched", extra_tags={**base, "ilgate.representative": "true"},
                         group=ladder_id)
        _same(child, ladder_id, rung.representative, None)
        out.append(child)
    return out


def _same(child: TrackedRun, ladder_id: str, checkpoint_id: str, decision: str | None) -> None:
    """The gate run a ladder names must be the one it judged: its checkpoint and decision."""
    got = (child.params["checkpoint_id"], child.tags["ilgate.verdict"])
    if got[0] != checkpoint_id or (decision is not None and got[1] != decision):
        raise IntegrityError(f"ladder {ladder_id} records {checkpoint_id} ({decision or 'matched'}) for "
                             f"{child.key}, its gate run {child.tags['ilgate.run_id']} judged {got[0]} "
                             f"({got[1]})")


APPROVAL_TAGS = ("ilgate.first_approval", "ilgate.signing_key_id", "ilgate.signature", "ilgate.ledger_seq",
                 "ilgate.run_id")


def ladder_run(ws: Workspace, folder: Path, options: CheckOptions | None = None) -> TrackedRun:
    options = options or CheckOptions()
    raw = _read_ladder(folder)
    ladder_id = raw["ladder_id"]
    rungs = _rungs(raw)
    children = {r.stage: _children(ws, ladder_id, r, options) for r in rungs}
    params: dict[str, Any] = {
        "release_id": raw.get("release_id"), "processor_id": raw.get("processor_id"),
        "stages": raw.get("stages"), "seeds": raw.get("seeds"), "episodes": raw.get("episodes"),
        "primary_metric": raw.get("primary_metric"), **flatten("train", raw.get("train") or {})}
    if "dagger_episodes" in raw:
        params["dagger_episodes"] = raw["dagger_episodes"]
    metrics: dict[str, float] = {}
    tags = {"ilgate.id": ladder_id, "ilgate.kind": "ladder", "ilgate.ladder_id": ladder_id,
            "ilgate.verdict": "promote" if raw.get("approved_stage") else "reject",
            "ilgate.verdict_line": str(raw.get("verdict")),
            "ilgate.approved_stage": str(raw.get("approved_stage") or "none"),
            "ilgate.approved_checkpoint": str(raw.get("approved_checkpoint") or "none")}
    for rung in rungs:
        rep = read_manifest(ws, rung.representative)
        params[f"rung.{rung.stage}.checkpoints"] = rung.checkpoints
        params[f"rung.{rung.stage}.representative"] = rung.representative
        params.update(flatten(f"rung.{rung.stage}.policy", rep.policy_config))
        for metric, stats in rung.metrics.items():
            for stat, raw_value in stats.items():
                if (v := metric_value(raw_value)) is not None:
                    metrics[f"{rung.stage}/{metric}.{stat}"] = v
        for field, raw_value in (rung.gain.model_dump() if rung.gain else {}).items():
            if (v := metric_value(raw_value)) is not None:
                metrics[f"{rung.stage}/gain.{field}"] = v
        tags[f"ilgate.rung.{rung.stage}"] = "promoted" if rung.promoted else "held"
        tags[f"ilgate.rung.{rung.stage}.reason"] = rung.reason
        if rung.promoted and rung.stage == raw.get("approved_stage"):
            kids = children[rung.stage]
            approving = kids[-1] if rung.matched_decision else next(
                c for c in kids if c.tags["ilgate.representative"] == "true")
            tags.update({k: approving.tags[k] for k in APPROVAL_TAGS})
    if not raw.get("approved_stage"):
        tags.update({"ilgate.first_approval": "false", "ilgate.ledger_seq": "none"})
    return TrackedRun(
        key=ladder_id, kind="ladder", name=ladder_id, started_at=None,
        params={k: param_value(v) for k, v in rekey(params).items()}, metrics=rekey(metrics), curves={},
        tags={k: tag_value(v) for k, v in rekey(tags).items()},
        labels=[tags["ilgate.verdict"], "ladder"],
        # ladder.md and ladder.png are left out: nothing records their digests, and ladder.md does not
        # render again byte for byte from ladder.json (its [train] table prints in the run's key order).
        artifacts=[artifact("ladder.json", folder / "ladder.json")],
        children=[c for r in rungs for c in children[r.stage]], group=ladder_id)


__all__ = ["TrackedArtifact", "TrackedRun", "gate_run", "ladder_run", "resolve_report", "tracked_run"]
