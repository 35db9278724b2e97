"""Fixtures shared by the trust tests: a workspace of scripted gates and the CI's keys."""

from __future__ import annotations

import pytest

from ilgate.signing import generate_key, load_signing_key, write_trusted_keys
from tests.gates.fakes import make_workspace


@pytest.fixture
def ws(tmp_path, monkeypatch):
    ws = make_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    monkeypatch.delenv("ILGATE_SIGNING_KEY", raising=False)
    return ws


@pytest.fixture
def keys(tmp_path):
    ci = generate_key(tmp_path / "keys" / "ci.pem")
    other = generate_key(tmp_path / "keys" / "other.pem")
    write_trusted_keys(tmp_path / "trusted.json", [ci])
    write_trusted_keys(tmp_path / "rotated.json", [ci, other])
    return {"ci": load_signing_key(tmp_path / "keys" / "ci.pem"),
            "other": load_signing_key(tmp_path / "keys" / "other.pem"),
            "trusted": str(tmp_path / "trusted.json"), "rotated": str(tmp_path / "rotated.json")}
