"""Mode averaging's pieces on hand-made states: where two operators' labels conflict, an action
between theirs is counted as averaging, one at either operator's is not."""

from __future__ import annotations

import numpy as np
import pytest

from ilgate.ladder.modes import ACTION_SPREAD, matched_states, position, resolution


def test_position_on_the_segment():
    a1, a2 = np.array([1.0, 0.0]), np.array([-1.0, 0.0])
    assert position(np.array([0.0, 0.0]), a1, a2) == (0.5, 0.0, 2.0)  # the mean of the two: averaging
    t, off, _ = position(np.array([0.9, 0.1]), a1, a2)
    assert t == pytest.approx(0.05) and off == pytest.approx(0.1)  # at operator 1


def _world():
    # Two operators, two episodes each, over the same 1-D states; operator A goes +x, B goes -x.
    xs = np.linspace(0.0, 1.0, 11)
    train, op, ep, act = [], [], [], []
    for e, (o, shift, a) in enumerate(
        (("A", 0.0, 1.0), ("A", 0.02, 1.0), ("B", 0.01, -1.0), ("B", 0.03, -1.0))
    ):
        for x in xs:
            train.append([x + shift, 0.0])
            op.append(o)
            ep.append(e)
            act.append([a, 0.0, 0.0])
    return np.array(train), np.array(op), np.array(ep), np.array(act)


def test_matched_states_need_two_operators_within_the_data_resolution():
    train, op, ep, act = _world()
    tol = resolution(train, op, ep)
    assert tol == pytest.approx(0.02 / np.sqrt(2))  # one operator's own episodes are 0.02 apart in x
    anchors = np.array([[0.505, 0.0], [0.5, 5.0]])  # the first between A and B; the second far from both
    found = matched_states(anchors, train, op, act, [0, 1, 2], tol)
    assert [k for k, _, _ in found] == [0]
    _, r1, r2 = found[0]
    assert {op[r1], op[r2]} == {"A", "B"} and np.linalg.norm(act[r1] - act[r2]) >= ACTION_SPREAD
    # operators that agree are no conflict
    same = act.copy()
    same[:, 0] = 1.0
    assert matched_states(anchors, train, op, same, [0, 1, 2], tol) == []
