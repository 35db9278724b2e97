"""Where training runs: the device rule (auto | cpu | cuda) and data parallel through accelerate."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import ConfigError
from ilgate.policies.checkpoint import load_checkpoint, read_manifest
from ilgate.train import devices
from ilgate.train.config import train_config
from ilgate.train.loop import train

NO_GPU = pytest.mark.skipif(devices.cuda_available(), reason="needs a machine without a CUDA device")


def _config_file(path: Path, r, **train_fields) -> Path:
    policy = {**r.tiny_config("bc")["policy"], "dropout": 0.0}  # no noise: replicas comparable step by step
    lines = ["[policy]", *(f"{k} = {json.dumps(v)}" for k, v in policy.items()),
             "[train]", *(f"{k} = {json.dumps(v)}" for k, v in train_fields.items())]
    path.write_text("\n".join(lines) + "\n")
    return path


def _train_args(r, cfg: Path, *extra: str) -> list[str]:
    return ["train", "--stage", "bc", "--release", r.release_id, "--processor", r.processor_id,
            "--config", str(cfg), "--no-progress", "--json", *extra]


# ---- the device rule ---------------------------------------------------------------------------
def test_auto_is_cuda_only_when_torch_sees_one(monkeypatch):
    monkeypatch.setattr(devices, "cuda_available", lambda: True)
    assert devices.resolve_device("auto") == "cuda" and devices.resolve_device("cuda") == "cuda"
    monkeypatch.setattr(devices, "cuda_available", lambda: False)
    assert devices.resolve_device("auto") == "cpu" and devices.resolve_device("cpu") == "cpu"
    with pytest.raises(ConfigError, match="torch sees no CUDA device"):
        devices.resolve_device("cuda")
    with pytest.raises(ConfigError, match="train.device must be one of auto, cpu, cuda, got 'tpu'"):
        train_config({"device": "tpu"}, {})
    assert train_config({}, {}).device == "cpu"  # the default is auto


@NO_GPU
def test_cuda_without_a_gpu_is_one_error_line(tiny_release, tmp_path, monkeypatch):
    monkeypatch.chdir(tiny_release.ws.root)
    cfg = _config_file(tmp_path / "tiny.toml", tiny_release, steps=2, batch_size=8)
    result = CliRunner().invoke(app, _train_args(tiny_release, cfg, "--device", "cuda"))
    assert result.exit_code == 1, result.output
    assert result.stderr.startswith("Error: --device is 'cuda' but torch sees no CUDA device here")
    assert result.stderr.count("\n") == 1 and result.stdout == ""
    in_config = _config_file(tmp_path / "cuda.toml", tiny_release, steps=2, batch_size=8, device="cuda")
    result = CliRunner().invoke(app, _train_args(tiny_release, in_config))
    assert result.exit_code == 1 and result.stderr.startswith("Error: train.device is 'cuda'"), result.output


def test_an_unknown_device_is_a_usage_error(tiny_release, tmp_path, monkeypatch):
    monkeypatch.chdir(tiny_release.ws.root)
    cfg = _config_file(tmp_path / "tiny.toml", tiny_release, steps=2, batch_size=8)
    result = CliRunner().invoke(app, _train_args(tiny_release, cfg, "--device", "gpu"))
    assert result.exit_code == 2, result.output
    assert result.stderr.strip() == "Error: --device must be one of auto, cpu, cuda, got 'gpu'"


def test_the_manifest_records_the_device_that_ran(tiny_release, tmp_path, monkeypatch):
    monkeypatch.chdir(tiny_release.ws.root)
    cfg = _config_file(tmp_path / "tiny.toml", tiny_release, steps=2, batch_size=8)
    result = CliRunner().invoke(app, _train_args(tiny_release, cfg, "--device", "auto"))
    assert result.exit_code == 0, result.output
    m = read_manifest(tiny_release.ws, json.loads(result.stdout)["checkpoint_id"])
    assert m.device == ("cuda" if devices.cuda_available() else "cpu") == m.train_config["device"]
    assert m.world_size == 1


def test_a_batch_that_does_not_split_evenly_is_refused(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "3")
    with pytest.raises(ConfigError, match="batch_size must be a multiple of the world size .* got 8 and 3"):
        devices.replicas("cpu", 8)


# ---- data parallel: two CPU processes over gloo ------------------------------------------------
@pytest.mark.slow
def _free_port() -> int:
    """A TCP port nothing listens on now: a fixed one collides with another run on this machine
    (a second test session, a CI clone), and the rendezvous store aborts both processes."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_through_accelerate_make_a_loadable_checkpoint(tiny_release, tmp_path):
    r = tiny_release
    cfg = _config_file(tmp_path / "dp.toml", r, steps=4, batch_size=8, val_every=2, device="cpu")
    accelerate = Path(sys.executable).with_name("accelerate")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    env.pop("WORLD_SIZE", None)
    launched = subprocess.run(
        [str(accelerate), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
         "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(_free_port()),
         "-m", "ilgate", *_train_args(r, cfg, "--fresh")],
        cwd=r.ws.root, env=env, capture_output=True, text=True, timeout=540)
    assert launched.returncode == 0, launched.stderr[-3000:]
    lines = [line for line in launched.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 1, launched.stdout  # rank 0 alone prints
    dp = read_manifest(r.ws, json.loads(lines[0])["checkpoint_id"])
    assert dp.world_size == 2 and dp.device == "cpu"
    assert any("data-parallel on 2 replicas" in note for note in dp.limitations)

    policy = load_checkpoint(r.ws, dp.checkpoint_id)  # loadable like any other checkpoint
    assert policy.manifest.checkpoint_id == dp.checkpoint_id

    # The same global batches: step 1 is the same loss to rounding, and the averaged gradient
    # keeps the next steps close; not the same bits, and not the same id.
    single = train(r.ws, "bc", r.release_id, r.processor_id,
                   {"policy": {**r.tiny_config("bc")["policy"], "dropout": 0.0},
                    "train": {"steps": 4, "batch_size": 8, "val_every": 2, "device": "cpu"}},
                   progress=False, resume=False)
    assert single.world_size == 1 and single.checkpoint_id != dp.checkpoint_id
    one, two = single.curves.train.values["loss"], dp.curves.train.values["loss"]
    assert two[0] == pytest.approx(one[0], rel=1e-5)
    assert two == pytest.approx(one, rel=1e-3)
    assert dp.curves.val.step == single.curves.val.step == [2, 4]
    assert dp.curves.val.values["loss"] == pytest.approx(single.curves.val.values["loss"], rel=1e-3)
