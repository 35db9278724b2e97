"""deployment: the timing contract the gates derive from a checkpoint, its limits in whole ticks."""

from __future__ import annotations

import pytest

from ilgate.gates.timing import timing_contract

from .timing_world import context, world

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("stage, k, h_e, max_age", [
    ("chunked", 4, 2, 3),  # K - 1 rows past the observation
    ("bc", 1, 1, 1),  # plain BC: H_e, not K - 1 = 0 (which made every late chunk stale)
    ("ensembled", 4, 1, 3),
])
def test_default_limits_are_whole_ticks(stage, k, h_e, max_age):
    ctx = context("delay_drop", candidate=getattr(world(), stage))
    c = timing_contract(ctx, ctx.options)
    assert (c.chunk_size, c.request_every, c.max_age_steps, c.deadline_steps) == (k, h_e, max_age, h_e)
    # The executor's limits sit at their tick, not half a tick past it: its 1 ns slack absorbs float error.
    assert c.executor.max_age == c.stamp.max_age == c.max_age_s == max_age * c.period
    assert c.executor.deadline == c.deadline_s == h_e * c.period
    assert [c.in_budget(lat) for lat in range(h_e + 2)] == [True] * (h_e + 1) + [False]  # latency <= deadline


def test_explicit_limits_are_taken_as_given():
    ctx = context("delay_drop", "max_age_steps = 5\ndeadline_steps = 3")
    c = timing_contract(ctx, ctx.options)
    assert (c.max_age_steps, c.deadline_steps) == (5, 3) and c.executor.max_age == 5 * c.period
    assert c.in_budget(3) and not c.in_budget(4)
