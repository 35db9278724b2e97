"""`ilgate gate plan`: the smallest evaluation that can show a Wilson lower bound; bad values are
one-line errors (exit 1), a malformed command line is a usage error (exit 2)."""

from __future__ import annotations

import json

import pytest

from ilgate.statistics import wilson, wilson_low_probability

from .test_errors import assert_error


def test_plan_gives_the_smallest_episodes(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # needs no workspace
    res = cli("gate", "plan", "--target", "0.9", "--expect", "0.97", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    n, k = out["episodes"], out["successes_needed"]
    assert (n, k) == (99, 95)
    # n reaches the power and no smaller n does; k is the fewest successes whose bound reaches 0.9
    assert (
        out["achieved_power"] == pytest.approx(wilson_low_probability(99, 0.97, 0.9))
        and out["achieved_power"] >= 0.8
    )
    assert all(wilson_low_probability(m, 0.97, 0.9) < 0.8 for m in range(1, n))
    assert wilson(k, n)[0] >= 0.9 > wilson(k - 1, n)[0]
    text = cli("gate", "plan", "--target", "0.5", "--expect", "0.8", "--power", "0.9").stdout
    assert text.startswith("24 episodes: a policy of true success 0.8 shows a Wilson 95 % lower bound >= 0.5")


@pytest.mark.parametrize("args, message", [
    (("--target", "1.2", "--expect", "0.97"), "--target must be in (0, 1), got 1.2"),
    (("--target", "0", "--expect", "0.97"), "--target must be in (0, 1), got 0"),
    (("--target", "0.9", "--expect", "1"), "--expect must be in (0, 1), got 1"),
    (("--target", "0.9", "--expect", "0.97", "--power", "1.5"), "--power must be in (0, 1), got 1.5"),
    (("--target", "0.9", "--expect", "0.85"), "--expect must exceed --target for the bound to be shown, "
                                              "got 0.85 <= 0.9"),
])
def test_plan_bad_values(cli, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert_error(cli("gate", "plan", *args), 1, message)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_plan_usage(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli("gate", "plan", "--target", "0.9").exit_code == 2  # --expect missing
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
