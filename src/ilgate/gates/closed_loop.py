"""One closed-loop episode through the chunk executor: the one rollout path every gate shares.

``rollout`` rolls a policy out in a ``SimEnv`` from one seed exactly as a deployment runs it:
the policy's chunks go through ``runtime.ChunkPipeline`` (the simulated clock and a fault
profile) into the ``ChunkExecutor`` under the checkpoint's timing contract, the executor decides
tick by tick what is sent, and the plant (``plant.SimPlant``) shows the biased observation
and the task's state-based phase. A rejection or a phase change that leaves the executor with
nothing to serve requests a new chunk at once (``replan``), so the fault-free profile never runs
dry. The simulation gate is this loop under ``TimingContract.nominal_profile()``; delay_drop runs it
under its fault grid; shadow sends another driver's action (``send``) while the candidate only
proposes. lerobot's own action queue (``select_action``) is never in this loop.

Hooks for callers that intervene (DAgger, shadow mode), each given the plant (whose
``expert_action`` is the scripted expert's label for the state shown, when an expert is passed):
``authority(tick, current, plant)`` says who has authority before the executor ticks (a takeover
purges the queue, 004 §4.2); ``send(tick, current, executed, plant)`` returns what reaches the
controller instead of the executor's action (an expert taking over, a baseline driving). Both
default to a fully autonomous policy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ilgate.gates.plant import Proposer, SimPlant, StepRecord
from ilgate.gates.timing import TimingContract, policy_fn
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.release.manifest import TaskCard
from ilgate.runtime import (
    Authority,
    ChunkPipeline,
    ExecutedAction,
    FaultProfile,
    PlantStep,
    RejectReason,
    SimulationResult,
)
from ilgate.sim import envs

AuthorityFn = Callable[[int, PlantStep, SimPlant], Authority | str]
SendFn = Callable[[int, PlantStep, ExecutedAction, SimPlant], np.ndarray]
REASONS: tuple[str, ...] = tuple(str(r) for r in RejectReason)  # every rejection reason, reported even at 0


@dataclass
class Episode:
    """One rollout: what the executor and the transport did, and what the plant saw."""

    seed: int
    epoch: str | None  # calibration epoch whose bias the observations carried
    init_bin: str  # the placement's initial-state bin
    run: SimulationResult  # executor metrics, transport stats, invariant violations, trail
    records: list[StepRecord] = field(repr=False)  # per control step: proposal, sent, projection, force
    phases: list[str] = field(repr=False)  # the phase the executor was shown on every tick
    replans: int = 0  # requests made at once because nothing could serve a tick
    policy_log: dict | None = None  # what the policy recorded itself (a steered policy's choices)

    @property
    def success(self) -> bool:
        return self.run.success

    @property
    def ticks(self) -> int:
        return self.run.ticks

    @property
    def policy_calls(self) -> int:
        return self.run.pipeline.requests

    def rejections(self) -> dict[str, int]:
        """Chunks refused at submission plus chunks dropped from the queue, by reason (all reasons)."""
        m = self.run.metrics
        return {r: m.rejected.get(r, 0) + m.dropped.get(r, 0) for r in REASONS}

    def furthest_phase(self, order: Sequence[str]) -> str:
        """The furthest phase in task order the episode reached (where a failed one died)."""
        rank = {p: i for i, p in enumerate(order)}
        return max(self.phases, key=lambda p: rank.get(p, -1), default=order[0] if order else "")


def rollout(
    env: envs.SimEnv,
    policy: LoadedPolicy,
    seed: int,
    contract: TimingContract,
    *,
    task_card: TaskCard,
    state_key: str,
    epoch: str | None,
    profile: FaultProfile | None = None,
    fault_seed: int | None = None,
    predict: Callable | None = None,
    expert: Proposer | None = None,
    authority: AuthorityFn | None = None,
    send: SendFn | None = None,
) -> Episode:
    """Roll ``policy`` out through the chunk executor in ``env`` from ``seed`` (until done or the horizon).

    ``contract``: the policy's timing contract (``timing.derive_contract``); ``profile``: the
    fault profile (default: the contract's nominal one); ``fault_seed``: the fault draws' seed
    (default: derived from ``seed``); ``predict``: history -> (K, A), default the policy's own
    ``predict_chunk`` (pass a timed wrapper to measure it); ``expert``: shown every state
    (``SimPlant.expert_action``); ``authority`` / ``send``: see the module doc.
    """
    c = contract.for_epoch(epoch)
    plant = SimPlant(env, seed, task_card=task_card, epoch=epoch, state_key=state_key, expert=expert)
    policy.reset()
    current = plant.reset()
    c = c.starting_at(env.command_in_force())  # absolute modes hold it until the first chunk runs
    pipe = ChunkPipeline(predict or policy_fn(policy), profile or c.nominal_profile(), c.executor, c.stamp,
                         fault_seed if fault_seed is not None else default_fault_seed(seed), replan=True)
    phases: list[str] = []
    for tick in range(env.horizon):
        who = Authority.AUTONOMOUS if authority is None else authority(tick, current, plant)
        phases.append(current.phase)
        out = pipe.step(current, who)
        current = plant.step(out.action if send is None else send(tick, current, out, plant))
        if current.done:
            break
    log = getattr(policy, "episode_log", None)  # a LoadedPolicy's; a test's or efficacy's wrapper may lack it
    return Episode(seed=seed, epoch=epoch, init_bin=env.init_bin, run=pipe.result(done=current.done,
                                                                                     success=plant.success),
                   records=plant.records, phases=phases, replans=pipe.replans,
                   policy_log=log() if callable(log) else None)


def default_fault_seed(episode_seed: int) -> int:
    """One fault stream per episode seed, shared by every profile: drops nest as the rate grows."""
    return int(np.random.SeedSequence([episode_seed, 0xD1]).generate_state(1)[0])


def episode_epoch(epochs: Sequence[str], i: int) -> str | None:
    """The calibration epoch of a gate's ``i``-th episode: the held-out epochs, cycled."""
    return epochs[i % len(epochs)] if epochs else None
