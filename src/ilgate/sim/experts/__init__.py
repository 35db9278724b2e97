"""Scripted experts, one module per task; a task (``ilgate.sim.tasks``) makes them.

An expert reads the simulator's *true* state (it is a script, not a learner) and returns
``(action (7,), phase)``; the collector records the action as the proposal. Get one with
``get_task(name).make_expert(operator)``; ``Task.operators`` lists the styles.
``sync(env, phase)`` continues from a phase the state is in after someone else drove (DAgger's
labeller, ``ilgate.dagger.Labeller``, calls it when the task's state-phase rule disagrees).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Expert(Protocol):
    def reset(self, env) -> None: ...

    def act(self, env) -> tuple[np.ndarray, str]: ...

    def sync(self, env, phase: str) -> None: ...
