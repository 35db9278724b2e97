"""SimEnv, projection, bias and experts against the real simulator (a few steps each)."""

import numpy as np
import pytest

from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard
from ilgate.sim import tasks
from ilgate.sim.envs import apply_bias, make_env
from ilgate.sim.projection import Projection

pytestmark = pytest.mark.sim

SAFETY = SafetyCard(workspace_lo=[-0.1, -0.1, 0.8], workspace_hi=[0.1, 0.1, 1.0],
                    max_delta=[0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 1.0], contact_force_limit=100.0)


def test_projection_clips_to_step_limits_and_box():
    project = Projection(SAFETY)
    inside = np.array([0.0, 0.0, 0.9])
    sent, active = project(np.array([0.1, -0.1, 0.2, 0.1, 0.0, -0.1, 1.0]), inside)
    assert not active and np.allclose(sent, [0.1, -0.1, 0.2, 0.1, 0.0, -0.1, 1.0])
    sent, active = project(np.array([0.9, -0.9, 0.0, 0.5, 0.0, 0.0, 1.0]), inside)
    assert active and np.allclose(sent, [0.5, -0.5, 0.0, 0.2, 0.0, 0.0, 1.0])
    # 1 cm below the top face: a 0.4 (2 cm) upward step is cut to the face (0.2 = 1 cm).
    sent, active = project(np.array([0.0, 0.0, 0.4, 0, 0, 0, 0]), np.array([0.0, 0.0, 0.99]))
    assert active and sent[2] == pytest.approx(0.2, abs=1e-5)
    # Already outside: no further outward motion, inward allowed.
    sent, _ = project(np.array([0.3, -0.3, 0, 0, 0, 0, 0]), np.array([0.12, 0.0, 0.9]))
    assert sent[0] == 0.0 and sent[1] == pytest.approx(-0.3)
    sent, active = project(np.array([np.nan, 0, 0, 0, 0, 0, 0]), inside)
    assert active and np.all(np.isfinite(sent))


def test_unknown_names_are_usage_errors():
    with pytest.raises(UsageError, match="unknown task 'stack'"):
        tasks.get_task("stack")
    with pytest.raises(UsageError, match="unknown operator"):
        tasks.get_task("lift").make_expert("nobody")
    with pytest.raises(UsageError, match="unknown calibration epoch"):
        apply_bias({}, tasks.get_task("lift").task_card(), "cal9")


def test_task_cards_are_complete():
    for task in tasks.TASKS.values():
        card = task.task_card()
        assert card.env_name and card.horizon and card.safety is not None
        assert len(card.action_names) == 7 and card.action_semantics == "proposal"
        n_env = 12 + len(task.extra_names())
        assert len(card.observation_layout[card.state_key]) == 21
        assert len(card.observation_layout[card.env_state_key]) == n_env
        for key, names in card.observation_layout.items():  # every field has its unit
            assert len(card.observation_units[key]) == len(names)
        assert (
            card.observation_units[card.state_key][card.observation_layout[card.state_key].index("eef_vel.x")]
            == "m/s, world frame"
        )
        assert card.label_sources == ["demo", "query", "takeover", "recovery"]
        for epoch, per in card.calibration_bias.items():
            assert len(per[card.state_key]) == 21 and len(per[card.env_state_key]) == n_env
            assert any(per[card.state_key]), epoch
        assert len(task.operators) >= 3


@pytest.fixture(scope="module")
def lift_env():
    env = make_env("lift", 3)
    yield env
    env.close()


def test_reset_is_a_function_of_the_seed(lift_env):
    a = lift_env.reset(seed=3)
    b = lift_env.reset(seed=4)
    c = lift_env.reset(seed=3)
    for key in a:
        assert np.array_equal(a[key], c[key])
    assert not np.array_equal(a[tasks.ENV_STATE_KEY], b[tasks.ENV_STATE_KEY])
    assert lift_env.init_bin in lift_env.task_card.init_bins


def test_bias_is_added_to_observed_only(lift_env):
    card = lift_env.task_card
    true = lift_env.reset(seed=3)
    observed = apply_bias(true, card, "cal1")
    for key in (card.state_key, card.env_state_key):
        assert np.allclose(observed[key] - true[key], card.calibration_bias["cal1"][key], atol=1e-6)
    # The simulator state is untouched: the eef position in `true` is the simulator's.
    assert np.allclose(true[card.state_key][:3], lift_env.eef_pos(), atol=1e-6)
    step = lift_env.step(np.zeros(7))
    assert step.obs[card.state_key].shape == (21,) and step.sent_action.shape == (7,)
    assert step.contact_force >= 0.0 and not step.done


@pytest.mark.parametrize("task", ["lift", "square"])
def test_operators_act_differently_from_the_same_state(task, lift_env):
    env = lift_env if task == "lift" else make_env("square", 3)
    firsts = {}
    for op in tasks.get_task(task).operators:
        env.reset(seed=3)
        expert = tasks.get_task(task).make_expert(op)
        expert.reset(env)
        actions = []
        for _ in range(5):
            action, phase = expert.act(env)
            actions.append(action)
            env.step(action)
        assert phase == "acquire"
        firsts[op] = np.array(actions)
    if env is not lift_env:
        env.close()
    # `lateral` heads for a side via-point: a different direction from `direct`, not just a speed.
    d, lat = firsts["direct"][0], firsts["lateral"][0]
    cos = np.dot(d[:3], lat[:3]) / (np.linalg.norm(d[:3]) * np.linalg.norm(lat[:3]))
    assert cos < 0.9, cos
    # and `cautious` differs from `direct` in pace
    assert np.abs(firsts["cautious"][:, :3]).max() < np.abs(firsts["direct"][:, :3]).max()


def test_contact_force_and_workspace_floor(lift_env):
    lift_env.reset(seed=3)
    card = lift_env.task_card
    forces = []
    for _ in range(40):  # press down as hard as allowed: the box floor stops the eef, the table pushes back
        step = lift_env.step(np.array([0, 0, -1.0, 0, 0, 0, -1.0]))
        assert step.projection_active  # |dz| = 1 is beyond max_delta
        forces.append(step.contact_force)
    assert lift_env.eef_pos()[2] >= card.safety.workspace_lo[2] - 0.01
    assert max(forces) > 1.0


def test_the_labels_inputs_are_observed(lift_env):
    """The observation contract: the servo's damping term (eef velocity) and the finger motion
    (closing / released) are in observation.state, unbiased; the object's yaw modulo 90° is in
    the environment state as sin/cos of 4·yaw."""
    card = lift_env.task_card
    names = card.observation_layout[card.state_key]
    lift_env.reset(seed=3)
    for _ in range(3):
        step = lift_env.step(np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    state = step.obs[card.state_key]
    vel = state[names.index("eef_vel.x"):names.index("eef_vel.z") + 1]
    assert np.allclose(vel, lift_env.eef_vel(), atol=1e-5) and vel[0] > 0.01
    qvel = state[names.index("gripper_qvel.left"):names.index("gripper_qvel.right") + 1]
    assert np.allclose(qvel, lift_env.gripper_vel(), atol=1e-5) and np.abs(qvel).max() > 0.01  # closing
    env_names = card.observation_layout[card.env_state_key]
    s4, c4 = (step.obs[card.env_state_key][env_names.index(f"cube_yaw4.{f}")] for f in ("sin", "cos"))
    yaw = np.arctan2(lift_env.object_rot()[1, 0], lift_env.object_rot()[0, 0])
    assert np.allclose([s4, c4], [np.sin(4 * yaw), np.cos(4 * yaw)], atol=1e-4)
    bias = card.calibration_bias["cal1"][card.state_key]
    assert not any(bias[names.index("eef_vel.x"):names.index("gripper_qvel.right") + 1])


def test_yaw4_is_the_same_for_poses_90_degrees_apart():
    from ilgate.sim.tasks.base import yaw4

    def quat(yaw):  # about z, xyzw
        return (0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))
    for yaw in (0.1, 1.0, -2.0):
        assert np.allclose(yaw4(quat(yaw)), yaw4(quat(yaw + np.pi / 2)), atol=1e-9)
        assert np.allclose(yaw4(quat(yaw)), yaw4(quat(yaw + np.pi)), atol=1e-9)
    assert not np.allclose(yaw4(quat(0.1)), yaw4(quat(0.5)))
