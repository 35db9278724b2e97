"""A checkpoint from someone else is untrusted input: a crafted or damaged folder, re-sealed so
every sha256 and the id match, is refused by `gate run` with one line, and nothing it names runs.

lerobot's `PolicyProcessorPipeline.from_pretrained` imports and instantiates whatever "class" a
step of policy_preprocessor.json names; ilgate checks the step list first (policies.safe_load).
"""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import IntegrityError
from ilgate.hashing import digest_without, short_id
from ilgate.policies.checkpoint import UNHASHED, read_manifest, verify_folder
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.train.loop import train
from ilgate.workspace import init_workspace

from .crafted import edit_json, reseal, write

SPLIT = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
TINY = {"bc": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1},
        "window_bc": {"d_model": 16, "n_layers": 1, "n_heads": 2, "n_obs_steps": 3}}
OFFLINE_ONLY = '[ladder]\nname = "t"\n\n[[gate]]\nname = "offline"\nframes = 8\ntrace_frames = 4\n'


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("crafted")
    ws = init_workspace(root / "ws")
    rel = freeze_dataset(ws, write_ilgate_dataset(root / "source", n_episodes=12), FreezeOptions(split=SPLIT))
    proc = freeze_processor(ws, rel.release_id)
    ids = {stage: train(ws, stage, rel.release_id, proc.processor_id,
                        {"policy": cfg, "train": {"steps": 2, "batch_size": 8, "val_every": 2}},
                        progress=False).checkpoint_id for stage, cfg in TINY.items()}
    (ws.root / "offline.toml").write_text(OFFLINE_ONLY)
    return ws, ids


def gate_run(ws, checkpoint_id, monkeypatch):
    monkeypatch.chdir(ws.root)
    return CliRunner().invoke(app, ["gate", "run", "--checkpoint", checkpoint_id, "--gates", "offline.toml"])


def assert_refused(result, message: str) -> None:
    assert result.exit_code == 1, result.output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), \
        repr(result.exception)  # a traceback would leave the exception here
    assert "Traceback" not in result.output
    assert result.stderr.splitlines()[-1] == f"Error: {message}"


@pytest.mark.parametrize("stage", list(TINY))
def test_a_processor_step_that_names_code_is_refused_and_never_runs(world, stage, tmp_path, monkeypatch):
    ws, ids = world
    marker = tmp_path / "MARKER"
    popen = {"class": "subprocess.Popen", "config": {"args": ["touch", str(marker)]}}
    forged = reseal(ws, ids[stage], edit_json("policy_preprocessor.json", lambda d: d["steps"].append(popen)))
    manifest = read_manifest(ws, forged)  # the forgery is intact: every digest matches
    verify_folder(ws.checkpoint_dir(forged), manifest.files, forged)
    step = 4 if stage == "bc" else 2
    assert_refused(gate_run(ws, forged, monkeypatch),
                   f"checkpoint {forged} names processor step 'subprocess.Popen' which ilgate does not load "
                   f"(policy_preprocessor.json, step {step})")
    assert not marker.exists()


BAD = {
    "truncated weights": (
        write("model.safetensors", lambda b: b[:100]),
        "model.safetensors cannot be loaded (SafetensorError: Error while deserializing header: "
        "invalid header length)",
    ),
    "garbage weights": (
        write("model.safetensors", b"garbage" * 10),
        "model.safetensors cannot be loaded (SafetensorError: Error while deserializing header: "
        "header too large)",
    ),
    "broken config.json": (write("config.json", b"{broken"), "config.json is not valid JSON"),
    "config.json a list": (write("config.json", b"[1]"), "config.json is not an object"),
    "another policy type": (
        edit_json("config.json", lambda d: d.update(type="vqbet")),
        "config.json names policy type 'vqbet' which ilgate does not load",
    ),
    "a field of the wrong type": (
        edit_json("config.json", lambda d: d.update(dim_model="x")),
        "config.json cannot be loaded (DecodingError: `dim_model`: Couldn't parse 'x' into an int)",
    ),
    "an image input": (
        edit_json(
            "config.json",
            lambda d: d["input_features"].update(
                {"observation.images.top": {"type": "VISUAL", "shape": [3, 8, 8]}}
            ),
        ),
        "config.json's camera inputs ['observation.images.top'] are not the checkpoint's (none, shapes as "
        "recorded)",
    ),
    "pretrained backbone weights": (
        edit_json(
            "config.json", lambda d: d.update(pretrained_backbone_weights="ResNet18_Weights.IMAGENET1K_V1")
        ),
        "config.json asks for pretrained backbone weights or PEFT adapters, which ilgate does not load",
    ),
    "a state file outside the folder": (
        edit_json(
            "policy_postprocessor.json", lambda d: d["steps"][0].update(state_file="../../../../etc/passwd")
        ),
        "policy_postprocessor.json step 0 names state file '../../../../etc/passwd', not one ilgate writes",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_damaged_act_checkpoint_is_one_line(world, case, monkeypatch):
    ws, ids = world
    edit, message = BAD[case]
    forged = reseal(ws, ids["bc"], edit)
    result = gate_run(ws, forged, monkeypatch)
    if message.endswith("{"):  # the offending value follows, at length
        assert result.stderr.splitlines()[-1].startswith(f"Error: checkpoint {forged}: {message}")
        assert result.exit_code == 1
    else:
        assert_refused(result, f"checkpoint {forged}: {message}")


@pytest.mark.parametrize("edit, message", [
    (write("model.safetensors", b"\x00" * 16), "model.safetensors cannot be loaded (SafetensorError"),
    (edit_json("config.json", lambda d: d.pop("model")), "config.json has no 'model' object"),
    (edit_json("config.json", lambda d: d["model"].update(d_model="wide")), "config.json cannot be loaded"),
    (edit_json("config.json", lambda d: d.update(type="latent_forecast")),
     "config.json names policy type 'latent_forecast' which ilgate does not load"),
])
def test_a_damaged_window_checkpoint_is_one_line(world, edit, message, monkeypatch):
    ws, ids = world
    forged = reseal(ws, ids["window_bc"], edit)
    result = gate_run(ws, forged, monkeypatch)
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert result.stderr.splitlines()[-1].startswith(f"Error: checkpoint {forged}: {message}")


def test_a_symbolic_link_in_a_checkpoint_folder_is_refused(world, tmp_path, monkeypatch):
    ws, ids = world
    secret = tmp_path / "secret.txt"
    secret.write_text("not for a checkpoint")

    def link(folder):
        (folder / "notes.txt").symlink_to(secret)

    forged = reseal(ws, ids["bc"], link)
    assert_refused(gate_run(ws, forged, monkeypatch), f"checkpoint {forged}: notes.txt is a symbolic link")


@pytest.mark.parametrize("field, value, says", [
    ("n_action_steps", 0, "n_action_steps"),
    ("controller_rate_hz", 0.0, "controller_rate_hz"),
    ("chunk_size", 1, "chunk_size (K) must be >= n_action_steps (H_e), got 1 and 2"),
])
def test_a_resealed_manifest_with_impossible_timing_is_one_line(world, field, value, says, monkeypatch):
    # Issue 19 #6/#7: timing fields were not validated on load (controller_rate_hz = 0 was
    # accepted; n_action_steps = 0 ended in a pydantic traceback from the executor's config).
    # The forger recomputes the digest and id by hand, as an attacker would.
    ws, ids = world
    src = json.loads(ws.manifest_path("checkpoints", ids["bc"]).read_text())
    raw = {**src, field: value}
    if field == "chunk_size":
        raw["n_action_steps"] = 2
    raw["content_digest"] = digest_without(raw, *UNHASHED[raw["format"]])
    raw["checkpoint_id"] = short_id("ckpt", raw["content_digest"])
    path = ws.manifest_path("checkpoints", raw["checkpoint_id"])
    path.write_text(json.dumps(raw))
    try:
        res = gate_run(ws, raw["checkpoint_id"], monkeypatch)
        assert res.exit_code == 1 and "Traceback" not in res.output, res.output
        line = res.stderr.splitlines()[-1]
        assert line.startswith(f"Error: {path}: not a readable checkpoint manifest") and says in line, line
    finally:
        path.unlink()


def test_a_checkpoint_folder_linked_to_a_copy_outside_the_store_is_refused(world, tmp_path, monkeypatch):
    # Issue 19 #6: the store's folder for a real checkpoint replaced by a link to an identical copy
    # elsewhere (every sha256 still matches) loaded and promoted; the copy can be changed after
    # the check. Refused before anything in it is read, and the store is left as the attacker left it.
    ws, ids = world
    folder = ws.checkpoint_dir(ids["bc"])
    outside = tmp_path / "outside-copy"
    shutil.copytree(folder, outside)
    aside = folder.with_name(folder.name + ".aside")
    folder.rename(aside)
    try:
        folder.symlink_to(outside, target_is_directory=True)
        manifest = read_manifest(ws, ids["bc"])  # the manifest is intact
        with pytest.raises(IntegrityError, match="is a symbolic link to .*outside the store"):
            verify_folder(folder, manifest.files, ids["bc"])
        assert_refused(gate_run(ws, ids["bc"], monkeypatch),
                       f"checkpoint {ids['bc']}: folder {folder} is a symbolic link to {outside}, outside "
                       "the store")
        assert not any(p.name.startswith("run-") for p in (ws.root / "reports").iterdir())
    finally:
        folder.unlink()
        aside.rename(folder)


def test_a_store_whose_checkpoints_folder_is_a_link_still_loads(world, tmp_path):
    # A store moved to another disk through a link is the store: only the checkpoint's own folder
    # (or a file in it) may not lead elsewhere.
    ws, ids = world
    moved = tmp_path / "moved-store"
    moved.mkdir()
    shutil.copytree(ws.checkpoint_dir(ids["bc"]), moved / ids["bc"])
    linked = tmp_path / "store-checkpoints"
    linked.symlink_to(moved, target_is_directory=True)
    manifest = read_manifest(ws, ids["bc"])
    verify_folder(linked / ids["bc"], manifest.files, ids["bc"])
