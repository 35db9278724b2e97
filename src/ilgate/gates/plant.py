"""The simulator as a ``runtime.Plant`` for the closed-loop gates (simulation, delay_drop, shadow)
and DAgger: observations carry the held-out calibration epoch's bias (as the collector recorded
them) and the phase comes from the task's state-based phase owner (``sim.registry``: robosuite's
``Task.phase_tracker``, ALOHA's ``TransferCubePhase``), never from the policy.
The timing contract it runs under is ``gates.timing``'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ilgate.gates.timing import state_vector
from ilgate.release.manifest import TaskCard
from ilgate.runtime import PlantStep
from ilgate.sim import envs, registry


def make_expert_for(task_name: str, operator: str | None) -> Proposer | None:
    """The task's scripted expert in ``operator``'s style (else its first style), or None."""
    return registry.make_expert(task_name, operator)


class Proposer(Protocol):
    """What the plant asks of a scripted expert (``Task.make_expert``) it shows every state to."""

    def reset(self, env: envs.SimEnv) -> None: ...

    def act(self, env: envs.SimEnv) -> tuple[np.ndarray, str]: ...  # (action (7,), its phase)


@dataclass
class StepRecord:
    """What the plant saw on one step, beyond the observation."""

    proposal: np.ndarray  # (A,) what was asked of the projection
    sent: np.ndarray  # (A,) what reached the controller
    projection_active: bool
    contact_force: float


class SimPlant:
    """A ``runtime.Plant`` over ``SimEnv``: biased observations, the evaluator's phase.

    ``expert``, when given, is asked for its proposal on every state shown (shadow mode's
    classical baseline); its action is only read, the caller decides what is sent.
    """

    def __init__(self, env: envs.SimEnv, seed: int, *, task_card: TaskCard, epoch: str | None, state_key: str,
                 expert: Proposer | None = None):
        self.env, self.seed, self.card, self.epoch = env, seed, task_card, epoch
        self.state_key, self.expert = state_key, expert
        self.phase_owner = registry.phase_tracker(task_card.task, task_card.phases)
        self.records: list[StepRecord] = []
        self.expert_action: np.ndarray | None = None  # the expert's proposal for the current state
        self.success = False

    def _observed(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return envs.apply_bias(obs, self.card, self.epoch) if self.epoch else dict(obs)

    def _show(self, obs, done: bool) -> PlantStep:
        seen = self._observed(obs)
        if self.expert is not None:
            self.expert_action = np.asarray(self.expert.act(self.env)[0], dtype=np.float64)
        return PlantStep(
            obs=seen,
            state=state_vector(seen, self.state_key),
            phase=self.phase_owner.phase(self.env),
            done=done,
            success=self.success,
        )

    def reset(self) -> PlantStep:
        obs = self.env.reset(self.seed)
        self.phase_owner.reset(self.env)
        if self.expert is not None:
            self.expert.reset(self.env)
        self.records, self.success = [], False
        return self._show(obs, False)

    def step(self, action: np.ndarray) -> PlantStep:
        r = self.env.step(np.asarray(action, dtype=np.float64))
        self.records.append(
            StepRecord(
                np.asarray(action, dtype=np.float64),
                np.asarray(r.sent_action, np.float64),
                bool(r.projection_active),
                float(r.contact_force),
            )
        )
        self.success = self.success or bool(r.success)
        return self._show(r.obs, bool(r.done))
