"""`ilgate keys generate`: an Ed25519 key pair for signing decisions (ilgate.signing).

The private key goes outside the workspace and outside the repository (default
``~/.config/ilgate/signing-key.pem``, mode 0600); the public record is printed and, with
``--trusted-keys``, added to the file of public keys a repository commits for ``gate check``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, emit
from ilgate.errors import UsageError, WorkspaceError
from ilgate.signing import SIGNING_KEY_ENV, generate_key
from ilgate.workspace import find_workspace


def _default_key_path() -> Path:
    config = Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config")
    return config / "ilgate" / "signing-key.pem"


def _repository_root(start: Path) -> Path | None:
    for folder in (start, *start.parents):
        if (folder / ".git").exists():
            return folder
    return None


def generate_cmd(
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Where the private key goes (outside the workspace "
            "and the repository; default ~/.config/ilgate/signing-key.pem).",
        ),
    ] = None,
    trusted_keys: Annotated[
        Path | None,
        typer.Option(
            "--trusted-keys",
            help="Add the public key to this trusted keys file (created if missing; the "
            "keys already there stay, so an old key keeps verifying during rotation).",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Make an Ed25519 key pair: the private key to --out (mode 0600), the public record to stdout."""
    path = (out or _default_key_path()).expanduser().absolute()
    try:
        root: Path | None = find_workspace().root
    except WorkspaceError:
        root = None
    repo = _repository_root(Path.cwd().resolve())
    if repo is not None and path.resolve().is_relative_to(repo):
        raise UsageError(f"the private key must live outside the repository ({repo}), got {path}")
    record = generate_key(path, workspace_root=root, trusted_keys=trusted_keys)
    payload = {
        **record,
        "private_key": str(path),
        "trusted_keys": str(trusted_keys) if trusted_keys else None,
    }
    lines = [f"{record['key_id']}: private key {path} (keep it out of the workspace and the repository; "
             f"sign with --signing-key or {SIGNING_KEY_ENV}={path})",
             f"public key {record['public_key']}"]
    if trusted_keys is not None:
        lines.append(f"added to {trusted_keys} (commit it; `gate check --trusted-keys {trusted_keys}`)")
    emit(as_json, payload, "\n".join(lines))


def register(app: typer.Typer) -> None:
    app.command("generate")(generate_cmd)
