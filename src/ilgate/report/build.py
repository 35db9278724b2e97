"""``reports/<run_id>/report.json`` and its renderings.

The report's digest covers every key except ``digest`` itself and ``unhashed`` (wall-clock
timings, creation time), so re-running the gates on the same inputs and seeds gives the same
digest. ``report.html`` and ``report.md`` are pure functions of the hashed content (and the
checkpoint manifest's curves), so they too come out byte-identical; the decision records
their sha256.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ilgate.decision import AttemptRecord
from ilgate.fsio import atomic_write_json, atomic_write_text
from ilgate.gate_file import GateFile
from ilgate.hashing import file_sha256
from ilgate.release.manifest import ReleaseManifest
from ilgate.report.checklist import render_checklist
from ilgate.report.digest import UNHASHED, report_digest
from ilgate.report.html import render_html
from ilgate.report.markdown import render_markdown
from ilgate.report.section import GateSection
from ilgate.verdicts import GateResult

if TYPE_CHECKING:  # annotations only: importing it loads torch, which `gate check` never needs
    from ilgate.policies.checkpoint import LoadedPolicy

FORMAT = "ilgate.report/1"
_POLICY_FIELDS = ("checkpoint_id", "stage", "release_id", "processor_id", "n_obs_steps",
                  "chunk_size", "n_action_steps", "seed", "steps")


def policy_summary(policy: LoadedPolicy | None) -> dict[str, Any] | None:
    if policy is None:
        return None
    m = policy.manifest
    return {k: getattr(m, k) for k in _POLICY_FIELDS if getattr(m, k, None) is not None}


def build_report(*, run_id: str, inputs: dict[str, Any], ladder: GateFile, results: list[GateResult],
                 candidate: LoadedPolicy, baseline: LoadedPolicy | None, release: ReleaseManifest,
                 checklist_sources: Mapping[str, tuple[str, ...]], timings: dict[str, Any],
                 attempt: AttemptRecord | None = None) -> dict[str, Any]:
    """``ladder``: the parsed gate file; ``checklist_sources``: item id -> the gates that can
    give its evidence (from the gates' declarations); ``attempt``: a recorded run's attempt
    (hashed, but not among the inputs the run id digests — no
    key for an unrecorded run)."""
    card = release.task_card
    report: dict[str, Any] = {
        "format": FORMAT,
        "run_id": run_id,
        "inputs": inputs,
        "ladder": ladder.model_dump(mode="json"),
        "task": {"task": card.task, "env_name": card.env_name, "controller": card.controller,
                 "fps": card.fps, "action_semantics": card.action_semantics,
                 "action_names": list(card.action_names), "phases": list(card.phases)},
        "candidate": policy_summary(candidate),
        "baseline": policy_summary(baseline),
        "gates": [r.model_dump(mode="json") for r in results],
        "checklist": render_checklist(results, inputs, checklist_sources),
    }
    if attempt is not None:
        report["attempt"] = attempt.model_dump(mode="json")
    report["digest"] = report_digest(report)
    report[UNHASHED] = {"timings": timings,
                        "written_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    return report


def write_report(folder: Path, report: dict[str, Any], *, candidate: LoadedPolicy,
                 sections: Mapping[str, GateSection]) -> dict[str, str]:
    """Write report.json, report.html, report.md; return {file name: sha256} of the renderings.

    ``sections``: gate name -> what that gate declares for its part of the renderings.
    """
    folder = Path(folder)
    atomic_write_json(folder / "report.json", report)
    curves = candidate.manifest.curves  # training curves reach the report through the manifest
    atomic_write_text(folder / "report.html", render_html(report, sections, curves))
    atomic_write_text(folder / "report.md", render_markdown(report, sections))
    return {name: file_sha256(folder / name) for name in ("report.html", "report.md")}
