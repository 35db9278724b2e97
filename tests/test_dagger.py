"""`ilgate dagger`: seeds, authority, label sources, lineage, bad input, one tiny real round end to end."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate import dagger
from ilgate.cli import app
from ilgate.errors import UsageError
from ilgate.gates import GATES
from ilgate.gates.config import load_gate_file
from ilgate.gates.runner import held_out_seeds
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release
from ilgate.release.manifest import SIDECAR
from ilgate.runtime import ActionSource, Authority
from ilgate.sim.tasks import LABEL_SOURCE_KEY, LABEL_SOURCES

cli = CliRunner()
GATE_FILE = Path(__file__).parents[1] / "gates" / "ladder.toml"


# ---- seeds ------------------------------------------------------------------------------------
def _release(test_seeds=(), train_seeds=range(0, 30)):
    eps = [SimpleNamespace(seed=s, split="train") for s in train_seeds]
    eps += [SimpleNamespace(seed=s, split="test") for s in test_seeds]
    return SimpleNamespace(release_id="rel-x", episodes=eps)


def _evaluation_seeds(ladder, release, episodes):
    """Every seed a gate of this gate file rolls out on, as the runner computes them."""
    out = set()
    for cfg in ladder.gates:
        n, start = getattr(cfg.options, "episodes", None), getattr(cfg.options, "seed", None)
        if n is None or start is None:
            continue
        if episodes is not None and GATES[cfg.name].episodes_override:
            n = episodes
        out |= set(held_out_seeds(release, start, n))
    return out


@pytest.mark.parametrize("gate_episodes", [None, 100])
def test_dagger_seeds_are_disjoint_from_every_evaluation_seed_and_the_test_split(gate_episodes):
    ladder = load_gate_file(GATE_FILE)
    release = _release(test_seeds=range(30, 40))
    for round_ in (1, 2, 3):
        seeds = dagger.dagger_seeds(release, ladder, round_, 50, gate_episodes=gate_episodes)
        assert len(set(seeds)) == 50
        assert not set(seeds) & _evaluation_seeds(ladder, release, gate_episodes)
        assert not set(seeds) & {e.seed for e in release.episodes}
        # the child release (the round's seeds added) is evaluated on seeds disjoint from them too
        child = _release(test_seeds=range(30, 40), train_seeds=[*range(30), *seeds])
        assert not set(seeds) & _evaluation_seeds(ladder, child, gate_episodes)
    assert set(dagger.dagger_seeds(release, ladder, 1, 5)).isdisjoint(
        dagger.dagger_seeds(release, ladder, 2, 5)
    )


def test_a_gate_file_evaluating_where_dagger_would_roll_out_pushes_the_rollouts_aside(tmp_path):
    text = GATE_FILE.read_text().replace("seed = 1000000 ", f"seed = {dagger.DAGGER_SEED} ")
    path = tmp_path / "gates.toml"
    path.write_text(text)
    ladder = load_gate_file(path)
    release = _release()
    seeds = dagger.dagger_seeds(release, ladder, 1, 20, gate_episodes=40)
    assert not set(seeds) & _evaluation_seeds(ladder, release, 40)
    with pytest.raises(Exception, match="evaluation seeds of gate simulation"):
        dagger.check_disjoint([dagger.DAGGER_SEED], release, ladder, None)
    with pytest.raises(Exception, match="test-split placements"):
        dagger.check_disjoint([35], _release(test_seeds=[35]), ladder, None)


# ---- who drives -------------------------------------------------------------------------------
class _Scores:
    def __init__(self, scores):
        self.scores, self.i = list(scores), 0

    def score(self, states):
        self.i += 1
        return np.array([self.scores[self.i - 1]])


def _drive(scores, **opts):
    o = dagger.make_options(1, 1, **opts)
    hook = dagger.Intervention(_Scores(scores), ["s"], o, force_limit=50.0, rng=None)
    plant = SimpleNamespace(records=[], expert_action=np.ones(7),
                            expert=SimpleNamespace(phases=["a"], phase="a"))
    sent = []
    for tick in range(len(scores)):
        current = SimpleNamespace(obs={"s": np.zeros(2, np.float32)})
        who = hook.authority(tick, current, plant)
        out = SimpleNamespace(action=np.zeros(7), chunk_ids=(), source=ActionSource.WITHHELD
                              if who != Authority.AUTONOMOUS else ActionSource.CHUNK)
        sent.append(hook.send(tick, current, out, plant)[0])
    return hook, sent


def test_the_expert_takes_over_after_the_request_and_response_delay_then_recovers_and_hands_back():
    out, inside = 5.0, 0.1
    scores = [inside] * 3 + [out] * 8 + [inside] * 6 + [inside] * 3
    hook, sent = _drive(scores, request_ticks=3, response_ticks=2, recovery_ticks=4)
    # ticks 3, 4, 5 out of bound -> request at 5, authority at 7: latency 4 ticks
    assert hook.modes[:7] == ["query"] * 7 and hook.modes[7] == "takeover"
    assert hook.latencies == [4] and hook.transfers == [7]
    assert hook.modes[7:11] == ["takeover"] * 4  # until the state is back inside (tick 11)
    assert hook.modes[11:15] == ["recovery"] * 4 and hook.modes[15:] == ["query"] * 5
    assert hook.handbacks == [15]
    assert sent == [0.0] * 7 + [1.0] * 8 + [0.0] * 5  # the expert's action runs while it holds authority
    assert {m for m in hook.modes} <= set(LABEL_SOURCES) - {"demo"}


def test_beta_mixes_the_expert_in_and_zero_beta_never_does():
    hook, sent = _drive([0.1] * 400)
    assert sum(sent) == 0
    o = dagger.make_options(1, 1, beta=0.25)
    mixed = dagger.Intervention(_Scores([0.1] * 400), ["s"], o, 50.0, np.random.default_rng(0))
    plant = SimpleNamespace(
        records=[], expert_action=np.ones(7), expert=SimpleNamespace(phases=["a"], phase="a")
    )
    for t in range(400):
        cur = SimpleNamespace(obs={"s": np.zeros(2)})
        mixed.authority(t, cur, plant)
        mixed.send(
            t, cur, SimpleNamespace(action=np.zeros(7), source=ActionSource.CHUNK, chunk_ids=()), plant
        )
    assert 0.18 < np.mean(mixed.expert_sent) < 0.32 and set(mixed.modes) == {"query"}


@pytest.mark.parametrize("kwargs, message", [
    (dict(beta=1.5), "--beta must be in [0, 1], got 1.5"),
    (dict(beta=-0.1), "--beta must be in [0, 1], got -0.1"),
    (dict(rounds=0), "--rounds must be at least 1, got 0"),
])
def test_bad_options_are_usage_errors(kwargs, message):
    args = {"rounds": 1, "episodes": 1, **kwargs}
    with pytest.raises(UsageError) as e:
        dagger.make_options(**args)
    assert str(e.value) == message


# ---- real: one tiny round through the CLI -----------------------------------------------------
TINY = {"policy": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1},
        "train": {"steps": 20, "batch_size": 16, "val_every": 10}}


def _tiny_gates(path: Path) -> Path:
    text = GATE_FILE.read_text()
    text = re.sub(r"^episodes = \d+", "episodes = 1\nhorizon = 40", text, flags=re.M)
    text = re.sub(r"^frames = \d+", "frames = 16", text, flags=re.M)
    text = re.sub(r"^latency_steps = \[[^\]]*\]", "latency_steps = [0]", text, flags=re.M)
    text = re.sub(r"^drop_rates = \[[^\]]*\]", "drop_rates = [0.0]", text, flags=re.M)
    text = re.sub(r"^measure_latency = true", "measure_latency = false", text, flags=re.M)
    path.write_text(text)
    return path


def _json(*args):
    res = cli.invoke(app, [*args, "--json"])
    assert res.exit_code in (0, 3), (args, res.output)
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    import os

    root = tmp_path_factory.mktemp("dagger")
    ws = root / "ws"
    ws.mkdir()
    old = Path.cwd()
    os.chdir(ws)
    try:
        assert cli.invoke(app, ["init"]).exit_code == 0
        _json("collect", "--task", "lift", "--episodes", "6", "--seed", "0", "--out", str(root / "lift"))
        release = _json("freeze-dataset", str(root / "lift"))["release_id"]
        proc = _json("freeze-processor", "--release", release)["processor_id"]
        cfg = root / "tiny.json"
        cfg.write_text(json.dumps(TINY))
        ckpt = _json(
            "train",
            "--stage",
            "bc",
            "--release",
            release,
            "--processor",
            proc,
            "--config",
            str(cfg),
            "--no-progress",
        )["checkpoint_id"]
        gates = _tiny_gates(root / "tiny.toml")
        args = ["dagger", "--checkpoint", ckpt, "--rounds", "1", "--episodes", "2", "--beta", "0.3",
                "--gates", str(gates), "--gate-episodes", "1"]
        out = _json(*args)
        yield SimpleNamespace(
            root=root, ws=ws, release=release, proc=proc, ckpt=ckpt, gates=gates, args=args, out=out
        )
    finally:
        os.chdir(old)


@pytest.mark.sim
@pytest.mark.slow
def test_one_round_end_to_end(world):
    from ilgate.workspace import find_workspace

    out = world.out
    assert set(out["rounds"][0]) == {
        "release_id",
        "checkpoint_id",
        "run_id",
        "decision",
        "success_rate",
        "ci_low",
    }
    r = out["rounds"][0]
    assert r["decision"] in ("promote", "reject") and 0.0 <= r["success_rate"] <= 1.0
    ws = find_workspace(world.ws)
    child, root = load_release(ws, r["release_id"])
    parent, _ = load_release(ws, world.release)
    # the child release's parent link, lineage in show, and the parent's split kept
    assert child.parent == world.release and child.splits.rule == "inherited"
    shown = _json("show", r["release_id"])
    assert shown["lineage"] == [world.release] and "dagger round 1" in shown["sources"]
    for split in ("val", "test"):
        assert child.split_episodes(split) == parent.split_episodes(split)
    added = [e for e in child.episodes if e.dagger_round == 1]
    assert len(added) == 2 and all(e.split == "train" for e in added)
    assert {e.groups["calibration_epoch"] for e in added} <= {
        e.groups["calibration_epoch"] for e in parent.episodes if e.split == "train"
    }
    # label sources kept apart: demo episodes are all demo, DAgger episodes never demo
    data = read_frames(root, [LABEL_SOURCE_KEY], [e.episode_index for e in child.episodes])
    for e in child.episodes:
        src = {LABEL_SOURCES[int(v)] for v in data.episode(e.episode_index)[LABEL_SOURCE_KEY].reshape(-1)}
        if e.dagger_round is None:
            assert src == {"demo"}
        else:
            assert src and "demo" not in src and src <= {"query", "takeover", "recovery"}
    meta = json.loads((root / dagger.META).read_text())
    assert meta["seeds"] == [e.seed for e in added] and meta["beta"] == 0.3
    # DAgger seeds are none of the gates' seeds, none of the release's (test included)
    report = json.loads((world.ws / "reports" / r["run_id"] / "report.json").read_text())
    gate_seeds = {s for g in report["gates"] for s in (g.get("details") or {}).get("seeds", [])}
    assert gate_seeds and not gate_seeds & set(meta["seeds"])
    assert not set(meta["seeds"]) & {e.seed for e in parent.episodes}
    journal = json.loads(Path(out["report_path"]).read_text())
    rec = journal["rounds"][0]
    assert set(rec["wall_s"]) == {"rollout", "labelling", "write", "freeze", "train", "gates"}
    assert set(rec["signals"]) >= {
        "takeover_latency_p95_s",
        "stale_actions_after_transition",
        "novel_fraction",
        "reasons",
    }
    assert rec["signals"]["stale_actions_after_transition"] == 0
    assert rec["gain"]["pairs"] == 1  # the simulation gate's paired test against the previous checkpoint
    assert rec["episodes"] == 1  # the simulation gate's rollouts per arm (--gate-episodes)
    assert (world.ws / "reports" / out["dagger_id"] / "dagger.md").is_file()
    assert (world.ws / "reports" / out["dagger_id"] / "dagger.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_success_plot_starts_at_the_starting_checkpoint_and_bars_only_what_was_counted(monkeypatch):
    from ilgate.dagger import report
    from ilgate.dagger.records import RoundRecord

    signals = dict(
        takeovers=0,
        takeover_latency_p95_s=None,
        response_budget_s=0.5,
        stale_actions_after_transition=0,
        success_rate=0.7,
        success_rate_baseline=0.4,
        safety_events=0,
        safety_events_baseline=0,
        visited_ood_p50=None,
        visited_ood_p95=None,
        novel_fraction=None,
        reasons=(),
    )
    base = dict(parent_release_id="rel-a", release_id="rel-b", processor_id="proc-b", checkpoint_id="ckpt-b",
                run_id="run-b", decision="reject", ci_low=0.5, seeds=(1,), rollout_success_assisted=0.5,
                rollout_success_unassisted=0.4, wall_s={})
    one = RoundRecord(round=1, success_rate=0.7, frames={"query": 100, "takeover": 5, "recovery": 3},
                      signals=signals, episodes=10, **base)
    two = RoundRecord(
        round=2,
        success_rate=0.9,
        frames={"query": 50, "takeover": 0, "recovery": 0},
        signals={**signals, "success_rate": 0.9, "success_rate_baseline": 0.7},
        **base,
    )  # no episodes
    drawn = []
    monkeypatch.setattr(report, "wilson", lambda k, n: drawn.append((k, n)) or (0.0, 1.0))
    png = report.plot("ckpt-a", [one, two])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    # round 0 (the start, 4/10) and round 1 (7/10) have intervals; round 2 recorded no episode count
    assert drawn == [(4, 10), (7, 10)]


@pytest.mark.sim
@pytest.mark.slow
def test_finetune_starts_the_round_from_the_previous_weights(world):
    from ilgate.policies.checkpoint import read_manifest
    from ilgate.workspace import find_workspace

    out = _json(*world.args, "--finetune")
    assert out["dagger_id"] != world.out["dagger_id"]  # another run: its options differ
    m = read_manifest(find_workspace(world.ws), out["rounds"][0]["checkpoint_id"])
    assert m.release_id == out["rounds"][0]["release_id"] and m.stage == "bc"
    assert any(f"warm-started from {world.ckpt}" in note for note in m.limitations)
    scratch = read_manifest(find_workspace(world.ws), world.out["rounds"][0]["checkpoint_id"])
    assert not any("warm-started" in note for note in scratch.limitations)  # DAgger's rule: from scratch


@pytest.mark.sim
@pytest.mark.slow
def test_a_dagger_rung_climbs_the_ladder_on_a_child_release(world):
    from ilgate.policies.checkpoint import read_manifest
    from ilgate.workspace import find_workspace

    out = _json(
        "ladder",
        "run",
        "--release",
        world.release,
        "--processor",
        world.proc,
        "--stages",
        "bc,bc+dagger",
        "--seeds",
        "1",
        "--steps",
        "20",
        "--batch-size",
        "16",
        "--episodes",
        "1",
        "--dagger-episodes",
        "2",
        "--gates",
        str(world.gates),
        "--workers",
        "1",
    )
    ws = find_workspace(world.ws)
    report = json.loads((world.ws / "reports" / out["ladder_id"] / "ladder.json").read_text())
    assert [r["stage"] for r in report["rungs"]] == ["bc", "bc+dagger"] and report["dagger_episodes"] == 2
    base, rung = report["rungs"]
    journal = json.loads((world.ws / rung["dagger_reports"][0]).read_text())
    # the rung's checkpoint is the DAgger round's, started from the bc rung's own checkpoint
    assert journal["checkpoint_id"] == base["representative"]
    assert journal["rounds"][0]["checkpoint_id"] == rung["representative"]
    first, after = read_manifest(ws, base["representative"]), read_manifest(ws, rung["representative"])
    child, _ = load_release(ws, after.release_id)
    assert child.parent == world.release and first.release_id == world.release
    # matched: the same stage and step budget, retrained from scratch on the aggregate
    assert (
        after.stage == first.stage == "bc"
        and after.train_config["steps"] == first.train_config["steps"] == 20
    )
    assert set(rung["gate_status"]) >= {"offline", "simulation"}
    res = cli.invoke(app, ["ladder", "run", "--release", world.release, "--processor", world.proc,
                           "--stages", "bc,bc+daggr"])
    assert res.exit_code == 2 and res.stderr == (
        "Error: rung 'bc+daggr': after '+' expected steer, dagger or daggerR (R >= 1 rounds), "
        "e.g. bc+dagger2\n")


@pytest.mark.sim
@pytest.mark.slow
def test_a_rerun_resumes_from_the_journal(world):
    again = _json(*world.args)
    assert again["rounds"] == world.out["rounds"] and again["dagger_id"] == world.out["dagger_id"]


@pytest.mark.sim
@pytest.mark.slow
def test_an_interrupted_round_leaves_no_half_release_and_restarts(world, monkeypatch):
    from ilgate.workspace import find_workspace

    ws = find_workspace(world.ws)
    before = sorted(p.name for p in (world.ws / "manifests" / "datasets").iterdir())

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    opts = dagger.make_options(1, 1, 0.0, gate_episodes=1, ood_threshold=0.6)
    monkeypatch.setattr(dagger, "freeze_dataset", interrupted)
    with pytest.raises(KeyboardInterrupt):
        dagger.run_dagger(ws, world.ckpt, opts, gate_file=world.gates, progress=False)
    after = sorted(p.name for p in (world.ws / "manifests" / "datasets").iterdir())
    assert after == before  # nothing frozen
    staging = list((ws.scratch() / "dagger").glob(".*staging*"))
    assert staging == []  # the dataset was written whole (kept for the restart) or not at all
    monkeypatch.undo()
    done = dagger.run_dagger(ws, world.ckpt, opts, gate_file=world.gates, progress=False)
    assert done.rounds[0].wall_s["rollout"] == 0.0  # the written round was reused, not rolled out again
    child, root = load_release(ws, done.rounds[0].release_id)
    assert child.parent == world.release
    # with a tight bound the expert took over: its frames carry their own source, and what ran
    # on a takeover or recovery frame is the expert's label itself
    new = [e.episode_index for e in child.episodes if e.dagger_round == 1]
    data = read_frames(root, [LABEL_SOURCE_KEY, "action", "sent_action"], new)
    src = data.columns[LABEL_SOURCE_KEY].reshape(-1).astype(int)
    expert = np.isin(src, [LABEL_SOURCES.index("takeover"), LABEL_SOURCES.index("recovery")])
    assert done.rounds[0].frames["takeover"] > 0 and expert.any()
    limit = np.asarray(child.task_card.safety.max_delta)  # the projection's per-step limits
    label = np.clip(data.columns["action"][expert], -limit, limit)
    assert np.allclose(label, data.columns["sent_action"][expert], atol=1e-5)


def test_bad_dagger_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.invoke(app, ["init"]).exit_code == 0
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    res = cli.invoke(app, ["dagger", "--checkpoint", "ckpt-0000", "--rounds", "1", "--episodes", "1",
                           "--beta", "1.5"])
    assert res.exit_code == 2 and res.stderr == "Error: --beta must be in [0, 1], got 1.5\n"
    res = cli.invoke(app, ["dagger", "--checkpoint", "ckpt-0000", "--rounds", "1", "--episodes", "1"])
    assert res.exit_code == 1 and res.stderr.startswith("Error: ") and res.stderr.count("\n") == 1
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


def test_dagger_on_a_task_without_a_scripted_expert_is_refused(tmp_path, monkeypatch):
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset
    from ilgate.release.synthetic import write_ilgate_dataset
    from ilgate.train.loop import train
    from ilgate.workspace import init_workspace

    ws = init_workspace(tmp_path)
    source = write_ilgate_dataset(tmp_path / "src", n_episodes=9)
    sidecar = json.loads((source / SIDECAR).read_text())
    sidecar["task_card"].update(task="push", env_name=None)
    (source / SIDECAR).write_text(json.dumps(sidecar))
    release = freeze_dataset(ws, source)
    proc = freeze_processor(ws, release.release_id)
    ckpt = train(
        ws,
        "bc",
        release.release_id,
        proc.processor_id,
        {"policy": TINY["policy"], "train": {"steps": 2, "batch_size": 4, "val_every": 2}},
        progress=False,
    )
    monkeypatch.chdir(tmp_path)
    before = sorted(str(p) for p in (tmp_path / "reports").rglob("*"))
    res = cli.invoke(app, ["dagger", "--checkpoint", ckpt.checkpoint_id, "--rounds", "1", "--episodes", "1"])
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith("Error: dagger needs a simulated task with a scripted expert") \
        and "task 'push'" in res.stderr and res.stderr.count("\n") == 1
    assert sorted(str(p) for p in (tmp_path / "reports").rglob("*")) == before
