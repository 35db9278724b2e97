"""`ilgate collect`: scripted demonstrations written as a LeRobotDataset v3 with its sidecar.

Each episode is one (seed, operator, calibration epoch, scene). The assignment cycles so that
a dozen episodes already hold every operator × epoch pair and both scenes, which lets a split
hold out one operator *and* one epoch and still leave train and test non-empty:
operator = i % 3, epoch = (i // 3) % 3, scene = i % 2.

The dataset is written into a staging folder beside ``out`` and renamed into place at the end,
so ``out`` is either absent or complete. Failed episodes are kept, labelled success=false.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ilgate.errors import UsageError
from ilgate.fsio import atomic_write_json
from ilgate.release.manifest import SIDECAR, TaskCard
from ilgate.sim.envs import SimEnv, apply_bias, make_env
from ilgate.sim.tasks import (ACTION_KEY, ENV_STATE_KEY, EPOCHS, PHASE_KEY, PROJECTION_KEY, SCENES,
                              SENT_KEY, STATE_KEY, Task, get_task)


def assignment(task: Task, index: int) -> dict[str, str]:
    """The group values of episode `index` (see the module docstring for the cycle)."""
    ops = task.operators
    scenes = tuple(SCENES)
    return {"operator": ops[index % len(ops)], "calibration_epoch": EPOCHS[(index // len(ops)) % len(EPOCHS)],
            "scene": scenes[index % len(scenes)], "object": task.object}


def features(card: TaskCard) -> dict[str, dict]:
    """lerobot feature spec; `names` carry the documented component order."""
    layout = card.observation_layout
    vec = lambda names: {"dtype": "float32", "shape": (len(names),), "names": list(names)}  # noqa: E731
    return {
        STATE_KEY: vec(layout[STATE_KEY]),
        ENV_STATE_KEY: vec(layout[ENV_STATE_KEY]),
        ACTION_KEY: vec(card.action_names),
        SENT_KEY: vec(card.action_names),
        PROJECTION_KEY: vec(["projection_active"]),
        PHASE_KEY: {"dtype": "int64", "shape": (1,), "names": ["phase"]},
    }


def run_episode(env: SimEnv, expert, epoch: str, seed: int, record=None) -> dict:
    """Roll one expert episode; `record(frame)` receives each observed frame. Returns its facts."""
    obs = env.reset(seed=seed)
    expert.reset(env)
    phase_index = {name: i for i, name in enumerate(env.task_card.phases)}
    frames, result = 0, None
    while result is None or not result.done:
        action, phase = expert.act(env)
        observed = apply_bias(obs, env.task_card, epoch)
        result = env.step(action)
        if record is not None:
            record({
                STATE_KEY: observed[STATE_KEY],  # (16,)
                ENV_STATE_KEY: observed[ENV_STATE_KEY],  # (10,)
                ACTION_KEY: np.asarray(action, dtype=np.float32),  # (7,) the proposal
                SENT_KEY: result.sent_action,  # (7,)
                PROJECTION_KEY: np.array([float(result.projection_active)], dtype=np.float32),
                PHASE_KEY: np.array([phase_index[phase]], dtype=np.int64),
            })
        obs = result.obs
        frames += 1
    return {"success": bool(result.success), "frames": frames, "init_bin": env.init_bin}


@contextlib.contextmanager
def _skip_image_embedding(feature_spec: dict):
    """lerobot's writer maps `embed_table_storage` over every row (`batched=False`) before the
    parquet write: ~4 ms a frame here, as long as the simulation itself. Without image
    features it is the identity, so skip it; everything else of the writer runs unchanged."""
    from lerobot.datasets import dataset_writer

    if any(ft["dtype"] in ("image", "video") for ft in feature_spec.values()):
        yield
        return
    original = dataset_writer.embed_images
    dataset_writer.embed_images = lambda dataset: dataset
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out} already exists and is not an empty folder; choose a new path")


def _progress(enabled: bool):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    # On stderr: stdout carries the command's result (text or --json).
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[status]}"), TimeRemainingColumn(),
                    console=Console(stderr=True), disable=not enabled)


def collect(task: str | Task, episodes: int, seed: int, out: Path, progress: bool = True) -> dict:
    """Collect `episodes` scripted episodes of `task` (seeds seed, seed+1, …) into `out`."""
    task = get_task(task) if isinstance(task, str) else task
    if not task.operators:
        raise UsageError(f"task {task.name!r} has no scripted expert to collect with")
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise UsageError(f"--seed must be non-negative (robosuite seeds numpy with it), got {seed}")
    out = Path(out).absolute()
    _check_out(out)
    card = task.task_card()
    staging = out.parent / f".{out.name}.staging-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    out.parent.mkdir(parents=True, exist_ok=True)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy import, only when collecting

    t0 = time.perf_counter()
    spec_features = features(card)
    try:
        ds = LeRobotDataset.create(repo_id=f"ilgate/{task.name}", root=staging, fps=card.fps,
                                   features=spec_features, robot_type="panda", use_videos=False)
        def record(frame: dict) -> None:
            frame["task"] = task.instruction
            ds.add_frame(frame)

        envs: dict[str, SimEnv] = {}
        sidecar_eps, per_op, frames = {}, {op: [0, 0] for op in task.operators}, 0
        with _progress(progress) as bar, _skip_image_embedding(spec_features):
            job = bar.add_task(f"collect {task.name}", total=episodes, status="")
            for i in range(episodes):
                groups = assignment(task, i)
                ep_seed = seed + i
                if groups["scene"] not in envs:
                    envs[groups["scene"]] = make_env(task, ep_seed, scene=groups["scene"], horizon=task.horizon)
                expert = task.make_expert(groups["operator"], rng_seed=ep_seed)
                facts = run_episode(envs[groups["scene"]], expert, groups["calibration_epoch"], ep_seed, record)
                ds.save_episode()
                frames += facts["frames"]
                per_op[groups["operator"]][0] += 1
                per_op[groups["operator"]][1] += int(facts["success"])
                sidecar_eps[str(i)] = {"groups": groups, "seed": ep_seed, "init_bin": facts["init_bin"],
                                       "success": facts["success"]}
                ok = sum(s for _, s in per_op.values())
                bar.update(job, advance=1, status=f"success {ok}/{i + 1}")
        ds.finalize()
        for env in envs.values():
            env.close()
        atomic_write_json(staging / SIDECAR, {"task_card": card.model_dump(mode="json"), "episodes": sidecar_eps})
        if out.exists():
            out.rmdir()  # empty (checked above); rename cannot replace it on every platform
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    wall = time.perf_counter() - t0
    successes = sum(s for _, s in per_op.values())
    return {
        "task": task.name, "out": str(out), "episodes": episodes, "frames": frames, "seed": seed,
        "successes": successes, "success_rate": successes / episodes,
        "per_operator": {op: {"episodes": n, "successes": s, "success_rate": (s / n if n else None)}
                         for op, (n, s) in per_op.items()},
        "wall_s": wall, "frames_per_s": frames / wall if wall > 0 else None,
    }


__all__ = ["assignment", "collect", "features", "run_episode"]
