"""A tiny real release for the window study: lerobot-written, frozen with a val and a test split
(one operator each), its processor frozen."""

from types import SimpleNamespace

import pytest

from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.workspace import init_workspace

SPLIT = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
TINY = {"d_model": 16, "n_layers": 1, "n_heads": 2, "latent_dim": 8}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    ws = init_workspace(root / "ws")
    release = freeze_dataset(ws, write_ilgate_dataset(root / "src", 12), FreezeOptions(split=SPLIT))
    proc = freeze_processor(ws, release.release_id)
    return SimpleNamespace(root=root, ws=ws, release=release, proc=proc)
