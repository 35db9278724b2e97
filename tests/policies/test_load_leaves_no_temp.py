"""Loading a checkpoint leaves nothing in the temp folder.

lerobot's ``PreTrainedConfig.from_pretrained`` writes the config to a
``NamedTemporaryFile(delete=False)`` and never removes it, so every load used to leave one
``tmp*.json`` behind (a gate run loads each checkpoint once per worker; a test suite thousands
of times). ilgate parses the checked config itself from a folder it removes.
"""

from __future__ import annotations

import tempfile

from ilgate.policies.checkpoint import load_checkpoint
from tests.gates.timing_world import world


def test_loading_an_act_checkpoint_leaves_no_temp_file(tmp_path, monkeypatch):
    w = world()
    private = tmp_path / "tmp"
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))
    for loaded in (w.bc, w.chunked, w.ensembled):
        again = load_checkpoint(w.ws, loaded.manifest.checkpoint_id)
        assert again.manifest.checkpoint_id == loaded.manifest.checkpoint_id
    assert sorted(p.name for p in private.iterdir()) == []


def test_the_parsed_config_is_the_one_trained(tmp_path):
    w = world()
    again = load_checkpoint(w.ws, w.chunked.manifest.checkpoint_id)
    cfg = again.policy.policy.config
    assert (cfg.chunk_size, cfg.n_action_steps, cfg.dim_model) == (4, 2, 16)
