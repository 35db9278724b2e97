"""`ilgate adopt`: a lerobot-train checkpoint folder becomes a checkpoint id ilgate can gate."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.errors import UsageError
from ilgate.policies.adopt import adopt, provenance_problems
from ilgate.policies.checkpoint import CheckpointManifest

STAGE_NAME = re.compile(r"[a-z][a-z0-9_]{0,39}")


def adopt_cmd(
    path: Annotated[Path, typer.Argument(help="The pretrained_model folder lerobot-train wrote.",
                                         show_default=False)],
    release: Annotated[str, typer.Option("--release", help="Release id (or prefix) it is judged on.")],
    processor: Annotated[str, typer.Option("--processor",
                                           help="Processor id (or prefix) it is judged with.")],
    stage: Annotated[str | None, typer.Option(
        "--stage", help="What the rung is called in reports and ladders (default lerobot_<type>).")] = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Adopt a lerobot-train checkpoint folder unmodified: copy and hash it, record where it came from,
    and report whose statistics it normalises with and which episodes it saw."""
    if stage is not None and not STAGE_NAME.fullmatch(stage):
        raise UsageError(f"--stage must be a lowercase name ([a-z][a-z0-9_]*, at most 40), got {stage!r}")
    ws = workspace(store)
    manifest = adopt(ws, path, release, processor, stage)
    assert manifest.origin is not None
    problems = provenance_problems(manifest.checkpoint_id, manifest.release_id, manifest.origin.normalisation,
                                   manifest.origin.episodes_seen)
    doc = {"checkpoint_id": manifest.checkpoint_id, "stage": manifest.stage,
           "release_id": manifest.release_id, "processor_id": manifest.processor_id,
           "path": str(ws.checkpoint_dir(manifest.checkpoint_id)),
           "origin": manifest.origin.model_dump(mode="json"), "integrity_problems": problems}
    emit(as_json, doc, report(manifest, problems))


def report(m: CheckpointManifest, problems: list[str]) -> str:
    """The adopt report a reviewer reads before any gate runs."""
    o = m.origin
    assert o is not None
    seen = o.episodes_seen
    split = ", ".join(f"{n} {k}" for k, n in sorted((seen.by_split or {}).items()))
    lines = [m.checkpoint_id,
             f"  {o.policy_type} from {o.trainer}: {o.steps if o.steps is not None else '?'} steps, seed "
             f"{o.seed if o.seed is not None else '?'}, dataset {o.dataset_root or o.dataset_repo_id or '?'}",
             f"  judged on release {m.release_id} with processor {m.processor_id}; stage {m.stage}; "
             f"K={m.chunk_size} H_e={m.n_action_steps} H_o={m.n_obs_steps}",
             f"  episodes seen: {f'{len(seen.episodes or [])} ({split})' if seen.known else 'unknown'}"
             f" — {seen.how}"]
    for f in o.normalisation:
        where = {"train_split": "the train split's statistics", "all_episodes":
                 "the release's ALL-EPISODE statistics (test split included)",
                 "other": "statistics of unknown origin" + (
                     f" (max difference {f.max_difference:.3g} from the train split's)"
                     if f.max_difference is not None else ""),
                 "none": "not normalised"}[f.statistics]
        lines.append(f"  {f.feature}: {f.mode} with {where}" if f.statistics != "none"
                     else f"  {f.feature}: {where}")
    lines += [f"  the offline gate will refuse it: {p}" for p in problems] or [
        "  provenance: no test-split statistics or episodes found"]
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    app.command("adopt")(adopt_cmd)
