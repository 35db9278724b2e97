"""Issue 19 #7: inputs that ended in a traceback, each now exit 1 with one `Error:` line and
nothing written.

Every reader is fed the shapes that broke it, through the command line in-process: nesting far
deeper than ilgate writes (JSON ``[[[[…`` and ``{"a":{"a":…``, TOML ``a = [[[[…``), non-finite
numbers (NaN, inf, 1e400), bytes that are not UTF-8; every command that takes a path gets a
name over 255 bytes, a target it cannot write (/proc, /sys, a folder, under a file). "Nothing
written" is checked on the whole workspace tree (and the store under it), before and after.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from .test_fuzz_readers import invoke

DEEP_JSON = {"list": "[" * 100_000, "object": '{"a":' * 100_000, "just-over": "[" * 65 + "]" * 65}
DEEP_TOML = {"array": "a = " + "[" * 100_000, "inline-table": "a = " + "{b = " * 100_000,
             "dotted-header": "[" + "a." * 100 + "b]\n"}
LONG = "x" * 300  # one path component over NAME_MAX (255)
NOT_FINITE_UPPER = "gate[0] (offline): threshold[0]: upper: Input should be a finite number"


def tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``root``: relative path -> (size, mtime in ns) for a file,
    (0, 0) for a folder (a file planted and removed again changes its folder's time)."""
    out = {}
    for here, dirs, files in os.walk(root):
        for name in dirs:
            out[(Path(here) / name).relative_to(root).as_posix()] = (0, 0)
        for name in files:
            st = (Path(here) / name).lstat()
            out[(Path(here) / name).relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def assert_one_error(result, *, says: str = "") -> str:
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        f"traceback: {result.exception!r}\n{result.output}"
    assert "Traceback" not in result.output
    assert result.exit_code == 1, result.output
    lines = result.stderr.splitlines()
    errors = [x for x in lines if x.startswith("Error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], result.stderr
    assert says in errors[0], errors[0]
    return errors[0]


class Planted:
    """Files a test writes into a workspace: removed (or restored, with their times) afterwards."""

    def __init__(self):
        self.new: list[Path] = []
        self.swapped: list[tuple[Path, bytes, int]] = []

    def add(self, path: Path, data: bytes | str) -> Path:
        path.write_bytes(data.encode() if isinstance(data, str) else data)
        self.new.append(path)
        return path

    def swap(self, path: Path, data: bytes) -> None:
        """``data`` in place of ``path``'s bytes until the test ends."""
        self.swapped.append((path, path.read_bytes(), path.stat().st_mtime_ns))
        path.write_bytes(data)

    def undo(self) -> None:
        for path in self.new:
            path.unlink(missing_ok=True)
        for path, data, mtime in reversed(self.swapped):
            path.write_bytes(data)
            os.utime(path, ns=(mtime, mtime))
        self.new, self.swapped = [], []


@pytest.fixture
def untouched(world, monkeypatch):
    """Run from the workspace holding a real release; afterwards nothing in either workspace (or
    their stores) has changed but what the test planted, which is undone first."""
    monkeypatch.chdir(world["ws"].root)
    before = {k: tree(world[k].root) for k in ("ws", "runs")}
    planted = Planted()
    try:
        yield planted
    finally:
        planted.undo()
    for k in ("ws", "runs"):
        after = tree(world[k].root)
        assert after == before[k], sorted(set(after.items()) ^ set(before[k].items()))[:5]


# ---- deep nesting, in every reader ------------------------------------------------------------
@pytest.mark.parametrize("shape", list(DEEP_JSON))
@pytest.mark.parametrize("which", ["decision", "report", "ledger line", "trusted keys"])
def test_deep_json_in_ilgate_documents(world, untouched, monkeypatch, shape, which):
    text = DEEP_JSON[shape].encode()
    decision = world["decision"]
    args: tuple = ("gate", "check", decision)
    if which == "decision":
        untouched.swap(decision, text)
    elif which == "report":
        untouched.swap(decision.parent / "report.json", text)
    elif which == "ledger line":  # a deep *complete* line (newline and all) before the real entries
        ledger = world["runs"].ledger
        untouched.swap(ledger, text + b"\n" + ledger.read_bytes())
        monkeypatch.chdir(world["runs"].root)
        args = ("ladder", "status")
    else:
        keys = untouched.add(world["ws"].root / "keys.json", text)
        args = (*args, "--trusted-keys", keys)
    line = assert_one_error(invoke(*args))
    assert "nested deeper than 64 levels" in line or (which == "trusted keys" and "is not JSON" in line), line


@pytest.mark.parametrize("shape", list(DEEP_JSON))
@pytest.mark.parametrize("kind, args", [
    ("datasets", ("verify", "rel-0000000000000000")),
    ("processors", ("verify", "proc-0000000000000000")),
    ("checkpoints", ("gate", "run", "--checkpoint", "ckpt-0000000000000000")),
])
def test_deep_json_in_manifests(world, untouched, shape, kind, args):
    ident = args[-1]
    untouched.add(world["ws"].manifest_path(kind, ident), DEEP_JSON[shape])
    assert_one_error(invoke(*args), says="nested deeper than 64 levels")


@pytest.mark.parametrize("shape", list(DEEP_JSON))
@pytest.mark.parametrize("which", ["meta/info.json", "meta/ilgate.json", "groups"])
def test_deep_json_in_dataset_files(world, untouched, tmp_path, shape, which):
    import shutil
    folder = tmp_path / "lift"
    shutil.copytree(world["source"], folder)
    args = ["freeze-dataset", folder]
    if which == "groups":
        (tmp_path / "groups.json").write_text(DEEP_JSON[shape])
        args += ["--groups", tmp_path / "groups.json"]
    else:
        (folder / which).write_text(DEEP_JSON[shape])
    assert_one_error(invoke(*args), says="nested deeper than 64 levels")


@pytest.mark.parametrize("shape", list(DEEP_JSON))
@pytest.mark.parametrize("command", [
    ("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff", "--config"),
    ("freeze-processor", "--release", "rel-ffff", "--config"),
])
def test_deep_json_configs(untouched, tmp_path, shape, command):
    path = tmp_path / "config.json"
    path.write_text(DEEP_JSON[shape])
    assert_one_error(invoke(*command, path), says="nested deeper than 64 levels")


@pytest.mark.parametrize("shape", list(DEEP_TOML))
@pytest.mark.parametrize("command", [
    ("gate", "run", "--checkpoint", "ckpt-ffff", "--gates"),
    ("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff", "--config"),
    ("freeze-processor", "--release", "rel-ffff", "--config"),
])
def test_deep_toml(untouched, tmp_path, shape, command):
    path = tmp_path / "deep.toml"
    path.write_text(DEEP_TOML[shape])
    assert_one_error(invoke(*command, path), says="nested deeper than 64 levels")


def test_the_depth_bound_holds_with_a_lowered_recursion_limit(tmp_path):
    # The parser's RecursionError is what stops a 100,000-deep TOML document: caught at the call,
    # it is the same refusal however little stack is left, and a document within the bound parses.
    import sys
    import tomllib

    from ilgate.fsio import MAX_DEPTH, loads_json, loads_toml
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(__import__("inspect").stack()) + 250)
    try:
        for doc in DEEP_TOML.values():
            with pytest.raises(tomllib.TOMLDecodeError, match="nested deeper than 64 levels"):
                loads_toml(doc)
        with pytest.raises(json.JSONDecodeError, match="nested deeper than 64 levels"):
            loads_json("[" * 100_000)
        assert loads_json("[" * MAX_DEPTH + "]" * MAX_DEPTH) == eval("[" * MAX_DEPTH + "]" * MAX_DEPTH)
    finally:
        sys.setrecursionlimit(limit)


# ---- numbers and bytes the gate file must refuse before any gate runs --------------------------
@pytest.mark.parametrize("old, new, says", [
    ("upper = 0.10", "upper = nan", NOT_FINITE_UPPER),
    ("upper = 0.10", "upper = inf", NOT_FINITE_UPPER),
    ("upper = 0.10", "upper = 1e400", NOT_FINITE_UPPER),
    ("upper = 0.10", "upper = -inf", "threshold[0]: upper: Input should be a finite number"),
    ("seed = 0 ", "seed = -1 ",
     "gate[0] (offline): seed: Input should be greater than or equal to 0"),
    ("seed = 0 ", "seed = 4294967296 ",
     "gate[0] (offline): seed: Input should be less than 4294967296"),
    ("seed = 0 ", "seed = " + "9" * 5000 + " ",
     "not valid TOML: an integer has more than 4300 digits"),
    ("trace_frames = 100", "trace_frames = 100\nposition_scale_m = inf",
     "gate[0] (offline): position_scale_m: Input should be a finite number"),
    ("trace_frames = 100", "trace_frames = 100\nposition_scale_m = nan",
     "gate[0] (offline): position_scale_m: Input should be a finite number"),
    ("frames = 200", "frames = 0",
     "gate[0] (offline): frames: Input should be greater than or equal to 1"),
])
def test_gate_file_values(world, untouched, old, new, says):
    text = world["ws"].gate_file.read_text()
    assert old in text
    path = untouched.add(world["ws"].root / "values.toml", text.replace(old, new, 1))
    assert_one_error(invoke("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", path),
                     says=f"{path}: {says}" if says.startswith("gate[") else says)


def test_every_float_option_of_every_gate_refuses_non_finite(world, untouched):
    # Through the gates' own check (no gate file needed): each float option, nan and inf.
    from pydantic import ValidationError

    from ilgate.gates import GATES
    floats = [(g, name) for g in GATES.values() for name, f in g.Options.model_fields.items()
              if "float" in str(f.annotation)]
    assert len(floats) > 10
    for gate, name in floats:
        for bad in (float("nan"), float("inf"), float("-inf")):
            with pytest.raises(ValidationError, match="finite number"):
                gate.Options.model_validate({name: [bad] if "list" in str(
                    gate.Options.model_fields[name].annotation) else bad})


def test_gate_file_not_utf8(world, untouched):
    path = untouched.add(world["ws"].root / "latin1.toml",
                         world["ws"].gate_file.read_bytes().replace(b'"offline"', b'"offl\xe9ine"', 1))
    assert_one_error(invoke("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", path),
                     says=f"{path}: not valid TOML: not UTF-8 (byte ")


@pytest.mark.parametrize("doc, says", [
    ('{"policy": {"dim_model": NaN}}', "policy.dim_model (nan) is not a finite number"),
    ('{"train": {"lr": 1e400}}', "train.lr (inf) is not a finite number"),
    ('{"train": {"lr": -Infinity}}', "train.lr (-inf) is not a finite number"),
])
def test_train_config_non_finite(untouched, tmp_path, doc, says):
    path = tmp_path / "config.json"
    path.write_text(doc)
    assert_one_error(invoke("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff",
                            "--config", path), says=says)


# ---- meta/info.json numbers and path templates -----------------------------------------------
def _info_edit(info: dict, key: str, value) -> str:
    doc = json.loads(json.dumps(info))
    if key == "shape":
        doc["features"]["action"]["shape"] = value
    else:
        doc[key] = value
    return json.dumps(doc)


@pytest.mark.parametrize("text, says", [
    pytest.param(lambda i: _info_edit(i, "fps", 1).replace('"fps": 1', '"fps": 1e400'),
                 "fps (inf) is not a finite number", id="fps-1e400"),
    pytest.param(lambda i: _info_edit(i, "fps", 1).replace('"fps": 1', '"fps": NaN'),
                 "fps (nan) is not a finite number", id="fps-nan"),
    pytest.param(lambda i: _info_edit(i, "fps", 0), "fps must be a positive integer, got 0", id="fps-0"),
    pytest.param(lambda i: _info_edit(i, "fps", -0.0), "fps must be a positive integer, got -0.0",
                 id="fps-negative-zero"),
    pytest.param(lambda i: _info_edit(i, "fps", -20), "fps must be a positive integer, got -20",
                 id="fps-neg"),
    pytest.param(lambda i: _info_edit(i, "fps", True), "fps must be a positive integer, got True",
                 id="fps-bool"),
    pytest.param(lambda i: _info_edit(i, "shape", [-5]),
                 "feature 'action': shape[0]: Input should be greater than or equal to 0, got -5",
                 id="shape-negative"),
    pytest.param(lambda i: _info_edit(i, "shape", [2.5]),
                 "feature 'action': shape[0]: Input should be a valid integer", id="shape-fraction"),
    pytest.param(lambda i: _info_edit(i, "shape", "7"),
                 "feature 'action': shape: Input should be a valid list",
                 id="shape-string"),
    pytest.param(lambda i: _info_edit(i, "shape", [1]).replace("[1]", "[1e400]"),
                 "features.action.shape[0] (inf) is not a finite number", id="shape-inf"),
    pytest.param(lambda i: _info_edit(i, "data_path", "/etc/chunk-{chunk_index:03d}.parquet"),
                 "names '/etc/chunk-000.parquet', outside the dataset folder", id="data-path-absolute"),
    pytest.param(lambda i: _info_edit(i, "data_path", "../x/chunk-{chunk_index:03d}/"
                                                      "file-{file_index:03d}.parquet"),
                 "names '../x/chunk-000/file-000.parquet', outside the dataset folder", id="data-path-up"),
    pytest.param(lambda i: _info_edit(i, "data_path", "data/../../{chunk_index}.parquet"),
                 "outside the dataset folder", id="data-path-up-inside"),
    pytest.param(lambda i: _info_edit(i, "data_path", "data\\..\\..\\{chunk_index}.parquet"),
                 "outside the dataset folder", id="data-path-backslash"),
    pytest.param(lambda i: _info_edit(i, "video_path", "../v/{video_key}/{chunk_index}.mp4"),
                 "video_path '../v/{video_key}/{chunk_index}.mp4' names '../v/video/0.mp4'",
                 id="video-path-up"),
    pytest.param(lambda i: _info_edit(i, "data_path", "data/{other}.parquet"),
                 "is not a template lerobot can format (KeyError: 'other')", id="data-path-unknown-field"),
    pytest.param(lambda i: _info_edit(i, "data_path", "data/{chunk_index:999999999}.parquet"),
                 "pads a field wider than 999 characters", id="data-path-huge-width"),
    pytest.param(lambda i: _info_edit(i, "data_path", 5), "data_path must be a non-empty string",
                 id="data-path-number"),
])
def test_info_json(world, untouched, tmp_path, text, says):
    import shutil
    folder = tmp_path / "lift"
    shutil.copytree(world["source"], folder)
    (folder / "meta" / "info.json").write_text(text(world["info"]))
    assert_one_error(invoke("freeze-dataset", folder), says=f"{folder / 'meta' / 'info.json'}: ")
    assert_one_error(invoke("freeze-dataset", folder), says=says)


def test_info_json_not_utf8(world, untouched, tmp_path):
    import shutil
    folder = tmp_path / "lift"
    shutil.copytree(world["source"], folder)
    info = folder / "meta" / "info.json"
    info.write_bytes(info.read_bytes().replace(b'"v3.0"', b'"v3.0\xff"', 1))
    assert_one_error(invoke("freeze-dataset", folder), says="info.json: cannot read dataset info: not UTF-8")


def test_the_default_path_templates_freeze(world, untouched, tmp_path):
    # lerobot's own templates are what every real dataset has: they must pass the check.
    from ilgate.release.source import check_path_templates, open_source
    src = open_source(world["source"])
    info = json.loads((world["source"] / "meta" / "info.json").read_text())
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    check_path_templates({**info, "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/"
                                                "file-{file_index:03d}.mp4"}, src.features, Path("info.json"))


# ---- paths: too long, unwritable, not a folder ---------------------------------------------------
def test_long_path_components(world, untouched):
    decision = world["decision"]
    cases = [
        (("freeze-dataset", LONG), f"{LONG[:60]}"),
        (("freeze-dataset", world["source"], "--groups", LONG + ".json"), "File name too long"),
        (("gate", "check", LONG + ".json"), "File name too long"),
        (("gate", "check", decision.parent.parent / LONG / "decision.json"), "File name too long"),
        (("gate", "check", decision, "--trusted-keys", LONG), "trusted keys file"),
        (("gate", "check", decision, "--junit", Path("/tmp") / (LONG + ".xml")), "File name too long"),
        (("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", LONG), "File name too long"),
        (("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff", "--config",
          LONG + ".toml"), "File name too long"),
        (("freeze-processor", "--release", "rel-ffff", "--config", LONG + ".toml"), "File name too long"),
        (("verify", "rel-ffff", "--store", LONG), ""),
    ]
    for args, says in cases:
        line = assert_one_error(invoke(*args), says=says)
        assert len(line) < 600, line  # a long name is shortened in the message


@pytest.mark.parametrize("target, says", [
    ("/proc/ilgate.xml", "Error: /proc/ilgate.xml: No such file or directory"),
    ("/sys/ilgate.xml", "Error: /sys/ilgate.xml: Permission denied"),
    ("/tmp", "Error: /tmp: Is a directory"),
    ("{file}/x.xml", "Error: {file}/x.xml: Not a directory"),
])
def test_junit_unwritable(world, untouched, tmp_path, target, says):
    file = tmp_path / "plain"
    file.write_text("x")
    target, says = target.format(file=file), says.format(file=file)
    result = invoke("gate", "check", world["decision"], "--junit", target)
    assert assert_one_error(result) == says
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain"]


@pytest.mark.parametrize("out, says", [
    ("/proc/ilgate-key.pem", "/proc/ilgate-key.pem"),
    ("/sys/ilgate-key.pem", "/sys/ilgate-key.pem"),
    ("/tmp/" + LONG, "File name too long"),
    ("{file}/key.pem", "Not a directory"),
])
def test_keys_generate_unwritable(untouched, tmp_path, out, says):
    file = tmp_path / "plain"
    file.write_text("x")
    trusted = tmp_path / "trusted.json"
    assert_one_error(invoke("keys", "generate", "--out", out.format(file=file), "--trusted-keys", trusted),
                     says=says)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain"]


@pytest.mark.parametrize("out, says", [
    ("/proc/ilgate-data", "--out /proc/ilgate-data: cannot write a dataset there"),
    ("/sys/ilgate-data", "--out /sys/ilgate-data: cannot write a dataset there"),
    ("/tmp/" + LONG, "File name too long"),
    ("{file}/data", "Not a directory"),
])
def test_collect_unwritable(untouched, tmp_path, out, says):
    file = tmp_path / "plain"
    file.write_text("x")
    assert_one_error(invoke("collect", "--task", "lift", "--episodes", "1", "--out", out.format(file=file)),
                     says=says)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain"]


@pytest.mark.parametrize("store, says", [
    ("/proc/ilgate-store", "/proc/ilgate-store"),
    ("/sys/ilgate-store", "/sys/ilgate-store"),
    ("{file}/store", "Not a directory"),
])
def test_freeze_into_an_unwritable_store(world, untouched, tmp_path, store, says):
    file = tmp_path / "plain"
    file.write_text("x")
    assert_one_error(invoke("freeze-dataset", world["source"], "--store", store.format(file=file)), says=says)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain"]
