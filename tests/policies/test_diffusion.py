"""The diffusion rung: lerobot's DiffusionPolicy trained through `ilgate train`, its windows, its timing
contract, its seeded sampling and its config rules (the contract every rung obeys is in
test_every_policy.py, the state-only case in tests/train/test_state_only.py)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import ConfigError
from ilgate.policies import REGISTRY
from ilgate.policies.base import ACTION, ACTION_IS_PAD, OBS_ENV_STATE, OBS_STATE
from ilgate.policies.checkpoint import load_checkpoint
from ilgate.policies.diffusion import OBS_STATE_IS_PAD, DiffusionInference
from ilgate.processor import freeze_processor, lerobot_stats
from ilgate.release.frames import read_frames
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.train.loop import layout_for
from ilgate.workspace import init_workspace

TINY = {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8, "n_obs_steps": 2,
        "n_action_steps": 3, "num_inference_steps": 3}
K = 8 - 2 + 1  # horizon - n_obs_steps + 1
STAGE = REGISTRY["diffusion"]


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("diffusion_ws")
    ws = init_workspace(root)
    split = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
    rel = freeze_dataset(ws, write_ilgate_dataset(root / "source", n_episodes=12), FreezeOptions(split=split))
    proc = freeze_processor(ws, rel.release_id)
    return ws, rel, proc, layout_for(rel, proc)


@pytest.fixture(scope="module")
def trained(release, tmp_path_factory):
    """`ilgate train --stage diffusion` in-process, as a user runs it."""
    ws, rel, proc, _ = release
    cfg = tmp_path_factory.mktemp("cfg") / "tiny.toml"
    cfg.write_text("[policy]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in TINY.items())
                   + "[train]\nval_every = 2\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ws.root)
        res = CliRunner().invoke(app, ["train", "--stage", "diffusion", "--release", rel.release_id,
                                       "--processor", proc.processor_id, "--config", str(cfg), "--steps", "4",
                                       "--batch-size", "8", "--no-progress", "--json"])
    assert res.exit_code == 0, res.output
    return load_checkpoint(ws, json.loads(res.stdout)["checkpoint_id"])


def _history(release, n=6):
    ws, rel, proc, _ = release
    data = read_frames(ws.release_dir(rel.release_id), list(proc.observation_keys),
                       rel.split_episodes("test")[:1])
    return [{k: data.columns[k][t] for k in proc.observation_keys} for t in range(n)]


def test_the_manifest_records_the_timing_contract(trained, release):
    m = trained.manifest
    assert (m.stage, m.family, m.steps) == ("diffusion", "lerobot.diffusion", 4)
    assert (m.n_obs_steps, m.chunk_size, m.n_action_steps) == (2, K, 3)
    assert m.aggregation == "none" and m.aggregation_weight is None
    assert m.request_rate_hz == pytest.approx(m.controller_rate_hz / 3)
    assert m.policy_config["clip_sample_range"] is None  # the processor normalises the action mean_std
    assert any("3 DDIM steps" in note for note in m.limitations)
    assert m.curves.val.step == [2, 4] and len(m.curves.train.values["loss"]) == 4
    cfg = trained.policy.policy.config  # lerobot's own config, as loaded from the folder
    assert (cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps, cfg.num_inference_steps) == (8, 2, 3, 3)
    assert (cfg.noise_scheduler_type, cfg.clip_sample, list(cfg.down_dims)) == ("DDIM", False, [8, 16])


def test_a_chunk_is_a_function_of_the_window_the_network_sees(trained, release):
    history = _history(release)
    policy = trained.policy
    chunk = policy.predict_chunk(history)
    assert chunk.shape == (K, 7) and chunk.dtype == np.float32 and np.isfinite(chunk).all()
    # Only the last n_obs_steps observations count; the calls in between change nothing.
    policy.predict_chunk(history[:3])
    assert np.array_equal(policy.predict_chunk(history[-2:]), chunk)
    # Before the episode has n_obs_steps observations the first one repeats (lerobot's queues at reset).
    assert np.array_equal(policy.predict_chunk(history[:1]), policy.predict_chunk([history[0], history[0]]))
    # A reload reproduces it bit for bit; another noise seed gives another sample.
    again = load_checkpoint(release[0], trained.manifest.checkpoint_id)
    assert np.array_equal(again.predict_chunk(history), chunk)
    other = DiffusionInference(policy.policy, policy.pre, policy.post, policy.layout, seed=1)
    assert not np.allclose(other.predict_chunk(history), chunk)


def test_select_action_executes_n_action_steps_of_each_chunk(trained, release):
    history = _history(release, 7)
    policy = trained.policy
    policy.reset()
    actions = np.stack([policy.select_action(obs) for obs in history])  # (7, A)
    # Requests at ticks 0, 3 and 6 (H_e = 3), each executing the first H_e rows of its chunk.
    expected = np.concatenate([policy.predict_chunk(history[:t + 1])[:3] for t in (0, 3, 6)])[:7]
    assert np.array_equal(actions, expected)


def test_inference_leaves_the_global_rng_alone(trained, release):
    history = _history(release)
    torch.manual_seed(123)
    state = torch.get_rng_state()
    trained.predict_chunk(history)
    assert torch.equal(torch.get_rng_state(), state)


def test_training_batches_are_lerobots_windows(release):
    ws, rel, proc, layout = release
    cfg = STAGE.config(TINY, layout)
    torch.manual_seed(0)
    trainable = STAGE.build(cfg, layout, lerobot_stats(proc), "cpu")
    data = read_frames(ws.release_dir(rel.release_id), [*proc.observation_keys, proc.action_key],
                       rel.split_episodes("train")[:2])
    source = trainable.batches(data)
    start, second = int(data.starts[1]), int(data.starts[1]) + 1  # an episode's first two frames
    last = int(data.starts[1] + data.lengths[1] - 1)
    batch = source.batch(torch.tensor([start, second, last]))
    ds, de, a = (layout.dims[k] for k in (layout.state_key, layout.env_state_key, layout.action_key))
    assert batch[OBS_STATE].shape == (3, 2, ds) and batch[OBS_ENV_STATE].shape == (3, 2, de)
    assert batch[ACTION].shape == (3, 8, a) and batch[ACTION_IS_PAD].shape == (3, 8)
    stats = lerobot_stats(proc)[OBS_STATE]
    state = (data.columns["observation.state"] - stats["mean"]) / stats["std"]  # (N, Ds) normalised
    # At the episode's first frame the window repeats it and flags the repeat; the action window
    # starts one tick before it (t - (n_obs_steps - 1)), padded there and past the episode's end.
    np.testing.assert_allclose(batch[OBS_STATE][0].numpy(), state[[start, start]], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch[OBS_STATE][1].numpy(), state[[start, second]], rtol=1e-5, atol=1e-6)
    assert batch[OBS_STATE_IS_PAD].tolist() == [[True, False], [False, False], [False, False]]
    assert batch[ACTION_IS_PAD][0].tolist() == [True] + [False] * 7
    assert batch[ACTION_IS_PAD][2].tolist() == [False, False] + [True] * 6
    # The validation loss draws the same noise every time; a training step draws new noise.
    trainable.module.eval()
    assert trainable.loss(batch)[1] == trainable.loss(batch)[1]
    trainable.module.train()
    assert trainable.loss(batch)[1] != trainable.loss(batch)[1]


def test_ddpm_sampling_is_seeded_too(release):
    """DDPM adds noise at every denoising step: it comes from the same seeded generator."""
    ws, rel, proc, layout = release
    cfg = STAGE.config({**TINY, "noise_scheduler_type": "DDPM", "num_inference_steps": 5}, layout)
    torch.manual_seed(0)
    policy = STAGE.build(cfg, layout, lerobot_stats(proc), "cpu").inference()
    history = _history(release)
    first = policy.predict_chunk(history)
    torch.manual_seed(99)  # the global RNG plays no part
    assert np.array_equal(policy.predict_chunk(history), first) and np.isfinite(first).all()


def test_clip_follows_the_action_normalisation(release):
    layout = release[3]
    assert STAGE.config({}, layout).clip_sample_range is None
    min_max = dataclasses.replace(layout,
                                  normalization={**layout.normalization, layout.action_key: "min_max"})
    assert STAGE.config({}, min_max).clip_sample_range == 1.0
    assert STAGE.config({"clip_sample_range": 3.0}, min_max).clip_sample_range == 3.0


@pytest.mark.parametrize("overrides, message", [
    ({"horizon": 8, "n_obs_steps": 2, "n_action_steps": 8},
     "n_action_steps must be <= horizon - n_obs_steps + 1 (the actions predicted from the newest observation "
     "on), got n_action_steps=8 with horizon=8 and n_obs_steps=2"),
    ({"horizon": 10},
     "horizon must be a multiple of 2 ** len(down_dims) = 4 (the U-Net halves it per level), got horizon=10 "
     "and down_dims=[64, 128]"),
    ({"horizon": 4, "n_obs_steps": 5, "down_dims": [8]},
     "horizon must be >= n_obs_steps, got horizon=4 and n_obs_steps=5"),
    ({"down_dims": [12, 24]},
     "n_groups must divide every down_dims width, got n_groups=8 and down_dims=[12, 24]"),
    ({"num_inference_steps": 200}, "num_inference_steps must be <= num_train_timesteps, got 200 and 100"),
    ({"chunk_size": 10}, "stage 'diffusion' has no policy field(s) chunk_size"),
])
def test_bad_configs_are_refused_naming_the_values(release, overrides, message):
    with pytest.raises(ConfigError) as err:
        STAGE.config(overrides, release[3])
    assert message in str(err.value)


def test_a_bad_config_is_one_error_line_from_the_cli(release, tmp_path, monkeypatch):
    ws, rel, proc, _ = release
    monkeypatch.chdir(ws.root)
    bad = tmp_path / "bad.toml"
    bad.write_text("[policy]\nhorizon = 8\nn_action_steps = 8\n")
    res = CliRunner().invoke(app, ["train", "--stage", "diffusion", "--release", rel.release_id,
                                   "--processor", proc.processor_id, "--config", str(bad), "--no-progress"])
    assert res.exit_code == 1
    errors = [line for line in res.stderr.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1 and errors[0].startswith("Error: stage 'diffusion': ")
    assert "got n_action_steps=8 with horizon=8 and n_obs_steps=2" in res.stderr
    assert "Traceback" not in res.output
