"""The simulated tasks: one ``Task`` per module, registered in ``TASKS``.

base    what every task shares (feature layout, calibration epochs, scenes) and the ``Task``,
        ``InitSampler`` and ``StatePhase`` a task module fills in
lift    Lift: the cube
square  NutAssemblySquare: the square nut onto the square peg

A new robosuite task is one module here and one line in ``TASKS`` (plus its scripted expert
under ``ilgate.sim.experts`` if it has one); nothing outside ``ilgate.sim`` names a task.
"""

from __future__ import annotations

from ilgate.errors import UsageError
from ilgate.sim.tasks.base import (
    ACTION_FRAME,
    ACTION_KEY,
    ACTION_NAMES,
    ACTION_UNITS,
    CALIBRATION,
    CONTACT_LIMIT,
    EEF_POS,
    ENV_STATE_KEY,
    EPOCHS,
    FPS,
    LABEL_SOURCE_KEY,
    LABEL_SOURCES,
    NOISE_KEY,
    OBJ_POS,
    OBJ_TO_EEF,
    PHASE_KEY,
    POS_SCALE,
    PROJECTION_KEY,
    ROT_SCALE,
    SCENES,
    SENT_KEY,
    STATE_KEY,
    STATE_NAMES,
    InitSampler,
    Scene,
    StatePhase,
    Task,
    TrueState,
    env_state_names,
)
from ilgate.sim.tasks.lift import LIFT
from ilgate.sim.tasks.square import SQUARE

TASKS: dict[str, Task] = {task.name: task for task in (LIFT, SQUARE)}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise UsageError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
    return TASKS[name]


__all__ = ["ACTION_FRAME", "ACTION_KEY", "ACTION_NAMES", "ACTION_UNITS", "CALIBRATION", "CONTACT_LIMIT",
           "EEF_POS", "ENV_STATE_KEY", "EPOCHS", "FPS", "LABEL_SOURCE_KEY", "LABEL_SOURCES", "NOISE_KEY",
           "OBJ_POS", "OBJ_TO_EEF", "PHASE_KEY", "POS_SCALE",
           "PROJECTION_KEY", "ROT_SCALE", "SCENES", "SENT_KEY", "STATE_KEY", "STATE_NAMES", "TASKS",
           "InitSampler", "Scene", "StatePhase", "Task", "TrueState", "env_state_names", "get_task"]
