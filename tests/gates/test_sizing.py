"""`gate run`'s warning: the gate file's interval bounds against the episodes it runs."""

from __future__ import annotations

import pytest

from ilgate.errors import ConfigError
from ilgate.gates import GATES
from ilgate.gates.config import parse_gate_text
from ilgate.gates.sizing import sizing_warnings, too_few_episodes
from ilgate.statistics import exact_interval, plan_evaluation, successes_needed
from ilgate.workspace import default_gate_text


def test_default_gate_file_bounds_the_interval_not_the_point_estimate():
    sim = parse_gate_text(default_gate_text()).gate("simulation")
    value_bounds = {t.metric: t.lower for t in sim.thresholds if t.kind == "value"}
    assert value_bounds.get("success_rate.ci_low", 0) >= 0.5
    assert "success_rate" not in value_bounds


def test_successes_needed():
    assert successes_needed(20, 0.5) == 15 and exact_interval(15, 20)[0] >= 0.5 > exact_interval(14, 20)[0]
    assert successes_needed(10, 0.8) is None  # 10/10 gives 0.69
    # the size from which a 0.75 policy keeps 80 % power at every larger n
    plan = plan_evaluation(0.5, 0.75)
    assert plan.episodes == 35 and plan.achieved_power >= 0.8


def test_warns_when_episodes_are_too_few_and_only_then():
    ladder = parse_gate_text(default_gate_text())
    sims = ladder.gate("simulation").options.episodes
    assert sims == 60 and too_few_episodes(ladder.gates, GATES) == []  # the default is sized for its bounds
    lines = too_few_episodes(ladder.gates, GATES, 10)
    assert lines[0] == ("gate simulation runs 10 episode(s): success_rate.ci_low >= 0.5 needs 9/10 "
                        "successes, which a policy of true success 0.75 reaches with probability 0.24 "
                        "(`ilgate gate plan --target 0.5 --expect 0.75`: 35 episodes for 80%)")
    # the change bound on success cannot be shown at all with 10 matched episodes
    assert lines[1].startswith("gate simulation runs 10 episode(s): success_rate - baseline >= -0.15 "
                               "cannot pass at all — even a candidate that matches the baseline on every "
                               "seed needs 19 matched episodes")
    # at 30 it can, but an equal candidate shows it with probability 0.56 (< 80 %)
    lines = too_few_episodes(ladder.gates, GATES, 30)
    assert lines == ["gate simulation runs 30 episode(s): success_rate - baseline >= -0.15 is shown for a "
                     "candidate equal to its baseline (disagreeing on 15% of seeds) with probability 0.56 "
                     "(`ilgate gate plan --margin -0.15 --discordance 0.15` for 80%)"]
    # per-profile gates keep their own counts: --episodes 10 does not touch delay_drop, which has
    # no interval bound
    assert all("delay_drop" not in line for line in lines)
    # attempts divide the level: with 3 attempts, 60 episodes no longer give the change bound 80 %
    assert any("-0.15" in line for line in too_few_episodes(ladder.gates, GATES, attempts=3))
    tight = default_gate_text().replace(
        'lower = 0.5\n  note = "unassisted', 'lower = 0.8\n  note = "unassisted'
    )
    lines = too_few_episodes(parse_gate_text(tight).gates, GATES, 10)
    assert lines[0].startswith("gate simulation runs 10 episode(s): even 10/10 successes give "
                               "success_rate.ci_low 0.692 < 0.8, so success_rate.ci_low >= 0.8 cannot pass")


def test_a_strict_gate_file_refuses_what_its_episodes_cannot_show():
    strict = default_gate_text().replace("strict = false", "strict = true", 1)
    ladder = parse_gate_text(strict)
    assert ladder.strict and sizing_warnings(ladder, ladder.gates, GATES) == []
    with pytest.raises(ConfigError, match=r"runs 10 episode\(s\): .* \(and 1 more\); the gate file says "
                                          r"\[ladder\] strict = true"):
        sizing_warnings(ladder, ladder.gates, GATES, 10)
    relaxed = parse_gate_text(default_gate_text())
    assert len(sizing_warnings(relaxed, relaxed.gates, GATES, 10)) == 2  # warnings only
    # a ladder's own runs share the value bound's level among its rungs: 60 still shows it for 4
    assert sizing_warnings(relaxed, relaxed.gates, GATES, share=4) == []
    with pytest.raises(ConfigError, match="ladder.strict must be true or false"):
        parse_gate_text(default_gate_text().replace("strict = false", 'strict = "yes"', 1))
