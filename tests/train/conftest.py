"""A tiny real release + processor for the training tests (lerobot's writer, ilgate's freeze)."""

from types import SimpleNamespace

import pytest

from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.workspace import init_workspace

# One split per operator, so "train only" is checkable by episode: train = op_a.
SPLIT = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
ACT_TINY = {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1,
            "n_vae_encoder_layers": 1, "latent_dim": 4}
WINDOW_TINY = {"d_model": 16, "n_layers": 1, "n_heads": 2, "n_obs_steps": 3}
DIFFUSION_TINY = {"down_dims": [8, 16], "diffusion_step_embed_dim": 8, "n_groups": 4, "horizon": 8,
                  "n_action_steps": 2, "num_inference_steps": 3}
TINY_TRAIN = {"steps": 6, "batch_size": 8, "val_every": 3}


def tiny_config(stage: str, **train) -> dict:
    if stage in ("bc", "chunked", "act"):
        policy = dict(ACT_TINY) if stage == "bc" else {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2}
    elif stage == "diffusion":
        policy = dict(DIFFUSION_TINY)
    else:
        policy = dict(WINDOW_TINY, **({"latent_dim": 8} if stage == "latent_forecast" else {}))
    return {"policy": policy, "train": {**TINY_TRAIN, **train}}


@pytest.fixture(scope="session")
def tiny_release(tmp_path_factory):
    root = tmp_path_factory.mktemp("train_ws")
    ws = init_workspace(root)
    source = write_ilgate_dataset(root / "source", n_episodes=12)
    release = freeze_dataset(ws, source, FreezeOptions(split=SPLIT))
    proc = freeze_processor(ws, release.release_id)
    return SimpleNamespace(ws=ws, release=release, proc=proc, release_id=release.release_id,
                           processor_id=proc.processor_id, tiny_config=tiny_config)
