"""`ilgate gate plan`: a few lines over ilgate.statistics.plan_evaluation (no gate, no torch)."""

from __future__ import annotations

from typing import Annotated

import typer

from ilgate.cli.common import JsonOpt, emit
from ilgate.errors import IlgateError
from ilgate.statistics import plan_evaluation


def plan_cmd(
    target: Annotated[
        float,
        typer.Option(
            "--target",
            help="The Wilson 95 % lower bound to show, e.g. the gate file's success_rate.ci_low bound.",
        ),
    ],
    expect: Annotated[float, typer.Option("--expect", help="The policy's true success you expect.")],
    power: Annotated[float, typer.Option("--power", help="Chance the evaluation shows the bound.")] = 0.8,
    as_json: JsonOpt = False,
) -> None:
    """Smallest episodes for which a policy of true success EXPECT shows a Wilson lower bound >= TARGET."""
    for name, value in (("--target", target), ("--expect", expect), ("--power", power)):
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
    payload = {"episodes": p.episodes, "target": target, "expect": expect, "power": power,
               "successes_needed": p.successes_needed, "achieved_power": p.achieved_power}
    emit(as_json, payload, f"{p.episodes} episodes: a policy of true success {expect:g} shows a Wilson 95 % "
                           f"lower bound >= {target:g} (needs {p.successes_needed}/{p.episodes} successes) "
                           f"with probability {p.achieved_power:.3f} >= {power:g}")


def register(app: typer.Typer) -> None:
    app.command("plan")(plan_cmd)
