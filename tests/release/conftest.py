"""Fixtures: small real LeRobotDatasets (lerobot's writer), built once per session and copied."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.release.synthetic import write_foreign_dataset, write_ilgate_dataset
from ilgate.workspace import init_workspace


@pytest.fixture(scope="session")
def ilgate_source(tmp_path_factory) -> Path:
    """12 episodes with INTERFACES.md features and the meta/ilgate.json sidecar (do not modify)."""
    return write_ilgate_dataset(tmp_path_factory.mktemp("src") / "lift", 12)


@pytest.fixture(scope="session")
def foreign_source(tmp_path_factory) -> Path:
    """6 episodes, other feature names (observation.qpos, act), no sidecar (do not modify)."""
    return write_foreign_dataset(tmp_path_factory.mktemp("src") / "foreign", 6)


@pytest.fixture
def dataset(ilgate_source, tmp_path) -> Path:
    """A private copy of the ilgate dataset that a test may corrupt."""
    return Path(shutil.copytree(ilgate_source, tmp_path / "data" / "lift"))


@pytest.fixture
def ws(tmp_path, monkeypatch):
    """A fresh workspace, and the current folder inside it (commands find it by walking up)."""
    root = tmp_path / "ws"
    root.mkdir()
    monkeypatch.chdir(root)
    monkeypatch.delenv("ILGATE_STORE", raising=False)
    return init_workspace(root)


@pytest.fixture
def cli():
    from ilgate.cli import app

    runner = CliRunner()

    def run(*args: str):
        return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)

    return run

