"""`collect` end to end: real Lift and Square episodes written by lerobot and read back by it."""

import json

import numpy as np
import pytest

from ilgate.errors import UsageError
from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.release.splits import SplitRequest, make_splits
from ilgate.sim.collect import assignment, collect, make_plan
from ilgate.sim.envs import make_env
from ilgate.sim.tasks import (
    ACTION_KEY,
    ENV_STATE_KEY,
    EPOCHS,
    LABEL_SOURCE_KEY,
    NOISE_KEY,
    PHASE_KEY,
    PROJECTION_KEY,
    SENT_KEY,
    STATE_KEY,
    get_task,
)
from ilgate.sim.tasks.lift import LiftTask

pytestmark = pytest.mark.sim


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("ilgate/test", root=root)
    table = ds.hf_dataset.with_format("numpy")
    cols = {k: np.stack(table[k]) for k in (STATE_KEY, ENV_STATE_KEY, ACTION_KEY, SENT_KEY, PROJECTION_KEY,
                                             NOISE_KEY, PHASE_KEY, LABEL_SOURCE_KEY, "episode_index")}
    sidecar = json.loads((root / SIDECAR).read_text())
    return ds, cols, sidecar


@pytest.fixture(scope="module")
def lift(tmp_path_factory):
    out = tmp_path_factory.mktemp("lift") / "ds"
    summary = collect("lift", 3, 7, out, progress=False)
    return out, summary, *_load(out)


@pytest.fixture(scope="module")
def square(tmp_path_factory):
    out = tmp_path_factory.mktemp("square") / "ds"
    summary = collect("square", 1, 0, out, progress=False)
    return out, summary, *_load(out)


def test_lift_dataset_layout(lift):
    out, summary, ds, cols, sidecar = lift
    card = TaskCard.model_validate(sidecar["task_card"])
    assert ds.meta.total_episodes == 3 and summary["frames"] == ds.meta.total_frames == len(cols[STATE_KEY])
    assert ds.meta.fps == 20
    assert cols[STATE_KEY].shape[1:] == (21,) and cols[ENV_STATE_KEY].shape[1:] == (12,)
    assert np.all(cols[LABEL_SOURCE_KEY] == 0) and np.all(cols[NOISE_KEY] == 0)  # demo, no noise
    assert cols[ACTION_KEY].shape[1:] == (7,) and cols[SENT_KEY].shape[1:] == (7,)
    assert ds.meta.features[STATE_KEY]["names"] == card.observation_layout[STATE_KEY]
    assert ds.meta.features[PHASE_KEY]["dtype"] == "int64"
    assert set(np.unique(cols[PHASE_KEY])) == set(range(len(card.phases)))  # acquire, grasp, transport
    assert summary["per_operator"] == {op: {"episodes": 1, "successes": 1, "success_rate": 1.0}
                                       for op in ("direct", "lateral", "cautious")}


def test_sidecar_groups(lift):
    _, _, _, _, sidecar = lift
    eps = sidecar["episodes"]
    assert sorted(eps) == ["0", "1", "2"]
    for i, ep in eps.items():
        assert ep["groups"] == assignment(get_task("lift"), int(i))
        assert set(ep["groups"]) == {"operator", "scene", "object", "calibration_epoch"}
        assert ep["seed"] == 7 + int(i) and isinstance(ep["success"], bool)
        assert ep["init_bin"] in sidecar["task_card"]["init_bins"] and ep["noise_sigma"] == 0.0
    assert len({ep["groups"]["operator"] for ep in eps.values()}) == 3


def test_assignment_covers_every_operator_epoch_pair_in_nine():
    square = get_task("square")
    pairs = {
        (assignment(square, i)["operator"], assignment(square, i)["calibration_epoch"]) for i in range(9)
    }
    assert len(pairs) == 9
    # Holding out one operator, one epoch and one scene leaves a dozen episodes a train part.
    held = {"operator": "direct", "calibration_epoch": EPOCHS[0], "scene": "default"}
    train = [i for i in range(12) if all(assignment(square, i)[k] != v for k, v in held.items())]
    assert train


def test_projection_is_recorded_consistently(lift):
    _, _, _, cols, sidecar = lift
    safety = sidecar["task_card"]["safety"]
    sent, proposal = cols[SENT_KEY], cols[ACTION_KEY]
    flag = cols[PROJECTION_KEY].reshape(-1)  # lerobot stores shape-(1,) features as scalars
    assert np.all(np.abs(sent) <= np.asarray(safety["max_delta"]) + 1e-6)
    differs = np.any(sent != proposal, axis=1)
    assert np.array_equal(differs, flag == 1.0)
    assert 0 < flag.sum() < len(flag)  # the fast operator's proposals are clipped, not everyone's


def test_observations_are_biased_copies_of_the_true_state(lift):
    _, _, _, cols, sidecar = lift
    ep = sidecar["episodes"]["1"]
    g = ep["groups"]
    env = make_env("lift", ep["seed"], scene=g["scene"])
    true = env.reset(seed=ep["seed"])
    env.close()
    first = np.flatnonzero(cols["episode_index"] == 1)[0]
    bias = sidecar["task_card"]["calibration_bias"][g["calibration_epoch"]]
    for key in (STATE_KEY, ENV_STATE_KEY):
        assert np.allclose(cols[key][first] - np.asarray(bias[key]), true[key], atol=1e-5)


def test_square_episode_inserts_through_every_phase(square):
    _, summary, ds, cols, sidecar = square
    assert summary["successes"] == 1 and sidecar["episodes"]["0"]["success"] is True
    phases = sidecar["task_card"]["phases"]
    assert phases == ["acquire", "grasp", "transport", "pre_contact", "insert", "release", "retreat"]
    seen = list(dict.fromkeys(cols[PHASE_KEY].reshape(-1).tolist()))
    assert seen == list(range(len(phases)))  # in order, each present
    assert 150 <= ds.meta.total_frames <= 300


def test_crash_leaves_nothing_behind(tmp_path, monkeypatch):
    class Broken:
        def reset(self, env):
            pass

        def act(self, env):
            raise RuntimeError("expert crashed")

    monkeypatch.setattr(LiftTask, "expert", lambda self, style: Broken())
    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="expert crashed"):
        collect("lift", 1, 0, out, progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("n", [12, 30, 60, 150])
def test_default_split_on_collects_assignment_keeps_val_and_data(n):
    square = get_task("square")
    groups = {i: assignment(square, i) for i in range(n)}
    m = make_splits(groups, SplitRequest())
    assert m.split_by == ["calibration_epoch"] and len(m.held_out["test"]["calibration_epoch"]) == 1
    assert m.episodes["val"], "val must be non-empty by default"
    assert len(m.excluded) <= 0.15 * n
    if len(m.episodes["val"]) >= 3:  # val is drawn round the operators: with three episodes it has all three
        assert {groups[e]["operator"] for e in m.episodes["val"]} == set(square.operators)
    for split in ("train", "test"):  # operators and scenes appear in both
        assert {groups[e]["operator"] for e in m.episodes[split]} == set(square.operators)
        assert {groups[e]["scene"] for e in m.episodes[split]} == {"default", "shifted"}
    test_epoch = m.held_out["test"]["calibration_epoch"][0]
    assert all(groups[e]["calibration_epoch"] != test_epoch for e in m.episodes["train"] + m.episodes["val"])


@pytest.mark.parametrize("n_ops, n_epochs", [(3, 3), (2, 3), (1, 3), (3, 1), (2, 2), (3, 2)])
def test_every_epoch_comes_first_and_every_pair_within_one_cycle(n_ops, n_epochs):
    square = get_task("square")
    plan = make_plan(square, square.operators[:n_ops], EPOCHS[:n_epochs])
    groups = [plan.groups(square, i) for i in range(n_ops * n_epochs)]
    assert {g["calibration_epoch"] for g in groups[:n_epochs]} == set(EPOCHS[:n_epochs])
    assert len({(g["operator"], g["calibration_epoch"]) for g in groups}) == n_ops * n_epochs


def test_plan_chooses_operators_epochs_scenes_and_refuses_unknown_names():
    lift = get_task("lift")
    plan = make_plan(lift, ["lateral", "direct"], ["cal2"], ["shifted"])
    groups = [plan.groups(lift, i) for i in range(4)]
    assert [g["operator"] for g in groups] == ["lateral", "direct", "lateral", "direct"]
    assert {g["calibration_epoch"] for g in groups} == {"cal2"} and {g["scene"] for g in groups} == {
        "shifted"
    }
    assert make_plan(lift).operators == lift.operators
    for kwargs, msg in ((dict(operators=["sloppy"]), "--operators: unknown operator 'sloppy'; choose from "
                                                     "direct, lateral, cautious"),
                        (dict(epochs=["cal7"]), "--calibration-epochs: unknown calibration epoch 'cal7'"),
                        (dict(scenes=["moon"]), "--scenes: unknown scene 'moon'"),
                        (dict(operators=[""]), "--operators needs at least one operator")):
        with pytest.raises(UsageError) as e:
            make_plan(lift, **kwargs)
        assert str(e.value).startswith(msg)


def test_bad_collect_input_writes_nothing(tmp_path):
    with pytest.raises(UsageError, match="--noise must be a non-negative"):
        collect("lift", 1, 0, tmp_path / "a", progress=False, noise=-0.1)
    with pytest.raises(UsageError, match="unknown operator 'nobody'"):
        collect("lift", 1, 0, tmp_path / "b", progress=False, operators=["nobody"])
    assert list(tmp_path.iterdir()) == []


def test_dart_perturbs_the_executed_action_and_keeps_the_clean_label(tmp_path):
    """With --noise the frames' `action` is the expert's label of the state it saw, while
    `sent_action` carries the perturbation and `noise_sigma` says noise was on."""
    out = tmp_path / "dart"
    sigma = 0.2
    summary = collect("lift", 1, 11, out, progress=False, operators=["direct"], noise=sigma)
    assert summary["noise"] == sigma
    _, cols, sidecar = _load(out)
    assert np.allclose(cols[NOISE_KEY], sigma) and sidecar["episodes"]["0"]["noise_sigma"] == sigma
    pose = cols[SENT_KEY][:, :6] - np.clip(cols[ACTION_KEY][:, :6], -0.6, 0.6)
    assert np.abs(pose).mean() > 0.05  # what ran differs from the label by the noise
    # Replay what was sent: the expert, asked at every state, gives exactly the recorded label.
    env = make_env("lift", 11, scene=sidecar["episodes"]["0"]["groups"]["scene"])
    env.reset(seed=11)
    expert = get_task("lift").make_expert("direct")
    expert.reset(env)
    for t in range(len(cols[ACTION_KEY])):
        label, _ = expert.act(env)
        assert np.allclose(label, cols[ACTION_KEY][t], atol=1e-6), t
        env.step(cols[SENT_KEY][t].astype(np.float64))
    env.close()


def test_same_collection_in_two_folders_is_one_release(tmp_path):
    """lerobot's stats.json key order follows PYTHONHASHSEED; collect writes it canonically, so
    the same task, episodes and seed collected twice (two processes, two hash seeds, two
    folders) freeze to one release id."""
    import os
    import subprocess
    import sys

    from ilgate.release.freeze import freeze_dataset
    from ilgate.workspace import init_workspace

    ids = []
    for hash_seed in ("1", "2"):
        out = tmp_path / f"data{hash_seed}"
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, "HF_HUB_OFFLINE": "1"}
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "ilgate",
                "collect",
                "--task",
                "lift",
                "--episodes",
                "3",
                "--seed",
                "5",
                "--out",
                str(out),
                "--json",
            ],
            env=env,
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        ws_root = tmp_path / f"ws{hash_seed}"
        ws_root.mkdir()
        ids.append(freeze_dataset(init_workspace(ws_root, None), out).release_id)
    assert (tmp_path / "data1/meta/stats.json").read_bytes() == (
        tmp_path / "data2/meta/stats.json"
    ).read_bytes()
    assert ids[0] == ids[1]
