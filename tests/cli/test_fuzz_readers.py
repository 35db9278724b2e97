"""Property-based: whatever shape a file on disk has, the CLI answers with one `Error:` line.

Arbitrary JSON and TOML documents, and random edits of real ones (a value replaced by any other
value, or a key removed), are fed through the CLI in-process to the readers of release,
processor and checkpoint manifests, the gate file, a dataset's meta/info.json, its groups
sidecar (meta/ilgate.json) and a --groups file, and a decision.json. Each answer is exit 1 or 2
with exactly one `Error: …` line on stderr and no traceback; a random edit may also leave a
document valid (exit 0, or 3 for an intact reject), which is fine, but never a traceback.
"""

from __future__ import annotations

import copy
import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.decision import decision_digest
from ilgate.release.manifest import SIDECAR
from ilgate.workspace import default_gate_text

FUZZ = settings(deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
cli = CliRunner()

# ---- documents -------------------------------------------------------------------------------
scalars = (st.none() | st.booleans() | st.integers(-2**40, 2**40)
           | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=12))
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=10)
toml_scalars = (st.booleans() | st.integers(-2**40, 2**40)
                | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=12))
toml_values = st.recursive(toml_scalars, lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=8)
toml_keys = st.sampled_from(["ladder", "gate", "name", "threshold"]) | st.text(max_size=6)


def toml_text(doc: dict) -> str:
    """A TOML document for ``doc``: one `key = value` line per top-level key, inline otherwise."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return repr(v)  # finite only: 0.5, -0.0, 1e+16 are TOML floats as Python writes them
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"

    return "".join(f"{json.dumps(k)} = {value(v)}\n" for k, v in doc.items())


def mutated(doc, data, values):
    """``doc`` with one value somewhere inside replaced by a drawn one, or one key removed."""
    doc = copy.deepcopy(doc)
    node, path = doc, []
    while isinstance(node, (dict, list)) and node and data.draw(st.booleans(), label="descend"):
        key = data.draw(st.sampled_from(sorted(node) if isinstance(node, dict) else range(len(node))))
        path.append(key)
        if not isinstance(node[key], (dict, list)) or not node[key]:
            break
        node = node[key]
    if not path:
        return data.draw(values)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if isinstance(parent, dict) and data.draw(st.booleans(), label="remove"):
        del parent[path[-1]]
    else:
        parent[path[-1]] = data.draw(values)
    return doc


def assert_one_line_error(result, *, valid_ok: bool = False) -> None:
    assert result.exception is None or isinstance(result.exception, SystemExit), \
        f"traceback: {result.exception!r}\n{result.output}"
    assert "Traceback" not in result.output
    if valid_ok and result.exit_code in (0, 3):
        return
    assert result.exit_code in (1, 2), result.output
    lines = result.stderr.splitlines()
    assert lines and lines[-1].startswith("Error: ") and sum(x.startswith("Error: ") for x in lines) == 1, \
        result.stderr


@pytest.fixture
def inside(world, monkeypatch):
    monkeypatch.chdir(world["ws"].root)
    return world


def invoke(*args):
    return cli.invoke(app, [str(a) for a in args])


# ---- release manifests: verify and show ---------------------------------------------------
@settings(FUZZ, max_examples=40)
@given(data=st.data())
def test_release_manifest_reader(inside, data):
    w = inside
    doc = data.draw(json_values) if data.draw(st.booleans()) else mutated(w["manifest"], data, json_values)
    path = w["ws"].manifest_path("datasets", "rel-0000000000000000")
    try:
        path.write_text(json.dumps(doc))
        assert_one_line_error(invoke("verify", "rel-0000000000000000"))
        assert_one_line_error(invoke("show", "rel-0000000000000000"), valid_ok=True)
    finally:
        path.unlink()


@settings(FUZZ, max_examples=25)
@given(doc=json_values, kind=st.sampled_from(["processors", "checkpoints"]))
def test_processor_and_checkpoint_manifest_readers(inside, doc, kind):
    ident = {"processors": "proc-0000000000000000", "checkpoints": "ckpt-0000000000000000"}[kind]
    path = inside["ws"].manifest_path(kind, ident)
    try:
        path.write_text(json.dumps(doc))
        args = ("verify", ident) if kind == "processors" else ("gate", "run", "--checkpoint", ident)
        assert_one_line_error(invoke(*args))
    finally:
        path.unlink()


# ---- the gate file ------------------------------------------------------------------------
@settings(FUZZ, max_examples=80)
@given(data=st.data())
def test_gate_file_reader(inside, data):
    if data.draw(st.booleans()):
        doc = data.draw(st.dictionaries(toml_keys, toml_values, max_size=4))
    else:
        doc = mutated(inside["gates"], data, toml_values)
        doc = doc if isinstance(doc, dict) else {"gate": doc}
    path = inside["ws"].root / "fuzz.toml"
    path.write_text(toml_text(doc))
    # A gate file that parses is then used with a checkpoint that does not exist: still one line.
    assert_one_line_error(invoke("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", path))


# ---- a dataset's info.json, sidecar and groups file ------------------------------------------
@pytest.fixture
def dataset(inside, tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds") / "lift"
    shutil.copytree(inside["source"], folder)
    return folder


@settings(FUZZ, max_examples=50)
@given(data=st.data(), which=st.sampled_from(["meta/info.json", SIDECAR]))
def test_dataset_metadata_readers(inside, dataset, data, which):
    original = inside["info"] if which == "meta/info.json" else inside["sidecar"]
    doc = data.draw(json_values) if data.draw(st.booleans()) else mutated(original, data, json_values)
    (dataset / which).write_text(json.dumps(doc))
    try:
        assert_one_line_error(invoke("freeze-dataset", dataset), valid_ok=True)
    finally:
        (dataset / which).write_text(json.dumps(original))


@settings(FUZZ, max_examples=25)
@given(doc=json_values)
def test_groups_file_reader(inside, dataset, doc):
    (inside["ws"].root / "groups.json").write_text(json.dumps(doc))
    assert_one_line_error(invoke("freeze-dataset", dataset, "--groups", "groups.json"), valid_ok=True)


# ---- decision.json ------------------------------------------------------------------------
@settings(FUZZ, max_examples=60)
@given(data=st.data(), reseal=st.booleans())
def test_decision_reader(world, monkeypatch, data, reseal):
    """Random edits are re-digested half of the time, so the checks past the digest are reached."""
    monkeypatch.chdir(world["runs"].root)
    original = world["decision_doc"]
    doc = data.draw(json_values) if data.draw(st.booleans()) else mutated(original, data, json_values)
    if reseal and isinstance(doc, dict):
        doc["digest"] = decision_digest(doc)
    path = world["decision"]
    try:
        path.write_text(json.dumps(doc))
        assert_one_line_error(invoke("gate", "check", path), valid_ok=True)
    finally:
        path.write_text(world["decision_text"])


# ---- hostile shapes (issue 19 #7): nesting, numbers, bytes, long names, in every reader -----------
def _nested(depth: int, kind: str) -> str:
    return {"list": "[" * depth + "]" * depth, "object": '{"a":' * depth + "1" + "}" * depth,
            "open": "[" * depth}[kind]


@st.composite
def hostile_json(draw, original: bytes) -> bytes:
    """A document no reader may answer with a traceback: nested 65 to 200,000 deep, a real one
    with a value replaced by NaN/Infinity/1e400/-0.0/a 5,000-digit integer, or a real one with a
    byte that is not UTF-8 somewhere inside."""
    how = draw(st.sampled_from(["deep", "number", "bytes"]))
    if how == "deep":
        depth = draw(st.sampled_from([65, 100, 1_000, 1_600, 200_000]) | st.integers(65, 3_000))
        return _nested(depth, draw(st.sampled_from(["list", "object", "open"]))).encode()
    text = original.decode()
    if how == "number":
        token = draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "-0.0",
                                      "9" * 5000]))
        spots = [i for i, c in enumerate(text) if c in ",:["] or [0]
        at = draw(st.sampled_from(spots))
        return (text[:at + 1] + f" {token}" + ("," if text[at] in "[," else "") + text[at + 1:]).encode()
    at = draw(st.integers(0, len(original)))
    return original[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x80"])) + original[at:]


@st.composite
def hostile_toml(draw, original: str) -> bytes:
    how = draw(st.sampled_from(["deep", "number", "bytes"]))
    if how == "deep":
        depth = draw(st.sampled_from([65, 1_000, 100_000]) | st.integers(65, 2_000))
        kind = draw(st.sampled_from(["array", "table", "header"]))
        return {"array": "a = " + "[" * depth, "table": "a = " + "{b = " * depth,
                "header": "[" + "a." * depth + "b]\n"}[kind].encode()
    if how == "number":
        token = draw(st.sampled_from(["nan", "inf", "-inf", "+nan", "1e400", "-1e400", "9" * 5000]))
        lines = original.splitlines()
        numeric = [i for i, line in enumerate(lines)
                   if " = " in line and line.split(" = ")[1][:1].isdigit()]
        i = draw(st.sampled_from(numeric))
        key = lines[i].split(" = ")[0]
        lines[i] = f"{key} = {token}"
        return ("\n".join(lines) + "\n").encode()
    data = original.encode()
    at = draw(st.integers(0, len(data)))
    return data[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\x80"])) + data[at:]


READERS = ["release manifest", "processor manifest", "checkpoint manifest", "decision", "report",
           "ledger line", "trusted keys", "meta/info.json", "meta/ilgate.json", "groups file", "train config"]


@settings(FUZZ, max_examples=12)
@given(data=st.data())
@pytest.mark.parametrize("reader", READERS)
def test_hostile_json_in_every_reader(world, dataset, monkeypatch, tmp_path_factory, data, reader):
    w = world
    monkeypatch.chdir(w["ws"].root)
    decision = w["decision"]
    swap: dict = {}  # path -> bytes to put back
    if reader.endswith("manifest"):
        kind, ident, args = {
            "release manifest": ("datasets", w["rid"], ("verify", w["rid"])),
            "processor manifest": ("processors", "proc-0000000000000000",
                                   ("verify", "proc-0000000000000000")),
            "checkpoint manifest": ("checkpoints", "ckpt-0000000000000000",
                                    ("gate", "run", "--checkpoint", "ckpt-0000000000000000")),
        }[reader]
        target = w["ws"].manifest_path(kind, ident)
        original = target.read_bytes() if target.exists() else json.dumps(w["manifest"]).encode()
    elif reader in ("decision", "report"):
        target = decision if reader == "decision" else decision.parent / "report.json"
        original, args = target.read_bytes(), ("gate", "check", decision)
    elif reader == "ledger line":
        target, args = w["runs"].ledger, ("ladder", "status")
        original = target.read_bytes().splitlines()[0]
        monkeypatch.chdir(w["runs"].root)
    elif reader == "trusted keys":
        target = tmp_path_factory.mktemp("keys") / "keys.json"
        original, args = b'{"keys": [{"key_id": "key-0", "public_key": "AAAA"}]}', \
            ("gate", "check", decision, "--trusted-keys", target)
    elif reader in ("meta/info.json", "meta/ilgate.json"):
        target = dataset / reader
        original, args = target.read_bytes(), ("freeze-dataset", dataset)
    elif reader == "groups file":
        target = tmp_path_factory.mktemp("groups") / "groups.json"
        original, args = json.dumps({"0": {"operator": "op_a"}}).encode(), \
            ("freeze-dataset", dataset, "--groups", target)
    else:
        target = tmp_path_factory.mktemp("cfg") / "config.json"
        original = b'{"policy": {"dim_model": 16}, "train": {"steps": 2, "lr": 0.001}}'
        args = ("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff",
                "--config", target)
    doc = data.draw(hostile_json(original))
    if reader == "ledger line":  # a complete line in front of the real ones
        doc = doc.replace(b"\n", b" ") + b"\n" + target.read_bytes()
    if target.exists():
        swap[target] = target.read_bytes()
    try:
        target.write_bytes(doc)
        assert_one_line_error(invoke(*args), valid_ok=doc.count(b"-0.0") == 1)
    finally:
        for path, back in swap.items():
            path.write_bytes(back)
        if target not in swap:
            target.unlink(missing_ok=True)


@settings(FUZZ, max_examples=25)
@given(data=st.data(), command=st.sampled_from(["gate run", "train", "freeze-processor"]))
def test_hostile_toml_in_every_toml_reader(inside, data, command):
    original = default_gate_text() if command == "gate run" else "[train]\nsteps = 2\nbatch_size = 8\n"
    doc = data.draw(hostile_toml(original))
    path = inside["ws"].root / "hostile.toml"
    path.write_bytes(doc)
    args = {"gate run": ("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", path),
            "train": ("train", "--stage", "bc", "--release", "rel-ffff", "--processor", "proc-ffff",
                      "--config", path),
            "freeze-processor": ("freeze-processor", "--release", "rel-ffff", "--config", path)}[command]
    assert_one_line_error(invoke(*args))


PATH_COMMANDS = {
    "freeze-dataset": lambda p, w: ("freeze-dataset", p),
    "freeze-dataset --groups": lambda p, w: ("freeze-dataset", w["source"], "--groups", p),
    "gate check": lambda p, w: ("gate", "check", p),
    "gate check --trusted-keys": lambda p, w: ("gate", "check", w["decision"], "--trusted-keys", p),
    "gate check --junit": lambda p, w: ("gate", "check", w["decision"], "--junit", p),
    "gate run --gates": lambda p, w: ("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", p),
    "train --config": lambda p, w: ("train", "--stage", "bc", "--release", "rel-ffff", "--processor",
                                    "proc-ffff", "--config", p),
    "freeze-processor --config": lambda p, w: ("freeze-processor", "--release", "rel-ffff", "--config", p),
    "keys generate --out": lambda p, w: ("keys", "generate", "--out", p),
    "collect --out": lambda p, w: ("collect", "--task", "lift", "--episodes", "1", "--out", p),
    "--store": lambda p, w: ("freeze-dataset", w["source"], "--store", p),
}


@settings(FUZZ, max_examples=40)
@given(command=st.sampled_from(sorted(PATH_COMMANDS)), length=st.integers(256, 4000),
       where=st.sampled_from(["alone", "last", "middle"]),
       base=st.sampled_from(["/tmp", "/proc", "/sys", "."]))
def test_long_names_in_every_path(inside, command, length, where, base):
    long = "n" * length
    path = {"alone": long, "last": f"{base}/{long}", "middle": f"{base}/{long}/file.json"}[where]
    before = sorted(p.name for p in inside["ws"].manifests.rglob("*"))
    assert_one_line_error(invoke(*PATH_COMMANDS[command](path, inside)))
    assert sorted(p.name for p in inside["ws"].manifests.rglob("*")) == before
