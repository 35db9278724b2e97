"""train(init_from=...) starts from a checkpoint's verified weights (`dagger --finetune`)."""

from __future__ import annotations

import pytest
from tests.gates.timing_world import ACT_TINY, TRAIN_TINY, world

from ilgate.errors import ConfigError, IntegrityError
from ilgate.train.loop import train

pytestmark = pytest.mark.sim


def _train(w, stage="bc", init_from=None, **policy):
    return train(w.ws, stage, w.release.release_id, w.processor.processor_id,
                 {"policy": {**ACT_TINY, **policy}, "train": {**TRAIN_TINY, "steps": 4, "val_every": 2}},
                 progress=False, init_from=init_from)


def test_a_warm_start_begins_where_the_checkpoint_ended():
    w = world()
    start = w.bc.manifest  # trained 20 steps on this release (timing_world)
    fresh = _train(w)
    warm = _train(w, init_from=start.checkpoint_id)
    assert warm.checkpoint_id != fresh.checkpoint_id
    assert any(start.checkpoint_id in note and "warm-started" in note for note in warm.limitations)
    assert not any("warm-started" in note for note in fresh.limitations)
    # Step 1's loss is near where the 20-step checkpoint ended, below a fresh network's.
    first = lambda m: m.curves.train.values["loss"][0]  # noqa: E731
    last = start.curves.train.values["loss"][-1]
    assert first(warm) < first(fresh)
    assert abs(first(warm) - last) < abs(first(fresh) - last) / 2


def test_a_warm_start_needs_the_same_stage_and_network():
    w = world()
    with pytest.raises(
        ConfigError, match=f"cannot warm-start bc from {w.chunked.manifest.checkpoint_id}, a chunked"
    ):
        _train(w, init_from=w.chunked.manifest.checkpoint_id)
    with pytest.raises(ConfigError, match="its policy config differs"):
        _train(w, init_from=w.bc.manifest.checkpoint_id, dim_feedforward=48)


def test_altered_weights_are_refused(tmp_path):
    w = world()
    weights = w.ws.checkpoint_dir(w.bc.manifest.checkpoint_id) / "model.safetensors"
    original = weights.read_bytes()
    try:
        weights.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
        with pytest.raises(IntegrityError):
            _train(w, init_from=w.bc.manifest.checkpoint_id)
    finally:
        weights.write_bytes(original)
