"""The fallback per controller mode (issue 20): for absolute targets (joint positions, end-effector
poses) holding still is repeating the last command, every dimension; zero — right for deltas and
velocities — would command every joint to 0. And more than one gripper (bimanual) is held."""

from __future__ import annotations

import numpy as np

from ilgate.runtime import ActionSource, InvariantMonitor
from ilgate.runtime.events import ExecutedAction

from .factories import chunk, executor, tick

START = (10.0, -20.0, 35.0)  # measured joint positions (deg) when the run starts; the last is a gripper


def absolute(**kw):
    return executor(controller_mode="joint_position", initial_command=START, **kw)


def test_an_absolute_fallback_holds_the_last_command_not_zero():
    ex = absolute()
    monitor = InvariantMonitor(ex)
    c = chunk(0, k=2, actions=[[12.0, -18.0, 30.0], [14.0, -16.0, 5.0]], controller_mode="joint_position")
    monitor.register(c)
    ex.submit(c, 0.0)
    outs = []
    for t in (0.0, 0.1, 0.2, 0.3):  # the monitor checks each tick as it happens
        outs.append(tick(ex, t))
        assert monitor.check(outs[-1]) == []
    assert [o.source for o in outs] == [ActionSource.CHUNK] * 2 + [ActionSource.FALLBACK] * 2
    for out in outs[2:]:
        assert out.action.tolist() == [14.0, -16.0, 5.0]  # the last command, every joint
        assert not out.action.flags.writeable


def test_before_any_chunk_an_absolute_fallback_holds_the_initial_command():
    ex = absolute()
    monitor = InvariantMonitor(ex)
    out = tick(ex, 0.0)
    assert out.source is ActionSource.FALLBACK and out.action.tolist() == list(START)
    assert monitor.check(out) == []


def test_the_monitor_catches_a_zero_fallback_in_an_absolute_mode():
    ex = absolute()
    monitor = InvariantMonitor(ex)
    zero = ExecutedAction(0.0, np.zeros(3), ActionSource.FALLBACK, (), (), (), (), None, "hold")
    assert monitor.check(zero) == [f"t=0.0: fallback does not hold the last command {list(START)}: "
                                   "[0.0, 0.0, 0.0]"]
    # ... and a delta-mode executor holds zero motion, grippers at their last value.
    delta = executor(grippers=(0, 2), initial_gripper=-1.0)
    assert tick(delta, 0.0).action.tolist() == [-1.0, 0.0, -1.0]


def test_two_grippers_are_each_held_in_a_delta_mode():
    ex = executor(grippers=(0, 2))
    monitor = InvariantMonitor(ex)
    c = chunk(0, k=1, actions=[[0.9, 0.4, -0.7]])
    monitor.register(c)
    ex.submit(c, 0.0)
    first = tick(ex, 0.0)
    assert monitor.check(first) == []
    held = tick(ex, 0.1)
    assert held.source is ActionSource.FALLBACK and held.action.tolist() == [0.9, 0.0, -0.7]
    assert monitor.check(held) == []
