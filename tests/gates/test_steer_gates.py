"""Seed 002's steering on real scripted Lift demonstrations: the parts trained by the loop, `ilgate
steer` writing a checkpoint whose manifest and copied parts are verified on load, every bad input
refused with one `Error:` line and nothing written, and a tiny steered checkpoint through the
offline, simulation and delay_drop gates (its choices and its parts' held-out scores reported).

One workspace per module (12 scripted Lift episodes; tiny chunked, world-model and value checkpoints).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.efficacy.perturb import families
from ilgate.errors import ConfigError, IntegrityError
from ilgate.gates.runner import load_inputs, run_gates
from ilgate.policies.checkpoint import load_checkpoint, read_manifest, seal
from ilgate.train.steer import _check_parts
from ilgate.workspace import init_workspace

pytestmark = [pytest.mark.sim, pytest.mark.slow]
cli = CliRunner()
TRAIN = {"train": {"steps": 30, "batch_size": 32, "val_every": 15}}
BASE = {
    "policy": {"dim_model": 32, "n_encoder_layers": 1, "n_decoder_layers": 1, "dim_feedforward": 64},
    **TRAIN,
}
PART = {"policy": {"d_model": 32, "latent_dim": 8}, **TRAIN}

GATES = """
[ladder]
name = "steer"

[[gate]]
name = "offline"
frames = 30
trace_frames = 10

[[gate]]
name = "simulation"
episodes = 2
horizon = 40

[[gate]]
name = "delay_drop"
episodes = 1
horizon = 30
latency_steps = [0, 2]
drop_rates = [0.0]
"""


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    root = tmp_path_factory.mktemp("steer")
    ws = init_workspace(root / "ws")
    collect("lift", 12, 0, root / "lift", progress=False)
    release = freeze_dataset(ws, root / "lift")
    proc = freeze_processor(ws, release.release_id)
    ids = (release.release_id, proc.processor_id)
    base = train(ws, "chunked", *ids, config=BASE, seed=0, progress=False)
    wm = train(ws, "world_model", *ids, config=PART, seed=0, progress=False)
    value = train(ws, "value", *ids, config={"policy": {"d_model": 32}, **TRAIN}, seed=0, progress=False)
    gates = root / "gates.toml"
    gates.write_text(GATES)
    return {
        "ws": ws,
        "root": root,
        "release": release,
        "base": base,
        "wm": wm,
        "value": value,
        "gates": str(gates),
    }


def invoke(world, monkeypatch, *args):
    monkeypatch.chdir(world["ws"].root)
    return cli.invoke(app, list(args))


def steer_args(world, *extra):
    return [
        "steer",
        "--checkpoint",
        world["base"].checkpoint_id,
        "--world-model",
        world["wm"].checkpoint_id,
        "--value",
        world["value"].checkpoint_id,
        *extra,
    ]


def steer_tiny(world):
    """The module's steered checkpoint: the chunked base, 3 candidates (noise 0.3), the primitives."""
    from ilgate.train.steer import steer

    return steer(world["ws"], world["base"].checkpoint_id, world["wm"].checkpoint_id,
                 world["value"].checkpoint_id, candidates=3, noise_scale=0.3)


@pytest.fixture(scope="module")
def steered(world):
    return steer_tiny(world)


def test_the_parts_train_on_the_release_and_say_what_they_are(world):
    wm, value = world["wm"], world["value"]
    assert wm.stage == "world_model" and wm.policy_config["horizon"] == 10
    assert set(wm.curves.val.values) >= {"predict_mse", "recon_mse", "latent_mse"}
    assert value.stage == "value" and value.policy_config["target"] == "phases"
    assert value.policy_config["n_phases"] == len(world["release"].task_card.phases)
    assert any("not a policy" in x for x in wm.limitations)


def test_a_part_cannot_be_gated_alone(world, monkeypatch):
    r = invoke(
        world,
        monkeypatch,
        "gate",
        "run",
        "--checkpoint",
        world["wm"].checkpoint_id,
        "--gates",
        world["gates"],
    )
    assert r.exit_code == 1
    assert (
        "is a world_model (a steering part, not a policy): combine it with a policy with `ilgate steer`"
        in " ".join(r.stderr.split())
    )


def test_the_steered_manifest_names_and_hashes_every_part(world, steered):
    cfg = steered.policy_config
    for role in ("base", "world_model", "value"):
        part = world["base" if role == "base" else "wm" if role == "world_model" else "value"]
        assert cfg[role] == {
            "checkpoint_id": part.checkpoint_id,
            "content_digest": part.content_digest,
            "stage": part.stage,
        }
        copied = {
            f.path.removeprefix(f"{role}/"): f.sha256 for f in steered.files if f.path.startswith(f"{role}/")
        }
        assert copied == {f.path: f.sha256 for f in part.files}
    assert steered.stage == "steer" and steered.steps == 0
    assert (steered.chunk_size, steered.n_action_steps) == (
        world["base"].chunk_size,
        world["base"].n_action_steps,
    )
    assert cfg["sampler"] == "perturbed" and cfg["candidates"] == 3 and cfg["horizon"] == 10
    assert [p["name"] for p in cfg["primitive_set"]][-2:] == ["gripper_open", "gripper_close"]
    assert any("offset by Gaussian noise of 0.3 train std" in x for x in steered.limitations)
    loaded = load_checkpoint(world["ws"], steered.checkpoint_id)
    assert type(loaded.policy).__name__ == "SteeredPolicy"


def test_same_inputs_same_steered_id(world, steered):
    again = steer_tiny(world)
    assert again.checkpoint_id == steered.checkpoint_id


def test_an_altered_part_is_refused_on_load(world, steered, tmp_path):
    import shutil

    ws = world["ws"]
    folder = ws.checkpoint_dir(steered.checkpoint_id)
    weights = folder / "world_model" / "model.safetensors"
    saved = tmp_path / "w"
    shutil.copy(weights, saved)
    try:
        weights.write_bytes(weights.read_bytes()[:-8] + b"\0" * 8)
        with pytest.raises(IntegrityError, match="world_model/model.safetensors does not match its sha256"):
            load_checkpoint(ws, steered.checkpoint_id)
    finally:
        shutil.copy(saved, weights)
    load_checkpoint(ws, steered.checkpoint_id)


def forge(world, steered, cfg):
    """A resealed copy of ``steered`` with steering config ``cfg`` (its folder copied as it is)."""
    import shutil

    ws = world["ws"]
    fields = steered.model_dump(exclude={"checkpoint_id", "content_digest"})
    forged = seal({**fields, "policy_config": cfg})
    ws.manifest_path("checkpoints", forged.checkpoint_id).write_text(
        json.dumps(forged.model_dump(mode="json"))
    )
    shutil.copytree(ws.checkpoint_dir(steered.checkpoint_id), ws.checkpoint_dir(forged.checkpoint_id))
    return forged


def test_a_manifest_naming_another_part_is_refused(world, steered):
    """A resealed manifest whose config points at another world model than the copy it carries."""
    cfg = dict(steered.policy_config)
    cfg["world_model"] = {
        **cfg["world_model"],
        "checkpoint_id": world["value"].checkpoint_id,
        "content_digest": world["value"].content_digest,
    }
    forged = forge(world, steered, cfg)
    with pytest.raises(
        IntegrityError, match="its world_model manifest does not hash to the world_model it names"
    ):
        load_checkpoint(world["ws"], forged.checkpoint_id)


def test_a_config_naming_an_action_dimension_it_lacks_is_refused(world, steered):
    cfg = dict(steered.policy_config)
    cfg["primitive_set"] = [{**cfg["primitive_set"][0], "motion": {"99": 0.1}}, *cfg["primitive_set"][1:]]
    forged = forge(world, steered, cfg)
    with pytest.raises(
        IntegrityError, match="names action dimensions or a horizon its 7-dimensional actions"
    ):
        load_checkpoint(world["ws"], forged.checkpoint_id)


def test_parts_of_another_release_or_action_space_are_refused(world):
    base, wm, value = world["base"], world["wm"], world["value"]
    _check_parts(base, wm, value)
    other = wm.model_copy(update={"release_id": "rel-0000000000000000"})
    with pytest.raises(
        ConfigError, match="trained on release rel-0000000000000000.*one release and one processor"
    ):
        _check_parts(base, other, value)
    feats = wm.features.model_copy(update={"dims": {**wm.features.dims, wm.features.action_key: 6}})
    with pytest.raises(ConfigError, match="of 6 dimensions; the base acts in .* of 7"):
        _check_parts(base, wm.model_copy(update={"features": feats}), value)


@pytest.mark.parametrize(
    ("extra", "code", "message"),
    [
        (["--candidates", "0"], 2, "--candidates must be >= 1, got 0"),
        (
            ["--candidates", "4", "--primitives", "none"],
            1,
            "cannot sample: 4 candidates would be copies of one chunk; give --noise-scale S",
        ),
        (["--candidates", "1", "--primitives", "none"], 2, "leaves one candidate: nothing to steer"),
        (["--horizon", "11", "--candidates", "1"], 1, "horizon T = 11 must be <= the world model's (10)"),
        (["--primitives", "some"], 2, "--primitives must be default or none, got 'some'"),
        (["--noise-scale", "-1"], 2, "--noise-scale must be a positive number"),
    ],
)
def test_bad_steering_is_one_error_line_and_writes_nothing(world, monkeypatch, extra, code, message):
    ws = world["ws"]
    before = sorted(p.name for p in (ws.root / "manifests" / "checkpoints").iterdir())
    r = invoke(world, monkeypatch, *steer_args(world, *extra))
    assert r.exit_code == code, r.output
    lines = [x for x in r.stderr.splitlines() if x.startswith("Error:")]
    assert len(lines) == 1 and message in " ".join(r.stderr.split())
    assert sorted(p.name for p in (ws.root / "manifests" / "checkpoints").iterdir()) == before


def test_a_part_in_the_wrong_role_is_refused(world, monkeypatch):
    r = invoke(
        world,
        monkeypatch,
        "steer",
        "--checkpoint",
        world["base"].checkpoint_id,
        "--world-model",
        world["value"].checkpoint_id,
        "--value",
        world["value"].checkpoint_id,
        "--candidates",
        "1",
    )
    assert r.exit_code == 1
    assert (
        "--world-model " + world["value"].checkpoint_id + " is a value checkpoint, not a world_model"
        in r.stderr
    )


def test_the_steer_command_prints_the_checkpoint(world, monkeypatch):
    r = invoke(world, monkeypatch, *steer_args(world, "--candidates", "1", "--json"))
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["sampler"] == "single" and doc["base"] == world["base"].checkpoint_id
    assert doc["primitives"] == ["+x", "-x", "+y", "-y", "+z", "-z", "gripper_open", "gripper_close"]
    assert read_manifest(world["ws"], doc["checkpoint_id"]).stage == "steer"


def test_a_steered_checkpoint_through_the_gates(world, steered, monkeypatch):
    monkeypatch.chdir(world["ws"].root)
    inputs = load_inputs(
        world["ws"], steered.checkpoint_id, baseline=world["base"].checkpoint_id, gate_file=world["gates"]
    )
    out = run_gates(inputs, record=False, keep_going=True)
    by = {r.gate: r for r in out.results}
    sim = by["simulation"].metrics
    assert sim["steering.decisions"] == sim["policy_calls"] > 0
    chosen = sum(v for k, v in sim.items() if k.startswith("steering.chosen."))
    assert chosen == sim["steering.decisions"]
    assert sim["steering.policy_chosen_rate"] + sim["steering.primitive_chosen_rate"] == pytest.approx(1.0)
    assert 0.0 <= sim["steering.agreement_rate"] <= 1.0
    assert "steering.decisions" not in (by["simulation"].baseline_metrics or {})  # the base logs nothing
    off = by["offline"].metrics
    mse = [off[f"steering.world_model_mse.h{j}"] for j in range(1, 11)]
    assert all(np.isfinite(mse)) and 0.5 <= off["steering.value_ranking_accuracy"] <= 1.0
    assert off["steering.value_ranking_pairs"] > 100
    assert 0.0 <= off["steering.value_ranking_accuracy.within_horizon"] <= 1.0
    report = (out.report_dir / "report.md").read_text()
    assert "Steering (seed 002)" in report and "Steering parts on the test split" in report
    dd = by["delay_drop"]
    assert dd.status.value in ("pass", "fail") and "success_rate.nominal" in dd.metrics


def test_efficacy_corrupts_the_parts_of_a_steered_checkpoint_only(world, steered):
    ws = world["ws"]
    inputs = load_inputs(ws, steered.checkpoint_id, gate_file=world["gates"])
    names = [
        f.name for f in families(inputs.release, inputs.release_path, inputs.processor, {}, inputs.candidate)
    ]
    assert names[-2:] == ["world_model_scrambled", "value_inverted"]
    plain = load_inputs(ws, world["base"].checkpoint_id, gate_file=world["gates"])
    assert "value_inverted" not in [
        f.name for f in families(plain.release, plain.release_path, plain.processor, {}, plain.candidate)
    ]
    fam = dict(
        (f.name, f)
        for f in families(inputs.release, inputs.release_path, inputs.processor, {}, inputs.candidate)
    )
    level = fam["value_inverted"].levels[0]
    assert level.owner == "simulation"
    wrapped = level.wrap(inputs.candidate)
    assert wrapped.manifest.checkpoint_id == steered.checkpoint_id
    assert type(wrapped.policy.value).__name__ == "InvertedValue"
