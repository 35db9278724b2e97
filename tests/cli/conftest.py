"""A bare workspace and an in-process runner: every bad-input case fails before any data exists."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.workspace import init_workspace


@pytest.fixture
def ws(tmp_path, monkeypatch):
    """A fresh workspace (init only), and the current folder inside it."""
    root = tmp_path / "ws"
    root.mkdir()
    monkeypatch.chdir(root)
    monkeypatch.delenv("ILGATE_STORE", raising=False)
    return init_workspace(root)


@pytest.fixture
def cli():
    runner = CliRunner()

    def run(*args):
        return runner.invoke(app, [str(a) for a in args])

    return run
