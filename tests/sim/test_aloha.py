"""lerobot's ALOHA simulation (gym-aloha transfer-cube): the env adapter, ACT's scripted expert, and
one collected episode read back by lerobot's own dataset class (its video decoded)."""

import json

import numpy as np
import pytest

from ilgate.errors import UsageError
from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.sim.aloha.collect import collect
from ilgate.sim.aloha.env import PHASES, AlohaSimEnv, Camera, TransferCubePhase, gym_aloha_modules
from ilgate.sim.aloha.expert import EPISODE_STEPS, scripted_targets
from ilgate.sim.tasks import ACTION_KEY, PHASE_KEY, STATE_KEY

pytestmark = pytest.mark.sim

SEED = 7
STEPS_SHOWN = 40
H, W = 48, 64  # a frame's cost is mostly fixed here; small keeps the video and the decode quick


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("aloha") / "ds"
    result = collect(1, SEED, out, camera=Camera("top", H, W))
    return out, result


@pytest.fixture(scope="module")
def env():
    e = AlohaSimEnv(camera=Camera("top", H, W))
    yield e
    e.close()


def test_the_scripted_expert_transfers_the_cube_on_a_fixed_seed(collected):
    _, result = collected
    (episode,) = result["per_episode"]
    assert result["successes"] == 1, episode
    assert episode["final_reward"] == 4  # still held by the left gripper when the plan ends
    assert episode["frames"] == EPISODE_STEPS


def test_one_episode_reloads_in_lerobot_with_its_video_decoded(collected):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _ = collected
    ds = LeRobotDataset("ilgate/aloha_transfer_cube", root=out)
    assert len(ds) == EPISODE_STEPS
    assert ds.meta.info["features"]["observation.images.top"]["dtype"] == "video"
    frame = ds[EPISODE_STEPS // 2]
    assert tuple(frame["observation.images.top"].shape) == (3, H, W)  # lerobot decodes to (C, H, W)
    assert tuple(frame[STATE_KEY].shape) == (14,) and tuple(frame[ACTION_KEY].shape) == (14,)
    phases = [int(p) for p in ds.hf_dataset[PHASE_KEY]]  # the table only: no video decoded
    visited = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert [PHASES[p] for p in visited] == list(PHASES)  # every phase, once each, in task order

    sidecar = json.loads((out / SIDECAR).read_text())
    card = TaskCard.model_validate(sidecar["task_card"])
    assert (card.robot, card.fps, card.horizon, card.env_state_key) == ("aloha", 50, 400, None)
    assert card.observation_layout[STATE_KEY] == list(gym_aloha_modules()[0].JOINTS)
    ep = sidecar["episodes"]["0"]
    assert ep["groups"] == {"operator": "scripted", "calibration_epoch": "cal0", "scene": "default",
                            "object": "cube"}
    assert (ep["seed"], ep["success"]) == (SEED, True) and ep["init_bin"] in card.init_bins


def test_reset_places_the_cube_by_the_seed(env):
    utils = gym_aloha_modules()[2]
    env.reset(3)
    first = env.box_pose()
    env.step(env.command_in_force())  # move on, then come back: the seed alone decides
    env.reset(4)
    other = env.box_pose()
    obs = env.reset(3)
    np.testing.assert_array_equal(env.box_pose(), first)
    np.testing.assert_allclose(first, utils.sample_box_pose(3))
    assert not np.allclose(other[:2], first[:2])
    assert obs[STATE_KEY].dtype == np.float32 and obs[STATE_KEY].shape == (14,)
    image = obs["observation.images.top"]
    assert image.dtype == np.uint8 and image.shape == (H, W, 3)


def test_step_holds_the_start_pose_and_reports_the_rollout_fields(env):
    env.reset(0)
    hold = env.command_in_force()
    assert hold.shape == (14,)
    r = env.step(hold)
    assert not r.projection_active and not r.success and not r.done
    np.testing.assert_array_equal(r.sent_action, hold.astype(np.float32))
    assert r.contact_force >= 0.0
    assert TransferCubePhase(env.task_card.phases).phase(env) == "approach"
    far = hold.copy()
    far[1] += 1.0  # a 1 rad jump of the left shoulder in one step is cut to the card's bound
    r = env.step(far)
    assert r.projection_active and abs(float(r.sent_action[1]) - float(env.obs[STATE_KEY][1])) < 1.0


def test_the_plan_starts_where_the_arms_are(env):
    plan = scripted_targets(0)
    env.reset(0)
    arms = np.r_[0:6, 7:13]  # the grippers start closed in the plan (ACT), at gym-aloha's start opening here
    np.testing.assert_allclose(plan.targets[0][arms], env.command_in_force()[arms], atol=1e-4)
    assert plan.ik_error < 5e-3  # m
    assert np.abs(np.diff(plan.targets, axis=0)).max() < env.task_card.safety.max_delta[0]  # no IK jumps


@pytest.mark.parametrize("height, width", [(0, 64), (48, -1), (48, 0)])
def test_a_non_positive_size_is_a_usage_error(height, width):
    with pytest.raises(UsageError, match="positive number of pixels"):
        Camera("top", height, width)


def test_an_unknown_camera_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown camera 'wrist_cam'.*top"):
        AlohaSimEnv(camera=Camera("wrist_cam", H, W))


def test_a_frame_larger_than_the_offscreen_buffer_is_a_usage_error():
    with pytest.raises(UsageError, match="offscreen buffer"):
        AlohaSimEnv(camera=Camera("top", 960, 1280))


def test_a_wrong_action_shape_is_a_usage_error(env):
    env.reset(0)
    with pytest.raises(UsageError, match="14 joint targets"):
        env.step(np.zeros(7))


def test_the_rollout_plant_drives_the_adapter(env, monkeypatch):
    # gates.plant.SimPlant looks the phase owner up in ilgate.sim.tasks by the card's task name;
    # until transfer-cube is registered there (integration), the lookup is pointed at it here.
    from types import SimpleNamespace

    from ilgate.gates import plant as plant_module

    task = SimpleNamespace(phase_tracker=lambda phases: TransferCubePhase(phases))
    monkeypatch.setattr(plant_module, "get_task", lambda name: task)
    plan = scripted_targets(SEED)
    plant = plant_module.SimPlant(env, SEED, task_card=env.task_card, epoch="cal0", state_key=STATE_KEY)
    shown = plant.reset()
    assert shown.phase == "approach" and shown.state.shape == (14,)
    for t in range(STEPS_SHOWN):  # the plumbing; the whole scripted episode's success is tested above
        shown = plant.step(plan.targets[t])
    assert shown.phase == "approach" and not shown.done and not plant.success
    assert len(plant.records) == STEPS_SHOWN and not any(r.projection_active for r in plant.records)
    np.testing.assert_array_equal(plant.records[-1].sent, plan.targets[STEPS_SHOWN - 1].astype(np.float32))
