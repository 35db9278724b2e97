"""State-only datasets train (issue 20): a LeRobot team's SO-100-style dataset, written by lerobot's
own API (six absolute joint positions in degrees, the gripper a joint, no environment state, no
camera), frozen, trained as bc, chunked, act and diffusion, and loaded back to predict chunks.

lerobot's ACT and Diffusion Policy need an environment-state or image input; ilgate feeds them the
state as both of their inputs, with one normaliser (ilgate.policies.lerobot_common)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import IntegrityError
from ilgate.policies.base import OBS_ENV_STATE, OBS_STATE
from ilgate.policies.checkpoint import load_checkpoint
from ilgate.policies.lerobot_common import check_state_copies
from ilgate.processor import freeze_processor
from ilgate.release.frames import read_frames
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.synthetic import write_so100_dataset
from ilgate.workspace import init_workspace

cli = CliRunner()
ACT_TINY = {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1,
            "n_vae_encoder_layers": 1, "latent_dim": 4}
TINY = {"bc": ACT_TINY, "chunked": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2},
        "act": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2},
        "diffusion": {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8,
                      "n_action_steps": 2, "num_inference_steps": 3}}


@pytest.fixture(scope="module")
def so100(tmp_path_factory):
    root = tmp_path_factory.mktemp("so100")
    ws = init_workspace(root / "ws")
    release = freeze_dataset(ws, write_so100_dataset(root / "source"), FreezeOptions())
    proc = freeze_processor(ws, release.release_id)
    assert release.task_card.env_state_key is None and proc.observation_keys == ["observation.state"]
    return ws, release, proc


@pytest.mark.parametrize("stage", list(TINY))
def test_a_state_only_dataset_trains_and_predicts(so100, stage, tmp_path, monkeypatch):
    ws, release, proc = so100
    monkeypatch.chdir(ws.root)
    policy = TINY[stage]
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("[policy]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in policy.items())
                   + "[train]\nsteps = 4\nbatch_size = 8\nval_every = 2\n")
    res = cli.invoke(app, ["train", "--stage", stage, "--release", release.release_id, "--processor",
                           proc.processor_id, "--config", str(cfg), "--no-progress", "--json"])
    assert res.exit_code == 0, res.output
    ckpt = json.loads(res.stdout)["checkpoint_id"]
    config = json.loads((ws.checkpoint_dir(ckpt) / "config.json").read_text())
    assert config["input_features"] == {OBS_STATE: {"type": "STATE", "shape": [6]},
                                        OBS_ENV_STATE: {"type": "ENV", "shape": [6]}}
    loaded = load_checkpoint(ws, ckpt)
    frames = read_frames(ws.release_dir(release.release_id), ["observation.state"],
                         release.split_episodes("test")[:1])
    chunk = loaded.policy.predict_chunk([{"observation.state": frames.columns["observation.state"][0]}])
    assert chunk.shape == (loaded.manifest.chunk_size, 6) and np.isfinite(chunk).all()
    # bc: K = 1; chunked and act: K = chunk_size; diffusion: K = horizon - n_obs_steps + 1 = 7.
    assert loaded.manifest.chunk_size == {"bc": 1, "diffusion": 7}.get(stage, policy.get("chunk_size"))
    # The deployed normaliser is the processor's train-split statistics of the state, for both copies.
    deployed = loaded.policy.normalization()["observation.state"]
    np.testing.assert_allclose(deployed["mean"], np.asarray(proc.stats["observation.state"].mean), rtol=1e-6)


class _Step:
    def __init__(self, stats):
        self.stats = stats


class _Pipe:
    def __init__(self, state, env):
        self.steps = [_Step({OBS_STATE: state, OBS_ENV_STATE: env})]


def test_two_copies_with_different_statistics_are_refused():
    same = {"mean": torch.zeros(6), "std": torch.ones(6)}
    check_state_copies(_Pipe(same, dict(same)), "checkpoint x")  # identical: accepted
    other = {"mean": torch.zeros(6), "std": torch.full((6,), 2.0)}
    with pytest.raises(IntegrityError, match="must normalise its two copies of the state"):
        check_state_copies(_Pipe(same, other), "checkpoint x")


def test_a_release_without_a_robot_card_is_refused_before_a_chunk_runs(so100, tmp_path, monkeypatch):
    """Frozen with no robot card, nothing says what the six numbers are (targets or deltas, units,
    which is the gripper), and every gate that runs chunks depends on it: the gate run stops before
    any chunk runs, with one Error line naming the fix, and writes no report (before issue 20: a
    dimension mismatch mid-run)."""
    ws, release, proc = so100
    monkeypatch.chdir(ws.root)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("[policy]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in ACT_TINY.items())
                   + "[train]\nsteps = 2\nbatch_size = 8\nval_every = 2\n")
    trained = cli.invoke(app, ["train", "--stage", "bc", "--release", release.release_id, "--processor",
                               proc.processor_id, "--config", str(cfg), "--no-progress", "--json"])
    ckpt = json.loads(trained.stdout)["checkpoint_id"]
    reports = sorted(p.name for p in ws.reports.iterdir())
    res = cli.invoke(app, ["gate", "run", "--checkpoint", ckpt, "--only", "offline"])
    assert res.exit_code == 1
    errors = [line for line in res.stderr.splitlines() if line.startswith("Error: ")]
    assert errors == [
        f"Error: release {release.release_id}: its actions (action, 6 dimensions, controller 'unknown') "
        "carry no robot card, so nothing says what they are (joint targets or deltas, units, which dimension "
        "is a gripper); freeze the dataset again with --robot-card FILE (README: Your own robot)"], res.stderr
    assert "Traceback" not in res.output and sorted(p.name for p in ws.reports.iterdir()) == reports
