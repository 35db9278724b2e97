"""A conditioned (intent) checkpoint through the gates, on real scripted Lift demonstrations:
the gate file's [instruction], the steerability measurement and its classifier, and every bad
instruction refused with one `Error:` line before a rollout.

One workspace per module (12 scripted Lift episodes, one tiny intent checkpoint).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates.runner import load_inputs, run_gates
from ilgate.gates.steerability import StyleClassifier, fit_styles, steerability, trajectory_features
from ilgate.release.freeze import load_release
from ilgate.sim import registry
from ilgate.workspace import init_workspace

pytestmark = [pytest.mark.sim, pytest.mark.slow]
cli = CliRunner()
TINY = {"policy": {"d_model": 32, "n_layers": 1, "latent_dim": 4, "traj_frames": 8, "label_fraction": 1.0},
        "train": {"steps": 20, "batch_size": 16, "val_every": 10}}

GATES = """
[ladder]
name = "intent"

[[gate]]
name = "offline"
frames = 30
trace_frames = 10

[[gate]]
name = "simulation"
episodes = 2
horizon = 30
steer_episodes = 1
{instruction}
"""


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train

    root = tmp_path_factory.mktemp("intent")
    ws = init_workspace(root / "ws")
    collect("lift", 12, 0, root / "lift", progress=False)
    release = freeze_dataset(ws, root / "lift")
    proc = freeze_processor(ws, release.release_id)
    ckpt = train(ws, "intent", release.release_id, proc.processor_id, config=TINY, seed=0, progress=False)

    def gate_file(name: str, instruction: str) -> str:
        path = root / f"{name}.toml"
        path.write_text(GATES.format(instruction=instruction))
        return str(path)

    return {"ws": ws, "root": root, "release": release, "ckpt": ckpt, "gate_file": gate_file}


def run(world, gate_file: str, monkeypatch):
    monkeypatch.chdir(world["ws"].root)
    return cli.invoke(app, ["gate", "run", "--checkpoint", world["ckpt"].checkpoint_id, "--gates", gate_file,
                            "--json"])


def test_the_checkpoint_learned_every_train_operator(world):
    rel = world["release"]
    train_ops = {ep.groups["operator"] for ep in rel.episodes if ep.split == "train"}
    assert tuple(sorted(train_ops)) == tuple(world["ckpt"].policy_config["labels"])
    assert len(world["ckpt"].policy_config["labelled"]) == len(rel.split_episodes("train"))


def test_each_scripted_style_is_classified_as_itself(world):
    """The steerability metric on the scripted experts themselves, told each style in turn: a
    perfectly steerable 'policy' follows every instruction."""
    rel = world["release"]
    _, root = load_release(world["ws"], rel.release_id)
    styles = fit_styles(rel, root, rel.task_card.action_key, "operator")
    assert styles.classifier.labels == ("cautious", "direct", "lateral")
    assert styles.held_out["episodes"] == len(rel.split_episodes("val")) + len(rel.split_episodes("test"))
    assert styles.held_out["accuracy"] == 1.0

    def experts(jobs):
        rows = []
        for style, _, seed in jobs:
            env = registry.make_env("lift", seed)
            expert = registry.make_expert("lift", style)
            env.reset(seed)
            expert.reset(env)
            actions, success = [], False
            for _ in range(env.horizon):
                a, _ = expert.act(env)
                actions.append(a)
                r = env.step(a)
                success = success or bool(r.success)
                if r.done:
                    break
            rows.append({"success": success, "features": trajectory_features(np.array(actions)).tolist()})
        return rows

    class Told:
        def labels(self):
            return ("cautious", "direct", "lateral")

    metrics, details = steerability(Told(), styles, [5_000, 5_001], experts)
    assert metrics["steerability.followed_rate"] == 1.0
    assert all(details["per_label"][s]["followed"] == 2 for s in Told().labels())
    assert metrics["steerability.chance"] == pytest.approx(1 / 3)
    assert details["verdict"].startswith("follows")


def test_a_rollout_that_ignores_its_instruction_is_reported_as_such():
    clf = StyleClassifier.fit(np.array([[0.0], [0.1], [1.0], [1.1]]), ["a", "a", "b", "b"])
    assert clf.predict(np.array([[0.05], [1.05]])) == ["a", "b"]

    class Told:
        def labels(self):
            return ("a", "b")

    styles = type("S", (), {"classifier": clf, "group": "operator", "train_episodes": 4,
                            "held_out": {"accuracy": 1.0}})()
    same = [{"success": True, "features": [0.0]}]  # whatever it is told, it does 'a'
    metrics, details = steerability(Told(), styles, list(range(8)), lambda jobs: same * len(jobs))
    assert metrics["steerability.followed_rate"] == 0.5 and metrics["steerability.followed_rate.b"] == 0.0
    assert metrics["steerability.success_rate.b"] == 1.0  # it succeeds while ignoring its instruction
    assert details["verdict"].startswith("ignores")


def test_a_label_instruction_runs_every_gate_and_reports_steerability(world):
    path = world["gate_file"]("direct", '[instruction]\nlabel = "direct"\n')
    result = run_gates(load_inputs(world["ws"], world["ckpt"].checkpoint_id, gate_file=path))
    sim = next(r for r in result.results if r.gate == "simulation")
    assert sim.details["instruction"] == "label 'direct'"
    steer = sim.details["steerability"]
    assert set(steer["per_label"]) == {"cautious", "direct", "lateral"}
    assert all(p["n"] == 1 for p in steer["per_label"].values())
    assert sim.metrics["steerability.labels"] == 3
    assert 0.0 <= sim.metrics["steerability.followed_rate"] <= 1.0
    report = json.loads((result.report_dir / "report.json").read_text())
    assert report["ladder"]["instruction"] == {"label": "direct", "reference_episode": None,
                                               "reference_release": None, "initial_state": False}
    assert "Steerability" in (result.report_dir / "report.md").read_text()


def test_a_reference_demonstration_of_the_release_instructs(world):
    episode = world["release"].split_episodes("val")[0]
    path = world["gate_file"]("ref", f"[instruction]\nreference_episode = {episode}\n")
    inputs = load_inputs(world["ws"], world["ckpt"].checkpoint_id, gate_file=path)
    assert inputs.candidate.instruction_source() == (f"reference demonstration: episode {episode} of the "
                                                     f"checkpoint's release ({world['release'].release_id}, "
                                                     "val split)")
    features = inputs.candidate.manifest.features
    obs = {k: np.zeros(d, np.float32) for k, d in features.dims.items() if k != features.action_key}
    assert inputs.candidate.predict_chunk([obs]).shape[0] == 10


@pytest.mark.parametrize(("instruction", "message"), [
    ("", "is a conditioned rung (intent): the gate file must name its [instruction]"),
    ('[instruction]\nlabel = "sideways"\n', "'sideways' is not one this checkpoint learned"),
    ('[instruction]\nreference_episode = 3\nreference_release = "rel-0123456789abcdef"\n',
     "must come from the checkpoint's own release"),
    ("[instruction]\nreference_episode = 9999\n", "reference_episode 9999 is not an episode of release"),
    ('[instruction]\nlabel = "direct"\ninitial_state = true\n', "give exactly one of label"),
])
def test_a_bad_instruction_is_one_error_line_before_any_rollout(world, instruction, message, monkeypatch):
    reports = world["ws"].root / "reports"
    before = sorted(p.name for p in reports.iterdir()) if reports.is_dir() else []
    res = run(world, world["gate_file"]("bad", instruction), monkeypatch)
    assert res.exit_code == 1, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], res.stderr
    assert (sorted(p.name for p in reports.iterdir()) if reports.is_dir() else []) == before


def test_a_label_fraction_outside_0_1_is_an_error_at_train(world, tmp_path, monkeypatch):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[policy]\nlabel_fraction = 1.5\n")
    rel, proc = world["release"].release_id, world["ckpt"].processor_id
    monkeypatch.chdir(world["ws"].root)
    res = cli.invoke(app, ["train", "--stage", "intent", "--release", rel, "--processor", proc, "--config",
                           str(cfg), "--no-progress"])
    assert res.exit_code == 1
    assert res.stderr.startswith("Error: ") and "label_fraction" in res.stderr
    assert len(res.stderr.splitlines()) == 1


def test_label_fraction_on_the_command_line(world, monkeypatch):
    rel, proc = world["release"].release_id, world["ckpt"].processor_id
    monkeypatch.chdir(world["ws"].root)
    base = ["train", "--release", rel, "--processor", proc, "--no-progress", "--steps", "2", "--json"]
    res = cli.invoke(app, [*base, "--stage", "chunked", "--label-fraction", "0.5"])
    assert res.exit_code == 2
    assert "--label-fraction is an option of stages that learn from labels" in res.stderr
    res = cli.invoke(app, [*base, "--stage", "intent", "--label-fraction", "0"])
    assert res.exit_code == 1 and res.stderr.startswith("Error: ") and "label_fraction" in res.stderr
    res = cli.invoke(app, [*base, "--stage", "intent", "--label-fraction", "0.25"])
    assert res.exit_code == 0, res.output
    from ilgate.policies.checkpoint import read_manifest

    m = read_manifest(world["ws"], json.loads(res.stdout)["checkpoint_id"])
    assert m.policy_config["label_fraction"] == 0.25
    n_train = len(world["release"].split_episodes("train"))
    assert len(m.policy_config["labelled"]) == max(1, round(0.25 * n_train))


def test_a_ladder_with_a_conditioned_rung_needs_an_instruction_before_it_trains(world, monkeypatch):
    ws, rel, proc = world["ws"], world["release"].release_id, world["ckpt"].processor_id
    before = sorted(p.name for p in (ws.root / "manifests" / "checkpoints").iterdir())
    monkeypatch.chdir(ws.root)
    res = cli.invoke(app, ["ladder", "run", "--release", rel, "--processor", proc, "--stages",
                           "chunked,intent", "--seeds", "1", "--steps", "2"])
    assert res.exit_code == 1
    assert res.stderr.startswith("Error: rung(s) intent act on an instruction: the gate file")
    assert sorted(p.name for p in (ws.root / "manifests" / "checkpoints").iterdir()) == before


def test_dagger_on_a_conditioned_rung_is_refused_before_it_trains(world, monkeypatch):
    ws, rel, proc = world["ws"], world["release"].release_id, world["ckpt"].processor_id
    monkeypatch.chdir(ws.root)
    res = cli.invoke(app, ["ladder", "run", "--release", rel, "--processor", proc, "--stages",
                           "intent+dagger", "--seeds", "1", "--steps", "2"])
    assert res.exit_code == 2
    assert "intent+dagger: DAgger rounds of a conditioned rung are not supported" in res.stderr
