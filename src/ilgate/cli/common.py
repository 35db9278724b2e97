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

from ilgate.gates.base import no_progress
from ilgate.hashing import canonical
from ilgate.workspace import STORE_ENV, Workspace, find_workspace

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object instead of text.")]
StoreOpt = Annotated[
    Path | None,
    typer.Option("--store", envvar=STORE_ENV, help="Content-addressed store (default: <workspace>/.ilgate)."),
]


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
