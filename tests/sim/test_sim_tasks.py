"""The Task registry and what a task declares: phase rules (on scripted states and on real expert
episodes), success, sampler bins, the expert factory and the task card."""

from dataclasses import dataclass

import numpy as np
import pytest

from ilgate.errors import UsageError
from ilgate.release.manifest import SafetyCard
from ilgate.sim import tasks
from ilgate.sim.envs import make_env
from ilgate.sim.tasks import TASKS, InitSampler, Task, get_task
from ilgate.sim.tasks.square import SquareGeometry


def test_registry_is_keyed_by_each_tasks_own_name():
    assert list(TASKS) == ["lift", "square"]
    for name, task in TASKS.items():
        assert task.name == name and get_task(name) is task
        assert task.task_card().task == name and task.task_card().phases == list(task.phases)
        assert set(task.sampler.bins) == set(task.task_card().init_bins)


def test_unknown_task_is_a_usage_error_naming_the_choices():
    with pytest.raises(UsageError) as e:
        get_task("stack")
    assert str(e.value) == "unknown task 'stack'; choose one of lift, square"


def test_a_task_without_styles_has_no_expert_and_one_phase():
    bare = Task(name="toy", env_name="Lift", obs_prefix="cube", object="cube", instruction="x", horizon=5,
                phases=("reach", "push"), sampler=InitSampler(spawn="", bins={"all": [-1, 1, -1, 1]}),
                safety=SafetyCard(workspace_lo=[0, 0, 0], workspace_hi=[1, 1, 1], max_delta=[1] * 7,
                                  contact_force_limit=1.0))
    assert bare.operators == ()
    with pytest.raises(UsageError, match="task 'toy' has no scripted expert"):
        bare.make_expert("direct")
    tracker = bare.phase_tracker()
    assert tracker.phase(None) == "reach"


def test_sampler_bin_is_the_holding_or_nearest_bin():
    s = InitSampler(spawn="", bins={"a": [0.0, 1.0, 0.0, 1.0], "b": [2.0, 3.0, 0.0, 1.0]})
    assert s.bin_of((0.5, 0.5)) == "a" and s.bin_of((2.5, 0.5)) == "b"
    assert s.bin_of((1.9, 0.5)) == "b" and s.bin_of((-5.0, 0.0)) == "a"


@dataclass
class State:
    """A TrueState by hand: the fields a phase rule and a success rule read."""

    eef: tuple = (0.0, 0.0, 1.0)
    obj: tuple = (0.0, 0.0, 0.82)
    yaw: float = 0.0
    width: float = 0.08
    peg: tuple = (0.23, 0.10, 0.85)
    suite_success: bool = False
    touching: bool = False

    def eef_pos(self):
        return np.asarray(self.eef, dtype=float)

    def object_pos(self):
        return np.asarray(self.obj, dtype=float)

    def object_rot(self):
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def gripper_width(self):
        return self.width

    def body_pos(self, name):
        assert name == SquareGeometry().peg
        return np.asarray(self.peg, dtype=float)

    def robosuite_success(self):
        return self.suite_success

    def gripper_touches_object(self):
        return self.touching


def _phases(task, states):
    tracker = task.phase_tracker()
    tracker.reset(states[0])
    return [tracker.phase(s) for s in states]


def test_lift_phase_rule_on_hand_made_states():
    cube = (0.0, 0.0, 0.82)
    states = [State(obj=cube), State(eef=(0.0, 0.0, 0.87), obj=cube),
              State(eef=(0.0, 0.0, 0.82), obj=cube, width=0.04),
              State(eef=(0.0, 0.0, 0.86), obj=(0.0, 0.0, 0.85), width=0.04)]
    assert _phases(get_task("lift"), states) == ["acquire", "grasp", "grasp", "transport"]


def test_square_phase_rule_on_hand_made_states():
    g = SquareGeometry()
    rest = (-0.11, 0.17, 0.83)
    handle = lambda nut: (nut[0] + g.handle, nut[1], nut[2])  # noqa: E731  (yaw 0: handle along +x)
    over = (0.23, 0.10)
    states = [
        State(obj=rest),  # far above: acquire
        State(eef=handle(rest)[:2] + (rest[2] + 0.05,), obj=rest),  # over the handle: grasp
        State(eef=handle((-0.11, 0.17, 0.90)), obj=(-0.11, 0.17, 0.90), width=0.03),  # held, lifted
        State(eef=handle(over + (1.0,)), obj=over + (1.0,), width=0.03),  # held over the peg, above its top
        State(eef=handle(over + (0.94,)), obj=over + (0.94,), width=0.03),  # held, below the top: insert
        State(eef=handle(over + (0.86,)), obj=over + (0.86,), width=0.03),  # seated, still closed
        State(eef=(0.29, 0.10, 0.86 + g.retreat), obj=over + (0.86,)),  # open and above: retreat
    ]
    assert _phases(get_task("square"), states) == ["acquire", "grasp", "transport", "pre_contact", "insert",
                                                   "release", "retreat"]


def test_phases_the_release_lacks_read_as_its_first():
    tracker = get_task("lift").phase_tracker(["start", "grasp"])
    tracker.reset(State())
    assert tracker.phase(State()) == "start"  # the rule says acquire, which the release does not name
    assert tracker.phase(State(eef=(0.0, 0.0, 0.87))) == "grasp"


def test_square_success_needs_release_and_retreat():
    square, g = get_task("square"), SquareGeometry()
    nut = (0.23, 0.10, 0.86)
    assert not square.success(State(obj=nut, eef=(0.23, 0.10, 0.95), suite_success=False))
    assert not square.success(State(obj=nut, eef=(0.23, 0.10, 0.95), suite_success=True, touching=True))
    assert not square.success(State(obj=nut, eef=(0.23, 0.10, 0.86 + g.retreat / 2), suite_success=True))
    assert square.success(State(obj=nut, eef=(0.23, 0.10, 0.86 + 2 * g.retreat), suite_success=True))
    assert get_task("lift").success(State(suite_success=True, touching=True))


@pytest.mark.sim
@pytest.mark.parametrize("name, operator, seed", [("lift", "lateral", 2), ("square", "lateral", 5)])
def test_phase_rule_follows_the_expert_on_real_episodes(name, operator, seed):
    """The rule gives the expert's phase sequence (each phase once, in order) on an expert episode."""
    task = get_task(name)
    env = make_env(task, seed)
    env.reset(seed=seed)
    expert, tracker = task.make_expert(operator), task.phase_tracker()
    expert.reset(env)
    tracker.reset(env)
    said, seen, done = [], [], False
    while not done:
        action, phase = expert.act(env)
        said.append(phase)
        seen.append(tracker.phase(env))
        step = env.step(action)
        done = step.done
    env.close()
    assert step.success
    assert list(dict.fromkeys(seen)) == list(dict.fromkeys(said))
    assert np.mean(np.array(seen) == np.array(said)) > 0.75


def test_feature_layout_matches_the_card():
    for task in TASKS.values():
        layout = task.observation_layout()
        assert layout[tasks.STATE_KEY] == tasks.STATE_NAMES
        assert layout[tasks.ENV_STATE_KEY][0] == f"{task.object}_pos.x"
