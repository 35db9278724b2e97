"""The seed's promotion checklist (004 §6), each item with its evidence or "not applicable".

Gates contribute evidence through ``GateResult.evidence`` (item id -> one line); the items
below also name the gates that can provide it, so an item no gate in this ladder can speak
to reads "not applicable" with the reason, and one whose gates ran without evidence reads
"open". A gate that knows an item does not apply to this candidate says so with evidence
starting "not applicable"; one that knows the evidence is missing starts it with "open". Later gates (sequence_replay, delay_drop, shadow, hardware_card) fill in their items
without any change here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ilgate.contracts import GateResult, GateStatus


@dataclass(frozen=True)
class Item:
    id: str
    text: str
    sources: tuple[str, ...]  # gates whose results can carry evidence for it


CHECKLIST: tuple[Item, ...] = (
    Item("golden_batch", "Dataset/processor golden-batch and round-trip tests pass.", ("offline",)),
    Item("artifact_hashes", "Required claim, configuration, checkpoint, and evaluation artifacts have "
         "versions and hashes.", ("*",)),
    Item("bc_failure", "The team reproduces plain-BC failure and names the failure chunking should fix.",
         ("simulation",)),
    Item("act_gain_separated", "ACT's gain is separated from encoder, data, chunk-length, and "
         "aggregation changes.", ("simulation", "offline")),
    Item("no_expired_chunk", "Delay/drop injection never executes an expired chunk.", ("delay_drop",)),
    Item("no_new_safety_classes", "Simulation and shadow runs do not increase new safety-event classes.",
         ("simulation", "shadow")),
    Item("stop_authority", "Stop authority and abort conditions are approved before a bounded hardware "
         "trial.", ("hardware_card",)),
    Item("reported_together", "Unassisted success, intervention, projection, deadline misses, and "
         "recovery are reported together.", ("simulation", "delay_drop", "shadow")),
)
ITEM_IDS = tuple(i.id for i in CHECKLIST)


def _artifact_evidence(inputs: dict[str, Any]) -> str:
    ckpt = inputs["checkpoint"]
    return (f"checkpoint {ckpt['id']} ({len(ckpt['files'])} files hashed), release "
            f"{inputs['release']['id']}, processor {inputs['processor']['id']}, gate file "
            f"sha256 {inputs['gate_file']['sha256'][:12]}, code {str(inputs['code']['commit'])[:12]}"
            f"{' (dirty; source digest recorded)' if inputs['code']['dirty'] else ''}, evaluator "
            f"v{inputs['evaluator_version']}; this report and the decision carry their own digests")


def render_checklist(results: list[GateResult], inputs: dict[str, Any]) -> list[dict[str, Any]]:
    by_gate = {r.gate: r for r in results}
    rows = []
    for item in CHECKLIST:
        if item.sources == ("*",):
            rows.append({"id": item.id, "text": item.text, "status": "evidence",
                         "evidence": [_artifact_evidence(inputs)]})
            continue
        evidence = [f"{g}: {by_gate[g].evidence[item.id]}" for g in item.sources
                    if g in by_gate and item.id in by_gate[g].evidence]
        present = [g for g in item.sources if g in by_gate]
        ran = [g for g in present if by_gate[g].status != GateStatus.SKIPPED]
        if evidence and all(": not applicable" in e for e in evidence):
            status = "not applicable"  # every source gate said so, with its reason
        elif any(": open" in e for e in evidence):
            status = "open"  # a gate says the item still lacks evidence
        elif evidence:
            status = "evidence"
        elif not present:
            status = "not applicable"
            evidence = [f"no gate in this ladder provides it (needs {' or '.join(item.sources)})"]
        elif not ran:
            status = "open"
            evidence = [f"{', '.join(present)} did not run"]
        else:
            status = "not applicable"
            evidence = [f"{', '.join(ran)} ran; the item does not apply to this candidate"]
        rows.append({"id": item.id, "text": item.text, "status": status, "evidence": evidence})
    return rows
