"""Shared test setup: offline, single-threaded, quiet."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def camera_dataset(tmp_path_factory):
    """Three short Lift episodes with one 32x32 camera (tests/camera_data.py; do not modify)."""
    from tests.camera_data import collect_camera_dataset

    return collect_camera_dataset(tmp_path_factory.mktemp("cameras") / "lift")
