"""ilgate.fsio: a written file appears whole or not at all; the ledger appends whole lines."""

from __future__ import annotations

import os
import stat

import pytest

from ilgate.errors import IlgateError
from ilgate.fsio import append_line, atomic_write_bytes, atomic_write_json, atomic_write_text, fsync_tree


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_atomic_write_creates_parents_and_replaces(tmp_path):
    path = tmp_path / "a" / "b" / "file.txt"
    atomic_write_text(path, "first")
    atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert sorted(p.name for p in path.parent.iterdir()) == ["file.txt"]


def test_atomic_write_gives_the_mode_open_would(tmp_path):
    path = atomic_write_bytes(tmp_path / "f", b"x")
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_atomic_write_json_is_canonical(tmp_path):
    path = atomic_write_json(tmp_path / "x.json", {"b": [0.1 + 0.2], "a": 1})
    assert path.read_text() == '{\n  "a": 1,\n  "b": [\n    0.3\n  ]\n}\n'


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "manifest.json"
    path.write_text("old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_a_failed_replace_leaves_no_temp_file(tmp_path):
    target = tmp_path / "taken"
    target.mkdir()
    (target / "inside").write_text("x")  # a non-empty folder cannot be replaced by a file
    with pytest.raises(OSError):
        atomic_write_bytes(target, b"data")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
    assert (target / "inside").read_text() == "x"


def test_unserialisable_json_writes_nothing(tmp_path):
    with pytest.raises(IlgateError, match="non-finite"):
        atomic_write_json(tmp_path / "x.json", {"loss": float("nan")})
    assert list(tmp_path.iterdir()) == []


def test_append_line_appends_whole_lines(tmp_path):
    path = tmp_path / "ledger" / "ledger.jsonl"
    append_line(path, '{"seq":0}')
    append_line(path, '{"seq":1}\n')  # a trailing newline is not doubled
    assert path.read_text() == '{"seq":0}\n{"seq":1}\n'


def _recording_fsync(monkeypatch):
    """os.fsync that records, per call, the synced path kind ('dir' or the file's name)."""
    calls, real = [], os.fsync

    def fsync(fd):
        info = os.fstat(fd)
        calls.append("dir" if stat.S_ISDIR(info.st_mode) else info.st_ino)
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


def test_atomic_write_syncs_the_data_then_the_folder_that_names_it(tmp_path, monkeypatch):
    (tmp_path / "d").mkdir()
    calls = _recording_fsync(monkeypatch)
    path = atomic_write_text(tmp_path / "d" / "m.json", "x")
    assert calls == [path.stat().st_ino, "dir"]  # the temp file's inode is the final file's


def test_new_folders_are_made_durable_in_their_parents(tmp_path, monkeypatch):
    calls = _recording_fsync(monkeypatch)
    atomic_write_text(tmp_path / "a" / "b" / "m.json", "x")
    assert calls.count("dir") == 3  # tmp_path names a, a names b, b names m.json
    calls.clear()
    append_line(tmp_path / "a" / "ledger.jsonl", "{}")
    append_line(tmp_path / "a" / "ledger.jsonl", "{}")
    assert calls.count("dir") == 1  # the new file's name, once


def test_fsync_tree_syncs_every_file_and_folder(tmp_path, monkeypatch):
    (tmp_path / "t" / "sub").mkdir(parents=True)
    (tmp_path / "t" / "a").write_text("1")
    (tmp_path / "t" / "sub" / "b").write_text("2")
    calls = _recording_fsync(monkeypatch)
    fsync_tree(tmp_path / "t")
    assert calls.count("dir") == 2 and len(calls) == 4
