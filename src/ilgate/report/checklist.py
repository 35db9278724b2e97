"""The seed's promotion checklist (004 §6), each item with its evidence or "not applicable".

Gates contribute evidence through ``GateResult.evidence`` (item id -> one line) and declare
which items they speak to (``Gate.checklist``, main evidence, and ``Gate.supports``,
supporting evidence); the runner turns those declarations into ``sources`` (item id -> the
gates that can provide it, main ones first). An item no gate in this ladder can speak to
reads "not applicable" with the reason, and one whose gates ran without evidence reads
"open". A gate that knows an item does not apply to this candidate says so with evidence
starting "not applicable"; one that knows the evidence is missing starts it with "open".
A new gate fills in its items without any change here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ilgate.verdicts import GateResult, GateStatus


@dataclass(frozen=True)
class Item:
    id: str
    text: str
    every_gate: bool = False  # the run itself is the evidence (artifact hashes), not one gate
    # A claim about the ladder, not one checkpoint: `ilgate ladder run` evaluates it across the
    # rungs (ilgate.ladder.checklist); a gate run adds what it saw of this checkpoint.
    across_ladder: bool = False


CHECKLIST: tuple[Item, ...] = (
    Item("golden_batch", "Dataset/processor golden-batch and round-trip tests pass."),
    Item("artifact_hashes", "Required claim, configuration, checkpoint, and evaluation artifacts have "
         "versions and hashes.", every_gate=True),
    Item("bc_failure", "The team reproduces plain-BC failure and names the failure chunking should fix.",
         across_ladder=True),
    Item("act_gain_separated", "ACT's gain is separated from encoder, data, chunk-length, and "
         "aggregation changes.", across_ladder=True),
    Item("no_expired_chunk", "Delay/drop injection never executes an expired chunk."),
    Item("no_new_safety_classes", "Simulation and shadow runs do not increase new safety-event classes."),
    Item("stop_authority", "Stop authority and abort conditions are approved before a bounded hardware "
         "trial."),
    Item("reported_together", "Unassisted success, intervention, projection, deadline misses, and "
         "recovery are reported together."),
)
ITEM_IDS = tuple(i.id for i in CHECKLIST)
ACROSS_LADDER = ("evaluated across the rungs by `ilgate ladder run`: its ladder.md carries this row with the "
                 "evidence (every rung's paired episodes, mode averaging, the aggregation ablation)")


def _artifact_evidence(inputs: dict[str, Any]) -> str:
    ckpt = inputs["checkpoint"]
    return (f"checkpoint {ckpt['id']} ({len(ckpt['files'])} files hashed), release "
            f"{inputs['release']['id']}, processor {inputs['processor']['id']}, gate file "
            f"sha256 {inputs['gate_file']['sha256'][:12]}, code {str(inputs['code']['commit'])[:12]}"
            f"{' (dirty; source digest recorded)' if inputs['code']['dirty'] else ''}, evaluator "
            f"v{inputs['evaluator_version']}; this report and the decision carry their own digests")


def render_checklist(results: list[GateResult], inputs: dict[str, Any],
                     sources: Mapping[str, tuple[str, ...]]) -> list[dict[str, Any]]:
    """``sources``: item id -> the registered gates that can give evidence for it, in the
    order their evidence is listed."""
    by_gate = {r.gate: r for r in results}
    rows = []
    for item in CHECKLIST:
        if item.every_gate:
            rows.append({"id": item.id, "text": item.text, "status": "evidence",
                         "evidence": [_artifact_evidence(inputs)]})
            continue
        gates = sources.get(item.id, ())
        evidence = [f"{g}: {by_gate[g].evidence[item.id]}" for g in gates
                    if g in by_gate and item.id in by_gate[g].evidence]
        present = [g for g in gates if g in by_gate]
        ran = [g for g in present if by_gate[g].status != GateStatus.SKIPPED]
        if evidence and all(": not applicable" in e for e in evidence):
            status = "not applicable"  # every source gate said so, with its reason
        elif any(": open" in e for e in evidence):
            status = "open"  # a gate says the item still lacks evidence
        elif evidence:
            status = "evidence"
        elif not present:
            status = "not applicable"
            evidence = [f"no gate in this ladder provides it (needs {' or '.join(gates)})" if gates
                        else "no registered gate provides it"]
        elif not ran:
            status = "open"
            evidence = [f"{', '.join(present)} did not run"]
        else:
            status = "not applicable"
            evidence = [f"{', '.join(ran)} ran; the item does not apply to this candidate"]
        if item.across_ladder:
            evidence = [*evidence, ACROSS_LADDER]
        rows.append({"id": item.id, "text": item.text, "status": status, "evidence": evidence})
    return rows
