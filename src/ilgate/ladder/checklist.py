"""Seed 004 §6's two ladder-wide checklist rows, evaluated across the ladder run with evidence.

A single gate run sees one checkpoint and so can only say "not applicable" to "the team
reproduces plain-BC failure and names the failure chunking should fix" and "ACT's gain is
separated from encoder, data, chunk-length and aggregation changes". The ladder run has every
rung: it reads them off the rungs' manifests (the rung's facts, never its name), their paired
episodes, the mode-averaging measurement and the aggregation ablation.

Status as in a gate report: ``evidence`` (the row is shown), ``open`` (something it needs is
missing or differs, said which), ``not applicable`` (the ladder has no such rung).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field

from ilgate.gates.rung import is_plain_bc, uses_vae
from ilgate.ladder.ablation import Ablation
from ilgate.ladder.gain import Gain, PairedRow, describe
from ilgate.ladder.modes import ModeAveraging
from ilgate.report.checklist import CHECKLIST
from ilgate.verdicts import Frozen

TEXT = {i.id: i.text for i in CHECKLIST}
# Policy-config fields that are the cVAE (what ACT adds), the chunk length or aggregation; every
# other field is the encoder/decoder both rungs must share.
VAE_FIELDS = ("use_vae", "latent_dim", "kl_weight", "n_vae_encoder_layers")
CHUNK_FIELDS = ("chunk_size", "n_action_steps")
AGGREGATION_FIELDS = ("temporal_ensemble_coeff",)


class ChecklistRow(Frozen):
    id: str
    text: str
    status: Literal["evidence", "open", "not applicable"]
    evidence: list[str] = Field(description="one line per fact, in order")


@dataclass(frozen=True)
class RungFacts:
    """What the rows read of one rung: its representative's manifest and every seed's episodes."""

    stage: str
    manifest: Any  # CheckpointManifest (read for n_obs_steps, chunk_size, n_action_steps, policy_config, ...)
    outcomes: list[list[bool]]  # [training seed][episode]
    bins: list[str]  # the episodes' initial-state bins (the same seeds for every training seed)
    success: tuple[float | None, float | None, float | None]  # mean, t-interval over training seeds
    own_gates: bool  # the representative passed every gate on its own
    missed: str  # the first bound its own gates failed ("" when they passed)


def _gain(pairs: Sequence[PairedRow], stage: str, over: str) -> Gain | None:
    return next((p.gain for p in pairs if p.stage == stage and p.over == over), None)


def _success(r: RungFacts) -> str:
    mean, lo, hi = r.success
    if mean is None:
        return "no simulation outcomes"
    seeds = sum(1 for o in r.outcomes if o)
    return (
        f"{mean:.2f}"
        + (f" [{lo:.2f}, {hi:.2f}] (Student t)" if lo is not None else "")
        + f" over {seeds} seed(s)"
    )


def _failures_by_bin(r: RungFacts) -> dict[str, int]:
    out: dict[str, int] = {}
    for seed in r.outcomes:
        for b, ok in zip(r.bins, seed, strict=True):
            if not ok:
                out[b] = out.get(b, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def _modes_line(modes: ModeAveraging | None, why: str) -> tuple[str, dict[str, float]]:
    if modes is None or not modes.rungs:
        return f"mode averaging not measured: {modes.note if modes else why}", {}
    rates = {m.stage: m.between for m in modes.rungs}
    body = ", ".join(f"{m.stage} {m.between:.0%} (at an operator {m.at_operator:.0%})" for m in modes.rungs)
    return (f"mode averaging at {modes.pairs} held-out states matched to two of the operators "
            f"{', '.join(modes.operators)} (both within {modes.state_tolerance:.2f} sd, actions "
            f"{modes.action_spread:g}+ apart): the action falls between the two operators' for {body}", rates)


def bc_failure(rungs: Sequence[RungFacts], pairs: Sequence[PairedRow], modes: ModeAveraging | None,
               modes_why: str = "") -> ChecklistRow:
    row = dict(id="bc_failure", text=TEXT["bc_failure"])
    bc = next((r for r in rungs if is_plain_bc(r.manifest)), None)
    if bc is None:
        return ChecklistRow(**row, status="not applicable",
                            evidence=["no plain-BC rung (H_o = K = 1, no VAE) in this ladder run"])
    chunked = next((r for r in rungs if r.manifest.chunk_size > 1 and not uses_vae(r.manifest)), None)
    n = sum(len(o) for o in bc.outcomes)
    failed = sum(not x for o in bc.outcomes for x in o)
    lines = [f"{bc.stage} (plain BC) success {_success(bc)}; its own gates "
             + ("passed" if bc.own_gates else f"rejected it ({bc.missed})")]
    if n:
        bins = _failures_by_bin(bc)
        lines.append(
            f"{failed}/{n} held-out rollouts failed"
            + (f", by initial-state bin: {', '.join(f'{b} {k}' for b, k in bins.items())}" if bins else "")
        )
    modes_text, rates = _modes_line(modes, modes_why)
    lines.append(modes_text)
    gain = _gain(pairs, chunked.stage, bc.stage) if chunked else None
    if chunked:
        lines.append(
            f"{chunked.stage} (K = {chunked.manifest.chunk_size}, H_e = {chunked.manifest.n_action_steps}) "
            f"- {bc.stage} paired success: {describe(gain)}"
        )
    named = []
    if bc.stage in rates and chunked and chunked.stage in rates and rates[bc.stage] > rates[chunked.stage]:
        named.append(f"averaging between operators' modes ({bc.stage} {rates[bc.stage]:.0%} between, "
                     f"{chunked.stage} {rates[chunked.stage]:.0%})")
    if n and failed:
        worst = list(_failures_by_bin(bc))[:2]
        named.append(f"failures concentrated in bin(s) {', '.join(worst)}")
    if named:
        lines.append("failure named for chunking to fix: " + "; ".join(named))
    missing = []
    if not n:
        missing.append(f"{bc.stage} has no simulation outcomes (its gate runs stopped before simulation)")
    elif not failed and bc.own_gates:
        missing.append(f"plain BC did not fail here ({n}/{n} succeeded and its gates passed): nothing for "
                       "chunking to fix at this size")
    if chunked is None:
        missing.append("no deterministic chunked rung to compare with")
    elif gain is None:
        missing.append(f"no paired episodes of {chunked.stage} and {bc.stage}")
    if missing:
        return ChecklistRow(**row, status="open", evidence=[*lines, "open: " + "; ".join(missing)])
    return ChecklistRow(**row, status="evidence", evidence=lines)


def _differing(a: dict[str, Any], b: dict[str, Any], skip: Sequence[str]) -> list[str]:
    keys = sorted((set(a) | set(b)) - set(skip))
    return [f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def act_gain_separated(rungs: Sequence[RungFacts], pairs: Sequence[PairedRow], ablation: Ablation | None,
                       ablation_why: str = "") -> ChecklistRow:
    row = dict(id="act_gain_separated", text=TEXT["act_gain_separated"])
    act = next((r for r in rungs if uses_vae(r.manifest)), None)
    if act is None:
        return ChecklistRow(
            **row, status="not applicable", evidence=["no ACT rung (cVAE objective) in this ladder run"]
        )
    chunked = next((r for r in rungs if r.manifest.chunk_size > 1 and not uses_vae(r.manifest)), None)
    if chunked is None:
        return ChecklistRow(**row, status="open", evidence=[
            f"open: no deterministic chunked rung beside {act.stage} to separate its gain from chunking"])
    a, c = act.manifest, chunked.manifest
    lines, open_ = [], []
    data = _differing(
        {
            "release": a.release_id,
            "processor": a.processor_id,
            "steps": a.train_config.get("steps"),
            "batch_size": a.train_config.get("batch_size"),
        },
        {
            "release": c.release_id,
            "processor": c.processor_id,
            "steps": c.train_config.get("steps"),
            "batch_size": c.train_config.get("batch_size"),
        },
        (),
    )
    lines.append("data: " + ("the same release, processor, step budget and batch size" if not data
                             else "differs: " + "; ".join(data)))
    encoder = _differing(a.policy_config, c.policy_config, (*VAE_FIELDS, *CHUNK_FIELDS, *AGGREGATION_FIELDS))
    lines.append("encoder: " + ("the same network fields (only the cVAE fields differ)" if not encoder
                                else "differs: " + "; ".join(encoder)))
    chunk = [
        f"{k} {getattr(a, k)} vs {getattr(c, k)}" for k in CHUNK_FIELDS if getattr(a, k) != getattr(c, k)
    ]
    lines.append("chunk length: " + (f"the same K = {a.chunk_size}, H_e = {a.n_action_steps}" if not chunk
                                     else "differs: " + "; ".join(chunk)))
    same_agg = (a.aggregation, a.aggregation_weight) == (c.aggregation, c.aggregation_weight)
    agg = f"both trained with aggregation {a.aggregation}" if same_agg else (
        f"differs: {a.aggregation} vs {c.aggregation}")
    if ablation is not None:
        agg += (
            f"; ablation of {act.stage} on {ablation.episodes} matched seeds: off "
            f"{ablation.success_off:.2f}, on "
            f"(λ = {ablation.coefficient:g}) {ablation.success_on:.2f}, on - off {ablation.gain:+.2f} "
            f"(one-sided 95 % lower bound {ablation.gain_lower:+.2f}"
            + (
                f", McNemar p {ablation.p_value:.3g} on better / {ablation.p_value_off_better:.3g} off better"
                if ablation.p_value is not None
                else ""
            )
            + ")"
        )
    else:
        agg += f"; aggregation ablation not run: {ablation_why}"
    lines.append("aggregation: " + agg)
    lines.append(f"{act.stage} - {chunked.stage} paired success (the gain left to the cVAE): "
                 f"{describe(_gain(pairs, act.stage, chunked.stage))}")
    for what, diff in (("data", data), ("encoder", encoder), ("chunk length", chunk)):
        if diff:
            open_.append(f"{what} differs between {act.stage} and {chunked.stage}")
    if not same_agg:
        open_.append("aggregation differs as trained")
    if ablation is None:
        open_.append("no aggregation on/off ablation")
    if _gain(pairs, act.stage, chunked.stage) is None:
        open_.append(f"no paired episodes of {act.stage} and {chunked.stage}")
    if open_:
        return ChecklistRow(**row, status="open", evidence=[*lines, "open: " + "; ".join(open_)])
    return ChecklistRow(**row, status="evidence", evidence=lines)
