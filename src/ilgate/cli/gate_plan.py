"""`ilgate gate plan`: a few lines over ilgate.statistics.plan_evaluation and
ilgate.noninferiority.pairs_for (no gate, no torch)."""

from __future__ import annotations

from typing import Annotated

import typer

from ilgate import noninferiority
from ilgate.cli.common import JsonOpt, emit
from ilgate.errors import IlgateError, UsageError
from ilgate.statistics import plan_evaluation


def _value_plan(target: float, expect: float, power: float, as_json: bool) -> None:
    for name, value in (("--target", target), ("--expect", expect)):
        if not 0.0 < value < 1.0:
            raise IlgateError(f"{name} must be in (0, 1), got {value:g}")
    if expect <= target:
        raise IlgateError(
            f"--expect must exceed --target for the bound to be shown, got {expect:g} <= {target:g}"
        )
    try:
        p = plan_evaluation(target, expect, power)
    except ValueError as exc:
        raise IlgateError(str(exc)) from exc
    payload = {"bound": "value", "episodes": p.episodes, "target": target, "expect": expect,
               "power": power, "successes_needed": p.successes_needed, "achieved_power": p.achieved_power}
    emit(as_json, payload,
         f"{p.episodes} episodes: a policy of true success {expect:g} shows an exact one-sided 97.5 % "
         f"lower bound >= {target:g} (needs {p.successes_needed}/{p.episodes} successes) with probability "
         f"{p.achieved_power:.3f} >= {power:g}, and at least that at every larger size")


def _change_plan(margin: float, discordance: float, gain: float, power: float, attempts: int,
                 as_json: bool) -> None:
    if not -1.0 < margin < 1.0:
        raise IlgateError(f"--margin must be in (-1, 1), got {margin:g}")
    if not 0.0 < discordance <= 1.0:
        raise IlgateError(f"--discordance must be in (0, 1], got {discordance:g}")
    if gain <= margin:
        raise IlgateError(f"--gain must exceed --margin for the bound to be shown, got {gain:g} <= "
                          f"{margin:g}")
    if abs(gain) > discordance:
        raise IlgateError(f"a discordance of {discordance:g} cannot carry a true gain of {gain:g} "
                          f"(|gain| <= discordance)")
    if attempts < 1:
        raise IlgateError(f"--attempts must be >= 1, got {attempts}")
    alpha = noninferiority.ALPHA / attempts
    p = noninferiority.pairs_for(margin, discordance, power, gain=gain, alpha=alpha)
    payload = {"bound": "change", "episodes": p.pairs, "margin": margin, "discordance": discordance,
               "gain": gain, "power": power, "alpha": alpha, "achieved_power": p.achieved_power,
               "fewest_possible": p.cannot_below, "cap": noninferiority.SIZING_CAP}
    if p.pairs is None:
        emit(as_json, payload,
             f"no size up to {noninferiority.SIZING_CAP} matched episodes shows success - baseline >= "
             f"{margin:g} with probability {power:g} for a candidate of true gain {gain:g} disagreeing with "
             f"its baseline on {discordance:.0%} of seeds")
        return
    emit(as_json, payload,
         f"{p.pairs} matched episodes: a candidate of true gain {gain:g} that disagrees with its baseline on "
         f"{discordance:.0%} of seeds shows success - baseline >= {margin:g} (exact non-inferiority test, "
         f"one-sided alpha {alpha:.3g}) with probability {p.achieved_power:.3f} >= {power:g}, and at least "
         f"that at every larger size up to {noninferiority.SIZING_CAP}; below {p.cannot_below} it cannot "
         f"pass at all")


def plan_cmd(
    target: Annotated[float | None, typer.Option(
        "--target", help="Value bound: the exact (Clopper-Pearson) lower bound to show (the gate file's "
                         "success_rate.ci_low bound).")] = None,
    expect: Annotated[float | None, typer.Option(
        "--expect", help="Value bound: the policy's true success you expect.")] = None,
    margin: Annotated[float | None, typer.Option(
        "--margin", help="Change bound: the margin to show, e.g. -0.15 for success_rate - baseline >= "
                         "-0.15.")] = None,
    discordance: Annotated[float | None, typer.Option(
        "--discordance", help="Change bound: the share of seeds on which candidate and baseline "
                              "disagree.")] = None,
    gain: Annotated[float, typer.Option(
        "--gain", help="Change bound: the candidate's true gain over the baseline (0: equal).")] = 0.0,
    attempts: Annotated[int, typer.Option(
        "--attempts", help="Change bound: the attempts the gate file allows (alpha is divided by "
                           "them).")] = 1,
    power: Annotated[float, typer.Option("--power", help="Chance the evaluation shows the bound.")] = 0.8,
    as_json: JsonOpt = False,
) -> None:
    """Episodes from which a value bound (--target) or a change bound on success (--margin) is shown."""
    if not 0.0 < power < 1.0:
        raise IlgateError(f"--power must be in (0, 1), got {power:g}")
    value = target is not None or expect is not None
    change = margin is not None or discordance is not None
    if value == change:
        raise UsageError("give a value bound (--target and --expect) or a change bound (--margin and "
                         "--discordance), not both or neither")
    if value:
        if target is None or expect is None:
            raise UsageError("a value bound needs both --target and --expect")
        _value_plan(target, expect, power, as_json)
    else:
        if margin is None or discordance is None:
            raise UsageError("a change bound needs both --margin and --discordance")
        _change_plan(margin, discordance, gain, power, attempts, as_json)


def register(app: typer.Typer) -> None:
    app.command("plan")(plan_cmd)
