"""A damaged training state (state.json, its tensor file, done.json) on resume is one line through
the CLI — `re-run with --fresh` — never a traceback; --fresh then trains."""

from __future__ import annotations

import hashlib
import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.policies.checkpoint import read_manifest
from ilgate.train.loop import train

SEED = 7  # a run of its own: the session's other tests never resume it
TOML = """[policy]
dim_model = 16
n_heads = 2
dim_feedforward = 32
n_encoder_layers = 1
n_vae_encoder_layers = 1
latent_dim = 4

[train]
steps = 6
batch_size = 8
val_every = 3
"""


def _interrupted_run(r):
    """Leave the saved state of an interrupted run (step 2 of 6); return its folder."""
    def stop(step, losses):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(r.ws, "bc", r.release_id, r.processor_id, r.tiny_config("bc"), seed=SEED, progress=False,
              resume=False, save_every=2, callback=stop)
    (state,) = [p for p in (r.ws.store / "tmp" / "train").glob("*/state.json")
                if json.loads(p.read_text())["inputs"]["seed"] == SEED]
    return state.parent


def _done_file(r):
    """done.json of this module's finished run (the others' belong to other seeds)."""
    for done in (r.ws.store / "tmp" / "train").glob("*/done.json"):
        try:
            if read_manifest(r.ws, json.loads(done.read_text())["checkpoint_id"]).seed == SEED:
                return done
        except (ValueError, KeyError, TypeError):
            continue  # a file another case damaged
    raise AssertionError("no finished run of this seed")


def _cli_train(r, monkeypatch, tmp_path, *extra):
    (tmp_path / "tiny.toml").write_text(TOML)
    monkeypatch.chdir(r.ws.root)
    return CliRunner().invoke(
        app,
        [
            "train",
            "--stage",
            "bc",
            "--release",
            r.release_id,
            "--processor",
            r.processor_id,
            "--seed",
            str(SEED),
            "--config",
            str(tmp_path / "tiny.toml"),
            "--no-progress",
            *extra,
        ],
    )


def _set(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def _retensor(run_dir):
    meta = json.loads((run_dir / "state.json").read_text())
    tensors = run_dir / meta["tensors"]
    tensors.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")  # a valid, empty safetensors file
    meta["tensors_sha256"] = hashlib.sha256(tensors.read_bytes()).hexdigest()
    (run_dir / "state.json").write_text(json.dumps(meta))


CASES = {
    "not JSON": (lambda d: (d / "state.json").write_text("{not json"), "is unreadable ("),
    "a list": (lambda d: (d / "state.json").write_text("[]"), "is unreadable ("),
    "no tensor file named": (lambda d: _set(d / "state.json", lambda m: m.pop("tensors")), "is unreadable ("),
    "a tensor file outside": (
        lambda d: _set(d / "state.json", lambda m: m.update(tensors="../../x")),
        "is unreadable (it names tensor file '../../x')",
    ),
    "curves of the wrong shape": (
        lambda d: _set(d / "state.json", lambda m: m.update(curves="x")),
        "is unreadable (curves must hold train and val",
    ),
    "a step that is not a number": (
        lambda d: _set(d / "state.json", lambda m: m.update(step="2")),
        "is unreadable (step must be a non-negative integer, got '2')",
    ),
    "an altered tensor file": (
        lambda d: next(d.glob("tensors-*")).write_bytes(b"x"),
        "is missing or altered",
    ),
    "tensors that do not fit": (_retensor, "does not fit this run ("),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_damaged_state_on_resume_is_one_line(tiny_release, monkeypatch, tmp_path, case):
    damage, fragment = CASES[case]
    run_dir = _interrupted_run(tiny_release)
    damage(run_dir)
    result = _cli_train(tiny_release, monkeypatch, tmp_path)
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.stderr.startswith("Error: training state ") and result.stderr.count("\n") == 1, (
        result.stderr
    )
    assert fragment in result.stderr and result.stderr.endswith("re-run with --fresh to start over\n")
    assert _cli_train(tiny_release, monkeypatch, tmp_path, "--fresh").exit_code == 0


@pytest.mark.parametrize(
    "content", ["[]", '"ckpt"', '{"checkpoint_id": 5}', '{"checkpoint_id": "../x"}', "{"]
)
def test_a_damaged_done_file_trains_again(tiny_release, monkeypatch, tmp_path, content):
    assert _cli_train(tiny_release, monkeypatch, tmp_path).exit_code == 0
    done = _done_file(tiny_release)
    done.write_text(content)
    result = _cli_train(tiny_release, monkeypatch, tmp_path)
    assert result.exit_code == 0, result.output
    assert json.loads(done.read_text())["checkpoint_id"] == result.stdout.strip()
