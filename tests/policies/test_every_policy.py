"""Every registered stage (rung), at tiny sizes: train, save, reload and reproduce, act through the contract.

The same tests run for each stage in `ilgate.policies.REGISTRY`; a new stage is covered by adding
its registry line (and a tiny config below).
"""

import numpy as np
import pytest
import torch

from ilgate.errors import ConfigError
from ilgate.policies import REGISTRY
from ilgate.policies.base import Instruction, InstructionKind
from ilgate.policies.checkpoint import load_checkpoint
from ilgate.processor import freeze_processor, lerobot_stats
from ilgate.release.frames import read_frames
from ilgate.release.freeze import FreezeOptions, freeze_dataset, load_release
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.train.loop import layout_for, train
from ilgate.workspace import init_workspace

ACT_TINY = {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1,
            "n_vae_encoder_layers": 1, "latent_dim": 4}
TINY = {
    "bc": ACT_TINY,
    "chunked": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2},
    "act": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2},
    "diffusion": {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8,
                  "n_action_steps": 2, "num_inference_steps": 3},
    "window_mlp": {"d_model": 16, "n_layers": 1, "n_obs_steps": 3},
    "window_bc": {"d_model": 16, "n_layers": 1, "n_heads": 2, "n_obs_steps": 3},
    "latent_forecast": {"d_model": 16, "n_layers": 1, "n_heads": 2, "n_obs_steps": 3, "latent_dim": 8},
    "intent": {"d_model": 16, "n_layers": 1, "latent_dim": 4, "chunk_size": 4, "n_action_steps": 2,
               "n_obs_steps": 2, "traj_frames": 4, "label_fraction": 0.5},
}


def acting(policy):
    """A conditioned rung acts once told something: here, to infer its intention from the start."""
    if not policy.conditioned:
        return policy
    return policy.instructed(Instruction(InstructionKind.INITIAL_STATE))
TRAIN = {"steps": 4, "batch_size": 8, "val_every": 2}


def test_every_registered_stage_has_a_tiny_config():
    assert set(TINY) == set(REGISTRY)


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    root = tmp_path_factory.mktemp("contract_ws")
    ws = init_workspace(root)
    split = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
    rel = freeze_dataset(ws, write_ilgate_dataset(root / "source", n_episodes=12), FreezeOptions(split=split))
    return ws, rel, freeze_processor(ws, rel.release_id)


@pytest.mark.parametrize("stage", list(REGISTRY))
def test_contract(release, stage):
    ws, rel, proc = release
    manifest = train(ws, stage, rel.release_id, proc.processor_id, {"policy": TINY[stage], "train": TRAIN},
                     seed=0, progress=False, resume=False)
    assert manifest.stage == stage and len(manifest.curves.train.step) == TRAIN["steps"]
    _, root = load_release(ws, rel.release_id)
    ep = rel.split_episodes("test")[0]
    data = read_frames(root, list(proc.observation_keys), [ep])
    history = [{k: data.columns[k][t] for k in proc.observation_keys} for t in range(5)]
    A = rel.schema_[proc.action_key].shape[0]

    policy = acting(load_checkpoint(ws, manifest.checkpoint_id))
    chunk = policy.predict_chunk(history)
    assert chunk.shape == (manifest.chunk_size, A) and chunk.dtype == np.float32
    assert np.isfinite(chunk).all()
    policy.reset()
    actions = [policy.select_action(obs) for obs in history]
    assert all(a.shape == (A,) for a in actions)

    # A second load reproduces the first bit for bit, on every prefix of the history.
    again = acting(load_checkpoint(ws, manifest.checkpoint_id))
    for t in range(1, len(history) + 1):
        assert torch.equal(torch.from_numpy(policy.predict_chunk(history[:t])),
                           torch.from_numpy(again.predict_chunk(history[:t])))
    again.reset()
    assert all(torch.equal(torch.from_numpy(a), torch.from_numpy(again.select_action(o)))
               for a, o in zip(actions, history, strict=True))

    # A rung that samples (steering's candidates): seeded draws of its own distribution, the same
    # for the same seed; every other rung says it cannot.
    inner = policy.policy
    if inner.can_sample:
        draws = inner.sample_chunks(history, 3, seed=7)
        assert draws.shape == (3, manifest.chunk_size, A) and np.isfinite(draws).all()
        assert np.array_equal(draws, inner.sample_chunks(history, 3, seed=7))
        assert not np.allclose(draws[0], draws[1])
    else:
        with pytest.raises(ConfigError, match="has no sampler"):
            inner.sample_chunks(history, 3, seed=7)


@pytest.mark.parametrize("stage", list(REGISTRY))
def test_reload_reproduces_the_trained_policy(release, stage, tmp_path):
    """The in-memory policy after training and the policy saved and loaded act identically."""
    ws, rel, proc = release
    stage_def = REGISTRY[stage]
    layout = layout_for(rel, proc)
    cfg = stage_def.config(TINY[stage], layout)
    torch.manual_seed(0)
    trainable = stage_def.build(cfg, layout, lerobot_stats(proc), "cpu")
    _, root = load_release(ws, rel.release_id)
    source = trainable.batches(read_frames(root, [*proc.observation_keys, proc.action_key],
                                           rel.split_episodes("train")))
    opt = torch.optim.AdamW(trainable.module.parameters(), lr=1e-3)
    for step in range(3):
        loss, _ = trainable.loss(source.batch(torch.arange(step, step + 8)))
        opt.zero_grad()
        loss.backward()
        opt.step()
    trainable.save(tmp_path)
    live, loaded = acting(trainable.inference()), acting(stage_def.load(tmp_path, layout))
    data = read_frames(root, list(proc.observation_keys), rel.split_episodes("test")[:1])
    history = [{k: data.columns[k][t] for k in proc.observation_keys} for t in range(4)]
    for t in range(1, len(history) + 1):
        assert torch.equal(torch.from_numpy(live.predict_chunk(history[:t])),
                           torch.from_numpy(loaded.predict_chunk(history[:t])))


@pytest.mark.parametrize("stage", list(REGISTRY))
def test_same_inputs_same_checkpoint_id(release, stage):
    ws, rel, proc = release
    ids = {train(ws, stage, rel.release_id, proc.processor_id, {"policy": TINY[stage], "train": TRAIN},
                 seed=0, progress=False, resume=False).checkpoint_id for _ in range(2)}
    assert len(ids) == 1
