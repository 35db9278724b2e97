"""Scripted experts, one module per task; a task (``ilgate.sim.tasks``) makes them.

An expert reads the simulator's *true* state (it is a script, not a learner) and decides in task
space (a normalised OSC_POSE proposal, (7,)); ``Task.make_expert`` wraps it in ``InEnvSpace``,
which returns ``(action, phase)`` in the environment's own action space (``SimEnv.controller``:
the proposal itself under OSC_POSE, joint targets under JOINT_POSITION), so every consumer (the
collector, DAgger's labeller, the plant's baseline) speaks the release's action space. Get one with
``get_task(name).make_expert(operator)``; ``Task.operators`` lists the styles.
``sync(env, phase)`` continues from a phase the state is in after someone else drove (DAgger's
labeller, ``ilgate.dagger.Labeller``, calls it when the task's state-phase rule disagrees).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Expert(Protocol):
    @property
    def phase(self) -> str: ...

    def reset(self, env) -> None: ...

    def act(self, env) -> tuple[np.ndarray, str]: ...

    def sync(self, env, phase: str) -> None: ...


class InEnvSpace:
    """A task-space expert answering in ``env``'s action space (``env.from_task_space``)."""

    def __init__(self, expert: Expert):
        self.expert = expert

    @property
    def phase(self) -> str:
        return self.expert.phase

    def reset(self, env) -> None:
        self.expert.reset(env)

    def act(self, env) -> tuple[np.ndarray, str]:
        osc, phase = self.expert.act(env)
        return env.from_task_space(osc), phase

    def sync(self, env, phase: str) -> None:
        self.expert.sync(env, phase)
