"""The processor manifest: golden batch, verify, round trip, and the hand-off to lerobot."""

from __future__ import annotations

import json
import os
import shutil
import stat

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.hashing import canonical
from ilgate.processor import (
    ACTION_IS_PAD,
    action_chunk,
    freeze_processor,
    lerobot_normalization_mapping,
    lerobot_stats,
    load_processor,
    normalize,
    processor_id_for,
    read_config,
    unnormalize,
    verify_processor,
)
from ilgate.release.freeze import freeze_dataset, load_release
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.workspace import init_workspace

RUN = CliRunner()


def cli(*args):
    return RUN.invoke(app, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return write_ilgate_dataset(tmp_path_factory.mktemp("proc") / "lift", 12)


@pytest.fixture
def ws(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return init_workspace(tmp_path)


@pytest.fixture
def release_id(ws, source):
    return freeze_dataset(ws, source).release_id


def test_freeze_processor_cli_and_golden_batch(ws, release_id):
    result = cli("freeze-processor", "--release", release_id[:9], "--json")
    assert result.exit_code == 0, result.output
    pid = json.loads(result.stdout)["processor_id"]
    assert pid.startswith("proc-") and ws.manifest_path("processors", pid).is_file()
    proc = load_processor(ws, pid)
    release, _ = load_release(ws, release_id)
    assert proc.release_id == release_id and proc.processor_id == processor_id_for(proc)
    assert proc.observation_keys == ["observation.state", "observation.environment_state"]
    assert proc.action_key == "action" and set(proc.normalization.values()) == {"mean_std"}
    assert proc.stats_digest == release.stats.digest
    assert proc.stats["action"] == release.stats.features["action"]
    train = release.split_episodes("train")
    frames = proc.golden.frames
    assert [(f.episode_index, f.frame_index) for f in frames] == [
        *[(ep, 0) for ep in train[:3]], (train[0], release.episode(train[0]).length - 1)]
    last = frames[-1]
    assert last.values[ACTION_IS_PAD] == [False, True, True, True]  # past the end: padded and masked
    assert last.values["action"][1] == last.values["action"][0]  # ... repeating the last action
    assert set(last.digests) == {
        "observation.state",
        "observation.environment_state",
        "action",
        ACTION_IS_PAD,
    }
    # Same release and config: same id.
    assert freeze_processor(ws, release_id).processor_id == pid


def test_verify_processor_ok_and_on_a_changed_golden_digest(ws, release_id):
    proc = freeze_processor(ws, release_id)
    ok = cli("verify", proc.processor_id)
    assert ok.exit_code == 0 and "intact" in ok.stdout
    # A golden digest that no longer matches what the code computes (as if normalisation changed).
    frame = proc.golden.frames[0].model_copy(update={"digests": {**proc.golden.frames[0].digests,
                                                                  "observation.state": "0" * 64}})
    golden = proc.golden.model_copy(update={"frames": [frame, *proc.golden.frames[1:]]})
    forged = proc.model_copy(update={"golden": golden})
    forged = forged.model_copy(update={"processor_id": processor_id_for(forged)})
    ws.manifest_path("processors", forged.processor_id).write_text(forged.model_dump_json())
    bad = cli("verify", forged.processor_id)
    assert bad.exit_code == 1
    assert f"golden batch: episode {frame.episode_index} frame 0: observation.state differs" in bad.stdout


def test_verify_processor_fails_when_release_data_changes(ws, release_id):
    proc = freeze_processor(ws, release_id)
    first = proc.golden.frames[0]
    path = ws.release_dir(release_id) / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    state = table.column("observation.state").combine_chunks()
    x = state.flatten().to_numpy().reshape(len(state), -1).copy()
    row = int(np.flatnonzero(table.column("episode_index").to_numpy() == first.episode_index)[0])
    x[row, 0] += 0.25
    os.chmod(path, stat.S_IRUSR | stat.S_IWUSR)
    new = table.set_column(table.column_names.index("observation.state"), "observation.state",
                           pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1]))
    pq.write_table(new, path)
    problems = verify_processor(ws, proc.processor_id)
    assert any("observation.state differs (max |delta| 0.2" in p for p in problems), problems


def test_verify_processor_refuses_a_manifest_edited_in_place(ws, release_id):
    proc = freeze_processor(ws, release_id)
    path = ws.manifest_path("processors", proc.processor_id)
    data = json.loads(path.read_text())
    data["normalization"]["action"] = "identity"
    path.write_text(json.dumps(data))
    result = cli("verify", proc.processor_id)
    assert result.exit_code == 1 and "content does not match its id" in result.stdout


@pytest.mark.parametrize("mode", ["mean_std", "min_max", "identity"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_normalize_then_unnormalize_round_trips(ws, release_id, tmp_path, mode, dtype):
    config = tmp_path / "proc.toml"
    config.write_text(f'[normalization]\n"observation.state" = "{mode}"\naction = "{mode}"\n')
    result = cli("freeze-processor", "--release", release_id, "--config", config, "--json")
    assert result.exit_code == 0, result.output
    proc = load_processor(ws, json.loads(result.stdout)["processor_id"])
    assert proc.normalization["action"] == mode
    rng = np.random.default_rng(0)
    for key in ("observation.state", "action"):
        dim = len(proc.stats[key].mean)
        x = (rng.standard_normal((64, dim)) * 2 + 0.5).astype(dtype)
        z = normalize(proc, key, x)
        assert z.dtype == dtype and z.shape == x.shape
        np.testing.assert_allclose(unnormalize(proc, key, z), x, atol=1e-6, rtol=0)
        if mode == "mean_std":
            np.testing.assert_allclose(
                z, (x - np.float64(proc.stats[key].mean)) / proc.stats[key].std, atol=1e-5
            )


def test_min_max_with_a_constant_dimension_round_trips(ws, release_id, tmp_path):
    config = tmp_path / "p.json"
    config.write_text(json.dumps({"normalization": {"action": "min_max"}}))
    proc = freeze_processor(ws, release_id, read_config(config))
    st = proc.stats["action"]
    constant = st.model_copy(update={"min": [0.3] * len(st.min), "max": [0.3] * len(st.max)})
    proc = proc.model_copy(update={"stats": {**proc.stats, "action": constant}})
    x = np.random.default_rng(1).uniform(-1, 2, (32, len(st.min)))
    z = normalize(proc, "action", x)
    assert np.isfinite(z).all() and np.abs(z).max() < 4 / proc.range_floor
    np.testing.assert_allclose(unnormalize(proc, "action", z), x, atol=1e-9)
    widened = lerobot_stats(proc)["action"]
    np.testing.assert_allclose(widened["max"] - widened["min"], proc.range_floor, rtol=1e-4)


def test_lerobot_stats_match_lerobots_own_normalizer(ws, release_id):
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.processor.normalize_processor import NormalizerProcessorStep

    proc = freeze_processor(ws, release_id)
    stats = lerobot_stats(proc)
    assert set(stats) == {"observation.state", "observation.environment_state", "action"}
    for per in stats.values():
        assert set(per) == {"mean", "std", "min", "max", "q01", "q99"}
        assert all(v.dtype == np.float32 for v in per.values())
    mapping = lerobot_normalization_mapping(proc)
    assert mapping == {"STATE": "MEAN_STD", "ENV": "MEAN_STD", "ACTION": "MEAN_STD"}
    dims = {k: len(v["mean"]) for k, v in stats.items()}
    features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (dims["observation.state"],)),
        "observation.environment_state": PolicyFeature(
            FeatureType.ENV, (dims["observation.environment_state"],)
        ),
        "action": PolicyFeature(FeatureType.ACTION, (dims["action"],)),
    }
    step = NormalizerProcessorStep(
        features=features,
        stats=stats,
        norm_map={FeatureType(k): NormalizationMode(v) for k, v in mapping.items()},
    )
    rng = np.random.default_rng(0)
    obs = {k: rng.standard_normal((5, d)).astype(np.float32) for k, d in dims.items() if k != "action"}
    ours = {k: normalize(proc, k, v) for k, v in obs.items()}
    theirs = step._normalize_observation({k: torch.from_numpy(v) for k, v in obs.items()}, inverse=False)
    for k in obs:
        np.testing.assert_allclose(theirs[k].numpy(), ours[k], atol=1e-5)
    act = rng.standard_normal((5, dims["action"])).astype(np.float32)
    np.testing.assert_allclose(step._normalize_action(torch.from_numpy(act), inverse=False).numpy(),
                               normalize(proc, "action", act), atol=1e-5)


def test_action_chunk_pads_with_the_last_action():
    actions = np.arange(6, dtype=np.float32).reshape(3, 2)  # (T=3, A=2)
    chunk, pad = action_chunk(actions, 1, 4)
    assert chunk.tolist() == [[2, 3], [4, 5], [4, 5], [4, 5]] and pad.tolist() == [False, False, True, True]


def test_processor_config_errors(ws, release_id, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('colour = "red"\n')
    result = cli("freeze-processor", "--release", release_id, "--config", bad)
    assert result.exit_code == 1 and "bad.toml: colour: Extra inputs are not permitted" in result.stderr
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"normalization": {"observation.velocity": "min_max"}}))
    result = cli("freeze-processor", "--release", release_id, "--config", unknown)
    assert result.exit_code == 1 and "'observation.velocity'" in result.stderr
    assert not any(ws.manifests.joinpath("processors").iterdir())


def test_freeze_processor_refuses_a_damaged_release(ws, release_id):
    shutil.rmtree(ws.release_dir(release_id) / "meta" / "episodes")
    result = cli("freeze-processor", "--release", release_id)
    assert (
        result.exit_code == 1
        and "is damaged (missing: meta/episodes/chunk-000/file-000.parquet)" in result.stderr
    )


def test_golden_values_are_canonical(ws, release_id):
    proc = freeze_processor(ws, release_id)
    assert proc.golden.frames[0].values == canonical(proc.golden.frames[0].values)
