"""Scripted experts, one module per task; ``OPERATORS[task]`` lists the operator styles.

An expert reads the simulator's *true* state (it is a script, not a learner) and returns
``(action (7,), phase)``; the collector records the action as the proposal.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ilgate.errors import UsageError
from ilgate.sim.experts import lift, square
from ilgate.sim.tasks import get_spec


class Expert(Protocol):
    def reset(self, env) -> None: ...

    def act(self, env) -> tuple[np.ndarray, str]: ...


_MODULES = {"lift": (lift.LiftExpert, lift.STYLES), "square": (square.SquareExpert, square.STYLES)}
OPERATORS: dict[str, tuple[str, ...]] = {task: tuple(styles) for task, (_, styles) in _MODULES.items()}


def make_expert(task: str, operator: str, rng_seed: int) -> Expert:
    get_spec(task)
    cls, styles = _MODULES[task]
    if operator not in styles:
        raise UsageError(f"unknown operator {operator!r} for task {task!r}; choose one of {', '.join(styles)}")
    return cls(styles[operator], rng_seed)
