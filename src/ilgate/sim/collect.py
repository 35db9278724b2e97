"""`ilgate collect`: scripted demonstrations written as a LeRobotDataset v3 with its sidecar.

Each episode is one (seed, operator, calibration epoch, scene). The assignment cycles over the
chosen operators, epochs and scenes (default: every one the task has): the first n_epochs
episodes already hold every calibration epoch (so the default split, one held-out epoch, works
on a handful of episodes) and n_ops × n_epochs episodes every operator × epoch pair. With
k = i mod (n_ops · n_epochs) and L = lcm(n_ops, n_epochs):
operator = ops[k mod n_ops], epoch = epochs[(k + k div L) mod n_epochs], scene = scenes[i mod n_scenes].

``controller`` picks the action space (``ilgate.sim.controllers``: osc_pose, the default, or
joint_position); the scripted experts decide in task space under both, and the task card says
which space the actions are in.

``noise`` > 0 is DART (Laskey et al. 2017; seed 004 §2.1): Gaussian noise of that σ is added
to the pose part of the action *executed*, so the expert visits and labels states just off its
own path, while the recorded ``action`` stays the expert's clean label; ``sent_action`` is what
reached the controller and every frame records the σ it ran under (``noise_sigma``). σ is in
normalised OSC units under every controller: the noise is drawn as a task-space step and mapped
into the controller's space (``Controller.perturb``; for joint targets, through the same
Jacobian as the label), so one σ means the same motion whichever space records it.

The dataset is written through :class:`ilgate.sim.writer.DatasetWriter`: ``out`` is either
absent or complete. Failed episodes are kept, labelled success=false.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ilgate.errors import UsageError
from ilgate.parallel import SERIAL, Parallel, WorkerLocal, map_jobs
from ilgate.sim import registry
from ilgate.sim.aloha import collect as aloha_collect
from ilgate.sim.cameras import IMAGE_PREFIX, CameraSpec, camera_cards, check_names, parse_cameras
from ilgate.sim.controllers import get_controller
from ilgate.sim.envs import SimEnv, apply_bias, make_env, task_card
from ilgate.sim.tasks import (
    ACTION_KEY,
    ENV_STATE_KEY,
    EPOCHS,
    LABEL_SOURCE_KEY,
    LABEL_SOURCES,
    NOISE_KEY,
    PHASE_KEY,
    PROJECTION_KEY,
    SCENES,
    SENT_KEY,
    STATE_KEY,
    Task,
    get_task,
)
from ilgate.sim.writer import DatasetWriter, check_out, features

POSE_DIMS = 6  # DART perturbs the task-space motion; the gripper command stays the expert's
NOISE_STREAM = 0xDA27  # the noise generator of episode seed s is default_rng([s, NOISE_STREAM])


@dataclass(frozen=True)
class Plan:
    """Which operators, calibration epochs and scenes the episodes cycle over."""

    operators: tuple[str, ...]
    epochs: tuple[str, ...]
    scenes: tuple[str, ...]

    def groups(self, task: Task, index: int) -> dict[str, str]:
        """The group values of episode ``index`` (see the module docstring for the cycle)."""
        n_ops, n_epochs = len(self.operators), len(self.epochs)
        k = index % (n_ops * n_epochs)
        epoch = (k + k // math.lcm(n_ops, n_epochs)) % n_epochs
        return {"operator": self.operators[k % n_ops], "calibration_epoch": self.epochs[epoch],
                "scene": self.scenes[index % len(self.scenes)], "object": task.object}


def _choose(option: str, asked: Sequence[str] | None, known: Sequence[str], what: str) -> tuple[str, ...]:
    if asked is None:
        return tuple(known)
    chosen = tuple(dict.fromkeys(a.strip() for a in asked if a.strip()))
    if not chosen:
        raise UsageError(f"{option} needs at least one {what}; choose from {', '.join(known)}")
    unknown = [a for a in chosen if a not in known]
    if unknown:
        raise UsageError(f"{option}: unknown {what} {unknown[0]!r}; choose from {', '.join(known)}")
    return chosen


def make_plan(task: Task, operators: Sequence[str] | None = None, epochs: Sequence[str] | None = None,
              scenes: Sequence[str] | None = None) -> Plan:
    """The plan for the chosen values (None: all of them); unknown names are usage errors."""
    if not task.operators:
        raise UsageError(f"task {task.name!r} has no scripted expert to collect with")
    return Plan(operators=_choose("--operators", operators, task.operators, "operator"),
                epochs=_choose("--calibration-epochs", epochs, tuple(task.calibration), "calibration epoch"),
                scenes=_choose("--scenes", scenes, tuple(SCENES), "scene"))


def assignment(task: Task, index: int, plan: Plan | None = None) -> dict[str, str]:
    """The group values of episode ``index`` under ``plan`` (default: every operator, epoch, scene)."""
    return (plan or Plan(task.operators, tuple(EPOCHS), tuple(SCENES))).groups(task, index)


def demo_frame(observed: dict, label, result, phase_index: int, noise: float, source: str = "demo") -> dict:
    """One dataset frame: what was observed, the clean label, what was sent, and its provenance."""
    images = {k: v for k, v in observed.items() if k.startswith(IMAGE_PREFIX)}  # (H, W, 3) uint8 each
    return {
        **images,
        STATE_KEY: observed[STATE_KEY],  # (21,)
        ENV_STATE_KEY: observed[ENV_STATE_KEY],  # (12 + task extras,)
        ACTION_KEY: np.asarray(label, dtype=np.float32),  # (A,) the expert's proposal: the label
        SENT_KEY: np.asarray(result.sent_action, dtype=np.float32),  # (A,)
        PROJECTION_KEY: np.array([float(result.projection_active)], dtype=np.float32),
        NOISE_KEY: np.array([noise], dtype=np.float32),
        PHASE_KEY: np.array([phase_index], dtype=np.int64),
        LABEL_SOURCE_KEY: np.array([LABEL_SOURCES.index(source)], dtype=np.int64),
    }


def run_episode(env: SimEnv, expert, epoch: str, seed: int, record: Callable[[dict], None] | None = None,
                noise: float = 0.0) -> dict:
    """Roll one expert episode; `record(frame)` receives each observed frame. Returns its facts.

    With ``noise`` > 0 the executed action is the label plus a N(0, noise²) task-space step
    (``Controller.perturb``)."""
    obs = env.reset(seed=seed)
    expert.reset(env)
    rng = np.random.default_rng([seed, NOISE_STREAM]) if noise > 0 else None
    phase_index = {name: i for i, name in enumerate(env.task_card.phases)}
    frames, result = 0, None
    while result is None or not result.done:
        action, phase = expert.act(env)
        executed = np.asarray(action, dtype=np.float64)
        if rng is not None:
            executed = env.controller.perturb(env, executed, rng.normal(0.0, noise, POSE_DIMS))
        observed = apply_bias(obs, env.task_card, epoch)
        result = env.step(executed)
        if record is not None:
            record(demo_frame(observed, action, result, phase_index[phase], noise))
        obs = result.obs
        frames += 1
    return {"success": bool(result.success), "frames": frames, "init_bin": env.init_bin}


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    # On stderr: stdout carries the command's result (text or --json).
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[status]}"), TimeRemainingColumn(),
                    console=Console(stderr=True), disable=not enabled)


def collect(task: str | Task, episodes: int, seed: int, out: Path, progress: bool = True, *,
            operators: Sequence[str] | None = None, epochs: Sequence[str] | None = None,
            scenes: Sequence[str] | None = None, noise: float = 0.0, parallel: Parallel = SERIAL,
            controller: str | None = None, cameras: str | Sequence[CameraSpec] | None = None) -> dict:
    """Collect `episodes` scripted episodes of `task` (seeds seed, seed+1, …) into `out`, in
    `controller`'s action space (default osc_pose), rendering ``cameras`` (``NAME[:HxW],…``)
    each control tick as video features.

    parallel: the episodes run on workers (each with its own environment) and are written in
    episode order here, so the dataset is the same bytes on any worker count.

    A task of another simulator (``sim.registry``: ALOHA's transfer cube) collects with its own
    scripted expert (``sim.aloha.collect``): serially, one camera, none of the robosuite options."""
    other = isinstance(task, str) and registry.has_simulator(task) and registry.get_simulator(task).backend
    if other == "gym-aloha":
        return _collect_aloha(episodes, seed, out, progress, operators=operators, epochs=epochs,
                              scenes=scenes, noise=noise, controller=controller, cameras=cameras)
    task = get_task(task) if isinstance(task, str) else task
    plan = make_plan(task, operators, epochs, scenes)
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise UsageError(f"--seed must be non-negative (robosuite seeds numpy with it), got {seed}")
    if not (noise >= 0 and np.isfinite(noise)):
        raise UsageError(f"--noise must be a non-negative σ (normalised action units), got {noise}")
    ctrl = get_controller(controller)
    cams = parse_cameras(cameras) if cameras is None or isinstance(cameras, str) else list(cameras)
    out = Path(out).absolute()
    check_out(out)
    card = task_card(task, ctrl)
    if cams:
        card = card.model_copy(update={"cameras": camera_cards(cams)})
        # A camera the scene lacks is refused before any worker starts or anything is written. The
        # probe draws nothing: a GL context made here would be inherited, broken, by forked workers.
        probe = make_env(task, seed, horizon=task.horizon, controller=ctrl)
        try:
            check_names(probe.raw.sim.model._model, cams)
        finally:
            probe.close()
    t0 = time.perf_counter()

    def episode(i: int, local: WorkerLocal) -> tuple[list[dict], dict]:
        """One expert episode on this worker's own environment: its frames and facts (written
        in episode order by the caller, so the dataset is the same bytes on any worker count)."""
        groups = plan.groups(task, i)
        ep_seed = seed + i
        env = local.get(("collect", task.name, groups["scene"], ctrl.name, tuple(cams)),
                        lambda: make_env(task, ep_seed, scene=groups["scene"], horizon=task.horizon,
                                         controller=ctrl, cameras=cams))
        expert = task.make_expert(groups["operator"])
        recorded: list[dict] = []
        facts = run_episode(env, expert, groups["calibration_epoch"], ep_seed, recorded.append, noise=noise)
        return recorded, {**facts, "groups": groups, "seed": ep_seed}

    sidecar_eps, per_op, frames = {}, {op: [0, 0] for op in plan.operators}, 0
    with DatasetWriter(out, card, f"ilgate/{task.name}", task.instruction) as writer, \
            _progress(progress) as bar:
        job = bar.add_task(f"collect {task.name} ({parallel.describe()})", total=episodes, status="")
        done = map_jobs(episode, list(range(episodes)), parallel, lambda n: bar.update(job, advance=n))
        for i, (recorded, facts) in enumerate(done):
            for frame in recorded:
                writer.add(frame)
            writer.end_episode()
            groups = facts["groups"]
            frames += facts["frames"]
            per_op[groups["operator"]][0] += 1
            per_op[groups["operator"]][1] += int(facts["success"])
            sidecar_eps[str(i)] = {"groups": groups, "seed": facts["seed"], "init_bin": facts["init_bin"],
                                   "success": facts["success"], "noise_sigma": float(noise)}
        ok = sum(s for _, s in per_op.values())
        bar.update(job, status=f"success {ok}/{episodes}")
        writer.commit(sidecar_eps)
        card = writer.card
    wall = time.perf_counter() - t0
    successes = sum(s for _, s in per_op.values())
    return {
        "task": task.name,
        "controller": ctrl.name,
        "cameras": [c.model_dump(mode="json") for c in card.cameras],
        "out": str(out),
        "episodes": episodes,
        "frames": frames,
        "seed": seed,
        "operators": list(plan.operators),
        "calibration_epochs": list(plan.epochs),
        "scenes": list(plan.scenes),
        "noise": float(noise),
        "successes": successes,
        "success_rate": successes / episodes,
        "per_operator": {
            op: {"episodes": n, "successes": s, "success_rate": (s / n if n else None)}
            for op, (n, s) in per_op.items()
        },
        "wall_s": wall,
        "frames_per_s": frames / wall if wall > 0 else None,
    }


def _collect_aloha(episodes: int, seed: int, out: Path, progress: bool, *, operators, epochs, scenes,
                   noise: float, controller: str | None, cameras) -> dict:
    """ALOHA's scripted transfer cube through ``ilgate collect``; options that do not apply are refused."""
    given = [opt for opt, v in (("--operators", operators), ("--calibration-epochs", epochs),
                                ("--scenes", scenes)) if v is not None]
    if noise:
        given.append("--noise")
    if controller is not None and get_controller(controller).name != "joint_position":
        given.append(f"--controller {controller}")
    if given:
        raise UsageError(f"{', '.join(given)} do(es) not apply to {aloha_collect.TASK} (one scripted expert, "
                         "one scene, no calibration epochs, no DART; actions are absolute joint targets)")
    if cameras is not None and not isinstance(cameras, str):
        cameras = ",".join(f"{c.name}:{c.height}x{c.width}" for c in cameras)
    camera = aloha_collect.cli_camera(cameras)
    with _progress(progress) as bar:
        job = bar.add_task(f"collect {aloha_collect.TASK} (serial)", total=episodes, status="")
        ok = [0]

        def advance(i: int, facts: dict) -> None:
            ok[0] += int(facts["success"])
            bar.update(job, advance=1, status=f"success {ok[0]}/{i + 1}")

        summary = aloha_collect.collect(episodes, seed, out, camera=camera, on_episode=advance)
    return {**summary, "operators": ["scripted"], "calibration_epochs": [], "scenes": ["default"],
            "noise": 0.0}


__all__ = [
    "NOISE_STREAM",
    "Plan",
    "assignment",
    "collect",
    "demo_frame",
    "features",
    "make_plan",
    "run_episode",
]
