"""The training loop: determinism, resume, train split only, the statistics hand-off, integrity."""

import json
import pickle

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from ilgate.errors import ConfigError, IntegrityError
from ilgate.policies import REGISTRY
from ilgate.policies.checkpoint import load_checkpoint, read_manifest
from ilgate.processor import lerobot_stats
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release
from ilgate.train import fit as fit_loop
from ilgate.train import loop
from ilgate.train.loop import train


def _train(r, stage="act", config=None, **kw):
    kw.setdefault("resume", False)
    return train(r.ws, stage, r.release_id, r.processor_id, config or r.tiny_config(stage), seed=0,
                 progress=False, **kw)


def test_same_inputs_give_the_same_checkpoint_id(tiny_release):
    a = _train(tiny_release)
    b = _train(tiny_release)
    assert a.checkpoint_id == b.checkpoint_id
    assert a.curves == b.curves
    other_seed = train(tiny_release.ws, "act", tiny_release.release_id, tiny_release.processor_id,
                       tiny_release.tiny_config("act"), seed=1, progress=False, resume=False)
    assert other_seed.checkpoint_id != a.checkpoint_id


def test_manifest_records_the_run(tiny_release):
    m = _train(tiny_release, "chunked")
    assert m.release_id == tiny_release.release_id and m.processor_id == tiny_release.processor_id
    assert (m.stage, m.n_obs_steps, m.chunk_size, m.n_action_steps) == ("chunked", 1, 4, 2)
    assert m.controller_rate_hz == 20.0 and m.request_rate_hz == 10.0 and m.aggregation == "none"
    assert m.train_config["steps"] == 6 and m.policy_config["use_vae"] is False
    assert m.curves.train.step == [1, 2, 3, 4, 5, 6] and m.curves.val.step == [3, 6]
    assert set(m.curves.train.values) == {"loss", "l1_loss"}
    assert {f.path for f in m.files} >= {"config.json", "model.safetensors", "policy_preprocessor.json",
                                         "policy_postprocessor.json"}
    assert m.code_commit and m.dependencies_digest and m.key_versions["lerobot"] == "0.6.1"
    saved = json.loads(tiny_release.ws.manifest_path("checkpoints", m.checkpoint_id).read_text())
    assert "wall_time_s" in saved["measurements"]


def test_act_records_reconstruction_and_kl_separately(tiny_release):
    m = _train(tiny_release, "act")
    assert set(m.curves.train.values) == {"loss", "l1_loss", "kld_loss"}
    kw = m.policy_config["kl_weight"]
    for total, l1, kl in zip(
        *(m.curves.train.values[k] for k in ("loss", "l1_loss", "kld_loss")), strict=True
    ):
        assert total == pytest.approx(l1 + kw * kl, rel=1e-5)


@pytest.mark.parametrize("stage", ["act", "diffusion", "latent_forecast"])
def test_resume_after_interruption_ends_with_the_same_id(tiny_release, stage):
    reference = _train(tiny_release, stage)

    def stop_at_5(step, losses):
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _train(tiny_release, stage, save_every=2, callback=stop_at_5)
    resumed = _train(tiny_release, stage, resume=True)
    assert resumed.checkpoint_id == reference.checkpoint_id
    saved = json.loads(tiny_release.ws.manifest_path("checkpoints", resumed.checkpoint_id).read_text())
    assert saved["curves"] == json.loads(json.dumps(reference.model_dump(mode="json")["curves"]))
    # A finished run is not trained again.
    again = _train(tiny_release, stage, resume=True, callback=lambda *_: pytest.fail("retrained"))
    assert again.checkpoint_id == reference.checkpoint_id


def test_resumed_session_reports_where_it_started(tiny_release, monkeypatch):
    written = []
    real = loop.write_checkpoint
    monkeypatch.setattr(loop, "write_checkpoint", lambda ws, p, f: written.append(f) or real(ws, p, f))

    def stop_at_3(step, losses):
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _train(tiny_release, "bc", save_every=2, callback=stop_at_3)
    _train(tiny_release, "bc", resume=True)
    assert written[-1]["measurements"].resumed_from_step == 2


def test_only_the_train_split_is_sampled(tiny_release, monkeypatch):
    release, _ = load_release(tiny_release.ws, tiny_release.release_id)
    requested = []
    real = loop.read_frames
    monkeypatch.setattr(loop, "read_frames",
                        lambda root, cols, eps: requested.append(sorted(eps)) or real(root, cols, eps))
    sampled = []
    real_sampler = fit_loop.EpochSampler

    class Spy(real_sampler):
        def indices(self, step):
            idx = super().indices(step)
            sampled.append((self.n, idx))
            return idx

    monkeypatch.setattr(fit_loop, "EpochSampler", Spy)  # fit draws the batches
    _train(tiny_release, "bc")
    train_eps, val_eps = release.split_episodes("train"), release.split_episodes("val")
    assert requested == [sorted(train_eps), sorted(val_eps)]  # test episodes are never read
    n_train = sum(release.episode(e).length for e in train_eps)
    assert all(n == n_train and int(idx.max()) < n_train for n, idx in sampled)
    assert not set(release.split_episodes("test")) & set(train_eps)


def test_policy_normalises_with_the_processor_train_stats_not_meta_stats(tiny_release):
    m = _train(tiny_release, "bc")
    folder = tiny_release.ws.checkpoint_dir(m.checkpoint_id)
    saved = load_file(folder / "policy_preprocessor_step_3_normalizer_processor.safetensors")
    ours = lerobot_stats(tiny_release.proc)
    for name in ("observation.state", "observation.environment_state", "action"):
        assert np.array_equal(saved[f"{name}.mean"], ours[name]["mean"])
        assert np.array_equal(saved[f"{name}.std"], ours[name]["std"])
    _, root = load_release(tiny_release.ws, tiny_release.release_id)
    all_episodes = json.loads((root / "meta" / "stats.json").read_text())
    assert not np.allclose(saved["observation.state.mean"], all_episodes["observation.state"]["mean"])


def test_tampered_checkpoint_is_refused(tiny_release):
    m = _train(tiny_release, "bc")
    folder = tiny_release.ws.checkpoint_dir(m.checkpoint_id)
    weights = folder / "model.safetensors"
    original = weights.read_bytes()
    try:
        weights.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
        with pytest.raises(IntegrityError, match="model.safetensors"):
            load_checkpoint(tiny_release.ws, m.checkpoint_id)
    finally:
        weights.write_bytes(original)
    extra = folder / "notes.txt"
    extra.write_text("hi")
    try:
        with pytest.raises(IntegrityError, match="notes.txt"):
            load_checkpoint(tiny_release.ws, m.checkpoint_id)
    finally:
        extra.unlink()
    path = tiny_release.ws.manifest_path("checkpoints", m.checkpoint_id)
    text = path.read_text()
    try:
        path.write_text(text.replace('"seed": 0', '"seed": 7'))
        with pytest.raises(IntegrityError, match="altered"):
            read_manifest(tiny_release.ws, m.checkpoint_id)
    finally:
        path.write_text(text)
    load_checkpoint(tiny_release.ws, m.checkpoint_id)  # intact again


def test_no_pickle_on_the_load_path(tiny_release, monkeypatch):
    m = _train(tiny_release, "act")

    def refuse(*a, **k):
        raise AssertionError("unpickling on the load path")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    load_checkpoint(tiny_release.ws, m.checkpoint_id).predict_chunk([_obs(tiny_release)])


@pytest.mark.parametrize("config, message", [
    ({"policy": {"chunk_size": 10}}, "stage 'bc' fixes chunk_size=1, got 10"),
    ({"policy": {"no_such": 1}}, "no policy field"),
    ({"train": {"lr": -1}}, "train.lr"),
    ({"train": {"nope": 1}}, "unknown train field"),
    ({"model": {}}, "unknown section"),
])
def test_bad_configs_name_the_problem(tiny_release, config, message):
    with pytest.raises(ConfigError, match=message):
        _train(tiny_release, "bc", config=config)


def test_act_rejects_ensembling_with_a_queue(tiny_release):
    with pytest.raises(ConfigError, match="temporal_ensemble_coeff requires n_action_steps=1"):
        _train(tiny_release, "act", config={"policy": {"temporal_ensemble_coeff": 0.01, "n_action_steps": 2}})


def test_temporal_ensembling_is_recorded_and_acts(tiny_release):
    cfg = tiny_release.tiny_config("act")
    cfg["policy"].update(n_action_steps=1, temporal_ensemble_coeff=0.01)
    m = _train(tiny_release, "act", config=cfg)
    assert (m.aggregation, m.aggregation_weight, m.request_rate_hz) == ("temporal_ensemble", 0.01, 20.0)
    policy = load_checkpoint(tiny_release.ws, m.checkpoint_id)
    assert policy.select_action(_obs(tiny_release)).shape == (7,)


def _obs(r, shift=0.0):
    dims = {k: r.release.schema_[k].shape[0] for k in r.proc.observation_keys}
    return {k: np.full(d, 0.1 + shift, np.float32) for k, d in dims.items()}


@pytest.mark.parametrize("stage", ["bc", "window_bc"])
def test_lerobot_processors_reproduce_the_processor_golden_batch(tiny_release, stage):
    """The hand-off: lerobot's normaliser, fed lerobot_stats(proc), gives the processor's golden values."""
    r = tiny_release
    stage_def = REGISTRY[stage]
    layout = loop.layout_for(r.release, r.proc)
    policy_cfg = stage_def.config(r.tiny_config(stage)["policy"], layout)
    trainable = stage_def.build(policy_cfg, layout, lerobot_stats(r.proc), "cpu")
    _, root = load_release(r.ws, r.release_id)
    for golden in r.proc.golden.frames:
        data = read_frames(root, list(layout.observation_keys), [golden.episode_index])
        raw = {layout.lerobot_name(k): torch.from_numpy(data.columns[k][golden.frame_index])
               for k in layout.observation_keys}
        norm = trainable.pre(raw)
        for key in layout.observation_keys:
            got = norm[layout.lerobot_name(key)].reshape(-1).numpy()
            assert np.allclose(got, np.asarray(golden.values[key], np.float32), atol=1e-5), key


def test_act_latent_can_be_set_for_the_sensitivity_report(tiny_release):
    m = _train(tiny_release, "act")
    policy = load_checkpoint(tiny_release.ws, m.checkpoint_id).policy
    history = [_obs(tiny_release)]
    zero = np.zeros(m.policy_config["latent_dim"], np.float32)
    assert np.array_equal(policy.predict_chunk_with_latent(history, zero), policy.predict_chunk(history))
    sampled = policy.predict_chunk_with_latent(history, np.random.default_rng(0).standard_normal(len(zero)))
    assert sampled.shape == (m.chunk_size, 7) and not np.array_equal(sampled, policy.predict_chunk(history))
    assert np.array_equal(policy.predict_chunk(history), load_checkpoint(tiny_release.ws, m.checkpoint_id)
                          .predict_chunk(history))  # the hook is gone afterwards
