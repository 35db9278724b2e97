"""``ilgate export mlflow`` and ``export wandb``: a verified gate run or ladder run where teams look
(ilgate.tracking). Apart from `export train-split`, so that neither loads the other's code."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, StoreOpt, emit, workspace
from ilgate.report.verify import CheckOptions
from ilgate.signing import load_trusted_keys
from ilgate.tracking.mlflow_store import DEFAULT_EXPERIMENT, URI_ENV, export_mlflow, probe, resolve_store
from ilgate.tracking.sources import tracked_run
from ilgate.tracking.wandb_run import DEFAULT_PROJECT, export_wandb

RunArg = Annotated[str, typer.Argument(metavar="RUN|LADDER", show_default=False,
                                       help="A gate-run id (run-…) or ladder id (ladder-…), or a prefix.")]
TrustedKeysOpt = Annotated[Path | None, typer.Option(
    "--trusted-keys",
    help="Also require every decision signed by one of these public keys (as `gate check` does).")]


def _options(trusted_keys: Path | None) -> CheckOptions:
    return CheckOptions(trusted_keys=load_trusted_keys(trusted_keys) if trusted_keys else None)


def _children(n: int) -> str:
    return f" and {n} child run{'s' if n != 1 else ''}" if n else ""


def mlflow_cmd(
    run: RunArg,
    tracking_uri: Annotated[str | None, typer.Option(
        "--tracking-uri", metavar="URI", show_default=False,
        help=f"MLflow tracking store (default: ${URI_ENV}, else the workspace's "
             "sqlite:///<store>/mlflow/mlflow.db).")] = None,
    experiment: Annotated[str, typer.Option(
        "--experiment", metavar="NAME", help="MLflow experiment (made when missing).")] = DEFAULT_EXPERIMENT,
    trusted_keys: TrustedKeysOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Log a verified gate run or ladder run as MLflow runs (params, metrics, tags, report
    files); a second export of the same run writes nothing."""
    ws = workspace(store)
    target = resolve_store(ws, tracking_uri)
    probe(target.uri)  # an unreachable server is one line now, not after verifying the run
    tracked = tracked_run(ws, run, _options(trusted_keys))
    out = export_mlflow(tracked, target, experiment)
    payload = {"ilgate_id": tracked.key, "status": out.status, "tracking_uri": out.uri,
               "experiment": out.experiment, "experiment_id": out.experiment_id, "mlflow_run_id": out.run_id,
               "runs": out.run_ids, "content_digest": tracked.digest}
    where = f"MLflow experiment {out.experiment!r} at {out.uri}"
    if out.status == "unchanged":
        text = f"{tracked.key}: already exported to {where} as run {out.run_id}, unchanged: nothing written"
    else:
        again = " (replacing an unfinished or different earlier export)" if out.status == "replaced" else ""
        text = (f"{tracked.key}: exported to {where}: run {out.run_id}{_children(len(tracked.children))}, "
                f"{sum(len(r.params) for r in tracked.runs())} params, "
                f"{sum(len(r.metrics) + len(r.curves) for r in tracked.runs())} metrics, "
                f"{sum(len(r.artifacts) for r in tracked.runs())} artifacts{again}")
    if target.default:
        text += f"\nsee it: mlflow ui --backend-store-uri {out.uri}"
    emit(as_json, payload, text)


def wandb_cmd(
    run: RunArg,
    folder: Annotated[Path | None, typer.Option(
        "--dir", show_default=False,
        help="Where W&B writes its wandb/offline-run-… folders (default: the workspace's store).")] = None,
    project: Annotated[str, typer.Option("--project", metavar="NAME", help="W&B project.")] = DEFAULT_PROJECT,
    trusted_keys: TrustedKeysOpt = None,
    as_json: JsonOpt = False,
    store: StoreOpt = None,
) -> None:
    """Write a verified gate run or ladder run as offline W&B runs (`wandb sync` uploads
    them); a second export of the same run writes nothing."""
    ws = workspace(store)
    tracked = tracked_run(ws, run, _options(trusted_keys))
    out = export_wandb(tracked, (folder or ws.store).resolve(), project)
    payload = {"ilgate_id": tracked.key, "status": out.status, "project": project,
               "folders": {k: str(v) for k, v in out.folders.items()}, "unchanged": out.unchanged,
               "content_digest": tracked.digest}
    first = out.folders[tracked.key]
    if out.status == "unchanged":
        text = f"{tracked.key}: already exported to {first}, unchanged: nothing written"
    else:
        new = [str(f) for k, f in out.folders.items() if k not in out.unchanged]
        text = (f"{tracked.key}: offline W&B run {first}{_children(len(tracked.children))} "
                f"(project {project!r}{'; some were already exported' if out.unchanged else ''})\n"
                f"upload: wandb sync {' '.join(new)}")
    emit(as_json, payload, text)


def register(app: typer.Typer) -> None:
    app.command("mlflow")(mlflow_cmd)
    app.command("wandb")(wandb_cmd)
