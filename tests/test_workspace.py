"""`ilgate init` and finding the workspace by walking up, like git."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import NotFoundError, WorkspaceError
from ilgate.workspace import default_gate_text, find_workspace, init_workspace

RUN = CliRunner()


def cli(*args, env=None):
    return RUN.invoke(app, [str(a) for a in args], env=env, catch_exceptions=False)


@pytest.fixture(autouse=True)
def _no_store_env(monkeypatch):
    monkeypatch.delenv("ILGATE_STORE", raising=False)


def test_init_makes_the_workspace(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = cli("init", "--json")
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout)
    root = tmp_path.resolve()
    assert payload == {"workspace": str(root), "store": str(root / ".ilgate"),
                       "gate_file": str(root / "gates" / "ladder.toml"), "gate_file_kind": "default"}
    for folder in ("manifests/datasets", "manifests/processors", "manifests/checkpoints", "gates", "reports",
                   ".ilgate/objects"):
        assert (tmp_path / folder).is_dir(), folder
    assert (tmp_path / "gates" / "ladder.toml").is_file()
    assert ".ilgate/" in (tmp_path / ".gitignore").read_text().splitlines()
    # Idempotent: a second init changes nothing and keeps one ignore line.
    assert cli("init").exit_code == 0
    assert (tmp_path / ".gitignore").read_text().splitlines().count(".ilgate/") == 1


def test_init_no_sim_writes_the_no_simulator_gate_file_and_never_overwrites_an_edited_one(tmp_path,
                                                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli("init").exit_code == 0
    gates = tmp_path / "gates" / "ladder.toml"
    assert gates.read_text() == default_gate_text()
    result = cli("init", "--no-sim", "--json")  # the untouched default becomes the no-simulator one
    assert result.exit_code == 0 and json.loads(result.stdout)["gate_file_kind"] == "no-simulator"
    assert gates.read_text() == default_gate_text(no_sim=True) and 'plant = "logged"' in gates.read_text()
    gates.write_text(gates.read_text() + "# mine\n")
    result = cli("init", "--no-sim")
    assert result.exit_code == 1 and result.stderr.startswith("Error: ") and "move it away" in result.stderr
    assert gates.read_text().endswith("# mine\n")  # nothing changed
    assert cli("init").exit_code == 0 and gates.read_text().endswith("# mine\n")  # plain init keeps it too


def test_init_with_another_store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    store = tmp_path / "elsewhere" / "store"
    result = cli("init", "--store", store)
    assert result.exit_code == 0 and str(store) in result.stdout
    assert (store / "objects").is_dir() and not (tmp_path / ".ilgate").exists()


def test_commands_find_the_workspace_by_walking_up(tmp_path, monkeypatch):
    ws = init_workspace(tmp_path)
    deep = tmp_path / "a" / "b"
    deep.mkdir(parents=True)
    assert find_workspace(deep) == ws
    monkeypatch.chdir(deep)
    result = cli("verify", "rel-0000")
    assert (
        result.exit_code == 1
        and f"no dataset 'rel-0000' in {tmp_path.resolve()}/manifests/datasets" in result.stderr
    )


def test_store_option_and_environment(tmp_path):
    init_workspace(tmp_path)
    assert find_workspace(tmp_path, store="s1").store == (tmp_path / "s1").resolve()
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.setenv("ILGATE_STORE", str(tmp_path / "s2"))
    try:
        assert find_workspace(tmp_path).store == (tmp_path / "s2").resolve()
    finally:
        monkeypatch.undo()


def test_outside_a_workspace(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(WorkspaceError, match="not inside an ilgate workspace"):
        find_workspace(tmp_path)
    result = cli("show", "rel-0")
    assert result.exit_code == 1 and result.stderr.startswith("Error: not inside an ilgate workspace")


def test_resolve_manifest_by_prefix(tmp_path):
    ws = init_workspace(tmp_path)
    for ident in ("rel-aaaa1111", "rel-aaaa2222", "rel-bbbb0000"):
        ws.manifest_path("datasets", ident).write_text("{}")
    assert ws.resolve_manifest("datasets", "rel-b").stem == "rel-bbbb0000"
    with pytest.raises(NotFoundError, match="ambiguous: rel-aaaa1111, rel-aaaa2222"):
        ws.resolve_manifest("datasets", "rel-aaaa")
    with pytest.raises(NotFoundError, match="no dataset 'rel-c'"):
        ws.resolve_manifest("datasets", "rel-c")


def test_manifest_ids_list_what_is_stored(tmp_path):
    ws = init_workspace(tmp_path)
    assert ws.manifest_ids("processors") == []
    for ident in ("proc-bbbb", "proc-aaaa"):
        ws.manifest_path("processors", ident).write_text("{}")
    (ws.manifests / "processors" / "notes.txt").write_text("not a manifest")
    assert ws.manifest_ids("processors") == ["proc-aaaa", "proc-bbbb"]
    with pytest.raises(ValueError, match="unknown manifest kind 'reports'"):
        ws.manifest_ids("reports")
