"""CLI commands over releases and processors: init, freeze-dataset, verify, show, freeze-processor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.errors import IntegrityError, UsageError
from ilgate.processor import freeze_processor, read_config, verify_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset, load_release, verify_release
from ilgate.release.show import lineage, render, summary
from ilgate.release.splits import SplitRequest
from ilgate.workspace import init_workspace


def _held(option: str, items: list[str] | None) -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            raise UsageError(f"{option} expects KEY=VALUE, got {item!r}")
        out.setdefault(key.strip(), []).append(value.strip())
    return {k: tuple(v) for k, v in out.items()}


def init(store: StoreOpt = None, as_json: JsonOpt = False,
         no_sim: Annotated[bool, typer.Option(
             "--no-sim", help="Write the gate file for a robot with no simulator (logged-plant delay_drop, "
                              "shadow on logged data) as gates/ladder.toml.")] = False) -> None:
    """Make a workspace in the current folder: manifests/, gates/, reports/ and the store."""
    ws = init_workspace(Path.cwd(), store, no_sim=no_sim)
    kind = "no-simulator" if no_sim else "default"
    emit(as_json, {"workspace": str(ws.root), "store": str(ws.store), "gate_file": str(ws.gate_file),
                   "gate_file_kind": kind},
         f"workspace {ws.root} (store {ws.store}; {kind} gate file {ws.gate_file})")


def freeze(
    directory: Annotated[Path, typer.Argument(help="LeRobotDataset root (v3).", show_default=False)],
    split_by: Annotated[
        list[str] | None,
        typer.Option(
            "--split-by", help="Group keys kept independent across splits (comma-separated, repeatable)."
        ),
    ] = None,
    val: Annotated[
        list[str] | None, typer.Option(metavar="KEY=VALUE", help="Held-out value for val (repeatable).")
    ] = None,
    test: Annotated[
        list[str] | None, typer.Option(metavar="KEY=VALUE", help="Held-out value for test (repeatable).")
    ] = None,
    splits: Annotated[Path | None, typer.Option(help="Episode -> split (JSON or CSV).")] = None,
    groups: Annotated[Path | None, typer.Option(help="Episode index -> group keys (JSON or CSV).")] = None,
    parent: Annotated[str | None, typer.Option(help="Release this one derives from.")] = None,
    action_key: Annotated[
        str | None, typer.Option(help="Training target column (default: task card / 'action').")
    ] = None,
    state_key: Annotated[str | None, typer.Option(help="Proprioception column.")] = None,
    env_state_key: Annotated[str | None, typer.Option(help="Object-state column.")] = None,
    robot_card: Annotated[Path | None, typer.Option(
        "--robot-card", help="TOML: what the actions mean (action_kind, units, grippers, optional names, "
                             "limits, fps); hashed into the release.")] = None,
    follow_symlinks: Annotated[
        bool,
        typer.Option(
            "--follow-symlinks",
            help="Read files that resolve outside the dataset folder (e.g. a Hugging Face "
            "cache, whose snapshot files link into a blob folder).",
        ),
    ] = False,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Freeze a dataset into a content-hashed release; prints the release id."""
    keys = tuple(k.strip() for item in split_by or [] for k in item.split(",") if k.strip())
    request = SplitRequest(
        split_by=keys, val=_held("--val", val), test=_held("--test", test), splits_file=splits
    )
    options = FreezeOptions(split=request, groups_file=groups, parent=parent, action_key=action_key,
                            state_key=state_key, env_state_key=env_state_key, follow_symlinks=follow_symlinks,
                            robot_card=robot_card)
    manifest = freeze_dataset(workspace(store), directory, options)
    emit(as_json, {"release_id": manifest.release_id, "rule": manifest.splits.rule,
                   "episodes": {s: len(e) for s, e in manifest.splits.episodes.items()},
                   "excluded": len(manifest.splits.excluded)}, manifest.release_id)


def verify(
    ident: Annotated[
        str, typer.Argument(metavar="ID", help="A release (rel-…) or processor (proc-…) id or prefix.")
    ],
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Re-hash a release (or recompute a processor's golden batch); exit 1 on any difference."""
    ws = workspace(store)
    if ident.startswith("proc"):
        kind, resolved = "processor", ws.resolve_manifest("processors", ident).stem
        problems = verify_processor(ws, resolved)
    else:
        kind, resolved = "release", load_release(ws, ident)[0].release_id
        problems = verify_release(ws, resolved)
    if as_json:
        emit(True, {"id": resolved, "kind": kind, "ok": not problems, "problems": problems})
    elif problems:
        for line in problems:
            typer.echo(line)
    if problems:
        raise IntegrityError(f"{kind} {resolved} failed verification ({len(problems)} problem(s)): "
                             + "; ".join(problems[:3]) + (" …" if len(problems) > 3 else ""))
    if not as_json:
        typer.echo(f"ok: {kind} {resolved} is intact")


def show(
    release: Annotated[str, typer.Argument(help="Release id or prefix.")],
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """A readable summary of a release: episodes per split and group, success, statistics."""
    ws = workspace(store)
    manifest, _ = load_release(ws, release)
    chain = lineage(ws, manifest)
    if as_json:
        emit(True, summary(manifest, chain))
    else:
        Console(soft_wrap=False, width=120).print(render(manifest, chain))


def freeze_proc(
    release: Annotated[str, typer.Option("--release", help="Release id or prefix.", show_default=False)],
    config: Annotated[Path | None, typer.Option(help="Processor config (TOML or JSON).")] = None,
    store: StoreOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Freeze the processor (keys, normalisation, train-only stats, golden batch); prints its id."""
    proc = freeze_processor(workspace(store), release, read_config(config))
    emit(as_json, {"processor_id": proc.processor_id, "release_id": proc.release_id}, proc.processor_id)


def register(app: typer.Typer) -> None:
    app.command("init")(init)
    app.command("freeze-dataset")(freeze)
    app.command("verify")(verify)
    app.command("show")(show)
    app.command("freeze-processor")(freeze_proc)
