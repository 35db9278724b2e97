"""Options and output helpers shared by every command."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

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
