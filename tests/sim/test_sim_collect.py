"""`collect` end to end: real Lift and Square episodes written by lerobot and read back by it."""

import json

import numpy as np
import pytest

from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.sim.collect import assignment, collect
from ilgate.sim.envs import make_env
from ilgate.sim.tasks import (ACTION_KEY, ENV_STATE_KEY, EPOCHS, PHASE_KEY, PROJECTION_KEY,
                              SENT_KEY, STATE_KEY, get_task)
from ilgate.sim.tasks.lift import LiftTask

pytestmark = pytest.mark.sim


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("ilgate/test", root=root)
    table = ds.hf_dataset.with_format("numpy")
    cols = {k: np.stack(table[k]) for k in (STATE_KEY, ENV_STATE_KEY, ACTION_KEY, SENT_KEY,
                                             PROJECTION_KEY, PHASE_KEY, "episode_index")}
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
    assert cols[STATE_KEY].shape[1:] == (16,) and cols[ENV_STATE_KEY].shape[1:] == (10,)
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
        assert ep["init_bin"] in sidecar["task_card"]["init_bins"]
    assert len({ep["groups"]["operator"] for ep in eps.values()}) == 3


def test_assignment_covers_every_operator_epoch_pair_in_nine():
    square = get_task("square")
    pairs = {(assignment(square, i)["operator"], assignment(square, i)["calibration_epoch"]) for i in range(9)}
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

    monkeypatch.setattr(LiftTask, "expert", lambda self, style, rng_seed: Broken())
    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="expert crashed"):
        collect("lift", 1, 0, out, progress=False)
    assert list(tmp_path.iterdir()) == []
