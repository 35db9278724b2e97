"""Options and output helpers shared by every command."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ilgate.errors import UsageError
from ilgate.hashing import canonical
from ilgate.parallel import Parallel, connect
from ilgate.progress import no_progress
from ilgate.workspace import STORE_ENV, Workspace, find_workspace

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object instead of text.")]
StoreOpt = Annotated[
    Path | None,
    typer.Option("--store", envvar=STORE_ENV, help="Content-addressed store (default: <workspace>/.ilgate)."),
]

WorkersOpt = Annotated[
    int | None,
    typer.Option(
        "--workers",
        help="Rollout worker processes, each with its own simulator (default: every available core). "
        "Results are the same bits on any count.",
    ),
]
ExecutorOpt = Annotated[str, typer.Option(
    "--executor", help="Where rollouts run: local (a process pool on this machine) or ray (Ray tasks).")]
RayAddressOpt = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        envvar="RAY_ADDRESS",
        help="Ray cluster to join with --executor ray (host:port, "
        "ray://host:port or auto; default: a local one for the run).",
    ),
]


def parallel_from(workers: int | None, executor: str = "local", ray_address: str | None = None) -> Parallel:
    """--workers / --executor / --ray-address as one setting (a bad value is a usage error)."""
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    if executor not in ("local", "ray"):
        raise UsageError(f"--executor must be local or ray, got {executor!r}")
    parallel = Parallel.auto(workers, executor, ray_address if executor == "ray" else None)
    connect(parallel)  # a Ray address that does not answer is an error before any work
    return parallel


def workspace(store: Path | None = None) -> Workspace:
    return find_workspace(store=store)


def emit(as_json: bool, payload: dict[str, Any], text: str | None = None) -> None:
    """Print ``payload`` as JSON with --json, else ``text`` (or a key: value listing)."""
    if as_json:
        typer.echo(json.dumps(canonical(payload), sort_keys=True))
    elif text is not None:
        typer.echo(text)
    else:
        for key, value in payload.items():
            typer.echo(f"{key}: {value}")


def warn(message: str) -> None:
    typer.echo(f"Warning: {message}", err=True)


def show_progress() -> bool:
    """Progress bars go to stderr, so they are shown whenever stderr is a terminal (--json too)."""
    return sys.stderr.isatty()


@contextmanager
def _rich_progress(description: str, total: int):
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


def progress_bars():
    """The ``progress(description, total)`` factory the library takes: rich bars on a terminal."""
    return _rich_progress if show_progress() else no_progress
