"""`ilgate gate plan`: the smallest evaluation that can show a Wilson lower bound; bad values are
one-line errors (exit 1), a malformed command line is a usage error (exit 2)."""

from __future__ import annotations

import json

import pytest

from ilgate import noninferiority
from ilgate.statistics import bound_probability, exact_interval

from .test_errors import assert_error


def test_plan_gives_the_size_from_which_power_stays(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # needs no workspace
    res = cli("gate", "plan", "--target", "0.9", "--expect", "0.97", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    n, k = out["episodes"], out["successes_needed"]
    assert (n, k) == (114, 109)
    assert out["achieved_power"] == pytest.approx(bound_probability(114, 0.97, 0.9))
    first = next(m for m in range(1, n) if bound_probability(m, 0.97, 0.9) >= 0.8)
    assert all(bound_probability(m, 0.97, 0.9) >= 0.8 for m in range(n, 2 * first + 1))
    # a dip just below: the first n that reaches the power is not enough
    assert bound_probability(n - 1, 0.97, 0.9) < 0.8
    assert exact_interval(k, n)[0] >= 0.9 > exact_interval(k - 1, n)[0]
    text = cli("gate", "plan", "--target", "0.5", "--expect", "0.8", "--power", "0.9").stdout
    assert text.startswith("30 episodes: a policy of true success 0.8 shows an exact one-sided 97.5 % lower "
                           "bound >= 0.5")


def test_plan_sizes_a_change_bound(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cli("gate", "plan", "--margin", "-0.15", "--discordance", "0.15", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["episodes"] == 52 and out["fewest_possible"] == 19 and out["alpha"] == 0.05
    assert all(noninferiority.power(m, -0.15, 0.15, points=101) >= 0.8 for m in range(52, 80))
    assert noninferiority.power(51, -0.15, 0.15, points=101) < 0.8
    # a -5-point margin at 10 % discordance: beyond any size this plans
    text = cli("gate", "plan", "--margin", "-0.05", "--discordance", "0.3").stdout
    assert text.startswith("no size up to 300 matched episodes shows success - baseline >= -0.05")
    # attempts divide alpha, so more episodes are needed
    more = json.loads(cli("gate", "plan", "--margin", "-0.15", "--discordance", "0.15", "--attempts", "3",
                          "--json").stdout)
    assert more["episodes"] > 52 and more["alpha"] == pytest.approx(0.05 / 3)


@pytest.mark.parametrize("args, message", [
    (("--target", "1.2", "--expect", "0.97"), "--target must be in (0, 1), got 1.2"),
    (("--target", "0", "--expect", "0.97"), "--target must be in (0, 1), got 0"),
    (("--target", "0.9", "--expect", "1"), "--expect must be in (0, 1), got 1"),
    (("--target", "0.9", "--expect", "0.97", "--power", "1.5"), "--power must be in (0, 1), got 1.5"),
    (("--target", "0.9", "--expect", "0.85"), "--expect must exceed --target for the bound to be shown, "
                                              "got 0.85 <= 0.9"),
    (("--margin", "-1.5", "--discordance", "0.1"), "--margin must be in (-1, 1), got -1.5"),
    (("--margin", "-0.1", "--discordance", "0"), "--discordance must be in (0, 1], got 0"),
    (("--margin", "-0.1", "--discordance", "0.1", "--gain", "-0.2"),
     "--gain must exceed --margin for the bound to be shown, got -0.2 <= -0.1"),
])
def test_plan_bad_values(cli, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert_error(cli("gate", "plan", *args), 1, message)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_plan_usage(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli("gate", "plan", "--target", "0.9").exit_code == 2  # --expect missing
    assert cli("gate", "plan").exit_code == 2  # neither bound
    assert cli("gate", "plan", "--target", "0.9", "--expect", "0.95", "--margin", "-0.1").exit_code == 2
    assert cli("gate", "plan", "--target", "high", "--expect", "0.9").exit_code == 2


def test_every_command_quiets_lerobots_torchcodec_traceback(cli, tmp_path, monkeypatch):
    """lerobot logs a long FFmpeg traceback whenever a LeRobotDataset is touched and torchcodec
    cannot load (it cannot here); ilgate writes no video, so every command sets that logger to
    errors only (it used to be collect alone, and `make demo`'s DAgger step printed the traceback)."""
    import logging

    from ilgate.cli import LEROBOT_IMPORT_LOGGER

    logger = logging.getLogger(LEROBOT_IMPORT_LOGGER)
    monkeypatch.setattr(logger, "level", logging.NOTSET)
    monkeypatch.chdir(tmp_path)
    assert cli("gate", "plan", "--target", "0.5", "--expect", "0.8").exit_code == 0
    assert logger.level == logging.ERROR
