"""lerobot's ALOHA simulation (gym-aloha transfer-cube): the env adapter, ACT's scripted expert, two
episodes collected through ``ilgate collect`` read back by lerobot's own dataset class (its video
decoded) and frozen, and the simulator registry that sends the gates to it."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.errors import UsageError
from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.sim import registry
from ilgate.sim.aloha.env import PHASES, AlohaSimEnv, Camera, TransferCubePhase, gym_aloha_modules
from ilgate.sim.aloha.expert import EPISODE_STEPS, scripted_targets
from ilgate.sim.cameras import CameraSpec
from ilgate.sim.tasks import ACTION_KEY, PHASE_KEY, STATE_KEY

pytestmark = pytest.mark.sim

SEED = 7
STEPS_SHOWN = 40
H, W = 48, 64  # a frame's cost is mostly fixed here; small keeps the video and the decode quick


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """Two scripted episodes (seeds 7, 8) through the CLI, in process: the fewest that freeze."""
    out = tmp_path_factory.mktemp("aloha") / "ds"
    res = CliRunner().invoke(app, ["collect", "--task", "aloha_transfer_cube", "--episodes", "2", "--seed",
                                   str(SEED), "--out", str(out), "--cameras", f"top:{H}x{W}", "--json"])
    assert res.exit_code == 0, res.output[-2000:]
    return out, json.loads(res.stdout)


@pytest.fixture(scope="module")
def env():
    e = AlohaSimEnv(camera=Camera("top", H, W))
    yield e
    e.close()


def test_the_scripted_expert_transfers_the_cube_on_a_fixed_seed(collected):
    _, result = collected
    episode = result["per_episode"][0]
    assert result["successes"] == 2, result["per_episode"]
    assert episode["final_reward"] == 4  # still held by the left gripper when the plan ends
    assert episode["frames"] == EPISODE_STEPS


def test_the_episodes_reload_in_lerobot_with_their_video_decoded(collected):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _ = collected
    ds = LeRobotDataset("ilgate/aloha_transfer_cube", root=out)
    assert len(ds) == 2 * EPISODE_STEPS
    assert ds.meta.info["features"]["observation.images.top"]["dtype"] == "video"
    frame = ds[EPISODE_STEPS // 2]
    assert tuple(frame["observation.images.top"].shape) == (3, H, W)  # lerobot decodes to (C, H, W)
    assert tuple(frame[STATE_KEY].shape) == (14,) and tuple(frame[ACTION_KEY].shape) == (14,)
    phases = [int(p) for p in ds.hf_dataset[PHASE_KEY]][:EPISODE_STEPS]  # the table only: no video decoded
    visited = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert [PHASES[p] for p in visited] == list(PHASES)  # every phase, once each, in task order

    sidecar = json.loads((out / SIDECAR).read_text())
    card = TaskCard.model_validate(sidecar["task_card"])
    assert (card.robot, card.fps, card.horizon, card.env_state_key) == ("aloha", 50, 400, None)
    assert card.observation_layout[STATE_KEY] == list(gym_aloha_modules()[0].JOINTS)
    (cam,) = card.cameras  # the same camera card and encoding record as robosuite's collections
    assert (cam.key, cam.height, cam.width) == ("observation.images.top", H, W)
    assert cam.encoding["container"] == "mp4" and cam.encoding["codec"]
    assert "observation.environment_state" not in ds.meta.info["features"]  # the card has none
    ep = sidecar["episodes"]["0"]
    assert ep["groups"] == {"operator": "scripted", "scene": "default", "object": "cube"}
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


def test_the_rollout_plant_drives_the_adapter(env):
    from ilgate.gates import plant as plant_module  # the phase owner comes from sim.registry

    plan = scripted_targets(SEED)
    plant = plant_module.SimPlant(env, SEED, task_card=env.task_card, epoch="cal0", state_key=STATE_KEY)
    shown = plant.reset()
    assert shown.phase == "approach" and shown.state.shape == (14,)
    for t in range(STEPS_SHOWN):  # the plumbing; the whole scripted episode's success is tested above
        shown = plant.step(plan.targets[t])
    assert shown.phase == "approach" and not shown.done and not plant.success
    assert len(plant.records) == STEPS_SHOWN and not any(r.projection_active for r in plant.records)
    np.testing.assert_array_equal(plant.records[-1].sent, plan.targets[STEPS_SHOWN - 1].astype(np.float32))


def test_the_collection_freezes_with_the_default_split(collected, tmp_path):
    from ilgate.release.freeze import freeze_dataset
    from ilgate.workspace import init_workspace

    out, _ = collected
    release = freeze_dataset(init_workspace(tmp_path, None), out)
    assert release.splits.rule == "random_80_10_10"  # no calibration epochs to hold out (see collect.py)
    assert len(release.split_episodes("train")) == len(release.split_episodes("test")) == 1
    assert [c.key for c in release.task_card.cameras] == ["observation.images.top"]


@pytest.mark.parametrize("extra", [["--noise", "0.1"], ["--operators", "a"], ["--controller", "osc_pose"],
                                   ["--cameras", "top,angle"]])
def test_robosuite_options_are_usage_errors_for_aloha(extra, tmp_path):
    res = CliRunner().invoke(app, ["collect", "--task", "aloha_transfer_cube", "--episodes", "1", "--out",
                                   str(tmp_path / "ds"), *extra])
    assert res.exit_code == 2, res.output
    assert res.output.count("Error:") == 1 and not (tmp_path / "ds").exists()


def test_the_registry_sends_each_task_to_its_simulator():
    from ilgate.sim.envs import SimEnv
    from ilgate.sim.tasks import StatePhase

    aloha = registry.make_env("aloha_transfer_cube", 0, horizon=5, controller="JOINT_POSITION",
                              cameras=[CameraSpec("top", H, W)])
    try:
        assert isinstance(aloha, AlohaSimEnv) and aloha.camera == Camera("top", H, W) and aloha.horizon == 5
    finally:
        aloha.close()
    lift = registry.make_env("lift", 0)
    try:
        assert isinstance(lift, SimEnv) and lift.task.name == "lift"
    finally:
        lift.close()
    assert isinstance(registry.phase_tracker("aloha_transfer_cube", PHASES), TransferCubePhase)
    assert isinstance(registry.phase_tracker("lift", ["reach"]), StatePhase)
    card = registry.task_card("aloha_transfer_cube", "JOINT_POSITION")
    assert (card.task, card.env_state_key) == ("aloha_transfer_cube", None)
    assert registry.has_simulator(card) and registry.operators("aloha_transfer_cube") == ()
    assert registry.make_expert("aloha_transfer_cube", None) is None
    with pytest.raises(UsageError, match="JOINT_POSITION"):
        registry.make_env("aloha_transfer_cube", 0, controller="OSC_POSE")
