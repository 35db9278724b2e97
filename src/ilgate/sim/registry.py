"""Which simulator runs a task: task name -> how to make its environment, its task card and its
phase tracker (and its scripted expert, where it has a reactive one).

The closed-loop gates (simulation, delay_drop, shadow), the gate file's simulator check, the
rollout plant and ``ilgate collect`` look a release's task up here instead of in
``ilgate.sim.tasks.TASKS``, so they never branch on task names: robosuite's tasks (lift, square)
go to ``sim.envs.SimEnv`` exactly as before, ``aloha_transfer_cube`` to lerobot's ALOHA
simulation (``sim.aloha.env.AlohaSimEnv``).

``Simulator.make_env(seed, *, scene, horizon, controller, cameras)`` takes the arguments
``sim.envs.make_env`` takes after the task; ``task_card(controller)`` is the card of the data the
simulator produces in that action space (what a release's card must agree with);
``phase_tracker(phases)`` has ``reset(env)`` / ``phase(env)``; ``make_expert(operator)`` is a
reactive scripted expert (``reset(env)`` / ``act(env)``), None where the task has none (ALOHA's
expert is a plan per seed, replayed, not a proposer that answers any state).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ilgate.errors import UsageError
from ilgate.release.manifest import CameraCard, TaskCard
from ilgate.sim import envs, tasks
from ilgate.sim.aloha import env as aloha_env
from ilgate.sim.cameras import CameraSpec


@dataclass(frozen=True)
class Simulator:
    name: str
    backend: str  # "robosuite" | "gym-aloha"
    make_env: Callable[..., Any]
    task_card: Callable[[str | None], TaskCard]
    phase_tracker: Callable[[Sequence[str]], Any]
    operators: tuple[str, ...] = ()
    make_expert: Callable[[str], Any] | None = None


def _robosuite(task: tasks.Task) -> Simulator:
    def make(seed: int, **kw) -> envs.SimEnv:
        if not kw.get("cameras"):
            kw.pop("cameras", None)  # the state-only call, exactly as before cameras existed
        return envs.make_env(task.name, seed, **kw)  # by name, as the gates always asked

    return Simulator(name=task.name, backend="robosuite", make_env=make,
                     task_card=lambda controller=None: envs.task_card(task, controller),
                     phase_tracker=task.phase_tracker, operators=tuple(task.operators),
                     make_expert=task.make_expert if task.operators else None)


ALOHA_CONTROLLERS = ("JOINT_POSITION", "joint_position")


def _aloha_camera(cameras: Sequence[CameraSpec | CameraCard]) -> aloha_env.Camera | None:
    """The one camera AlohaSimEnv draws: the one a checkpoint reads (None: the default camera)."""
    if len(cameras) > 1:
        names = ", ".join(c.name for c in cameras)
        raise UsageError(f"the ALOHA adapter draws one camera; asked for {names}")
    if not cameras:
        return None
    return aloha_env.Camera(cameras[0].name, int(cameras[0].height), int(cameras[0].width))


def _aloha_check(scene: str = "default", controller: str | None = None) -> None:
    if scene != "default":
        raise UsageError(f"the ALOHA transfer-cube scene has one scene, 'default'; got {scene!r}")
    if controller is not None and controller not in ALOHA_CONTROLLERS:
        raise UsageError(f"the ALOHA simulation takes absolute joint targets (JOINT_POSITION); "
                         f"got controller {controller!r}")


def _aloha_make(seed: int, *, scene: str = "default", horizon: int | None = None,
                controller: str | None = None,
                cameras: Sequence[CameraSpec | CameraCard] = ()) -> aloha_env.AlohaSimEnv:
    _aloha_check(scene, controller)
    return aloha_env.make_env(seed, camera=_aloha_camera(cameras), horizon=horizon)


@functools.lru_cache(maxsize=1)
def _aloha_card() -> TaskCard:
    """The card of ALOHA data (without cameras: a collection adds the one it drew). It is read
    off the scene's model, so one environment is made, once per process."""
    env = aloha_env.AlohaSimEnv(camera=aloha_env.Camera(aloha_env.DEFAULT_CAMERA, 8, 8))
    try:
        return env.task_card
    finally:
        env.close()


def _aloha_task_card(controller: str | None = None) -> TaskCard:
    _aloha_check(controller=controller)
    return _aloha_card()


ALOHA = Simulator(name=aloha_env.TASK, backend="gym-aloha", make_env=_aloha_make, task_card=_aloha_task_card,
                  phase_tracker=aloha_env.TransferCubePhase)

SIMULATORS: dict[str, Simulator] = {**{name: _robosuite(t) for name, t in tasks.TASKS.items()},
                                    ALOHA.name: ALOHA}


def known() -> list[str]:
    return list(SIMULATORS)


def has_simulator(card_or_task: TaskCard | str) -> bool:
    """Whether ``card_or_task`` can be rolled out here (a card also needs an ``env_name``)."""
    if isinstance(card_or_task, TaskCard):
        return bool(card_or_task.env_name) and card_or_task.task in SIMULATORS
    return card_or_task in SIMULATORS


def get_simulator(task: str) -> Simulator:
    if task not in SIMULATORS:
        raise UsageError(f"task {task!r} has no simulator here (known: {', '.join(SIMULATORS)})")
    return SIMULATORS[task]


def make_env(task: str, seed: int, **kw) -> Any:
    """``task``'s environment (robosuite's ``SimEnv`` or ``AlohaSimEnv``), keyword arguments as
    ``sim.envs.make_env``'s."""
    return get_simulator(task).make_env(seed, **kw)


def task_card(task: str, controller: str | None = None) -> TaskCard:
    return get_simulator(task).task_card(controller)


def phase_tracker(task: str, phases: Sequence[str]) -> Any:
    return get_simulator(task).phase_tracker(phases)


def make_expert(task: str, operator: str | None) -> Any | None:
    """``task``'s reactive scripted expert in ``operator``'s style (else its first), or None."""
    sim = get_simulator(task)
    if sim.make_expert is None or not sim.operators:
        return None
    return sim.make_expert(operator if operator in sim.operators else sim.operators[0])


def operators(task: str) -> tuple[str, ...]:
    return get_simulator(task).operators if task in SIMULATORS else ()


__all__ = ["SIMULATORS", "Simulator", "get_simulator", "has_simulator", "known", "make_env", "make_expert",
           "operators", "phase_tracker", "task_card"]
