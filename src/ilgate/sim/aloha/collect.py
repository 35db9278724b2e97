"""Scripted ALOHA transfer-cube episodes written as a LeRobotDataset v3 with ilgate's sidecar.

Episode i is seed ``seed + i``: the expert's plan for that seed (``expert.scripted_targets``)
replayed in ``AlohaSimEnv`` from the same cube pose, every one of its 400 steps recorded (as ACT
records them: the episode does not stop when gym-aloha's reward first reaches 4, which happens
mid-handover, when the left fingers first touch the lifted cube). A frame is the observation
shown (``observation.state`` (14,), ``observation.images.<camera>`` (H, W, 3) uint8, stored as
lerobot video), the joint target sent on it (``action`` (14,)) and the evaluator's phase.
Failed episodes are kept, labelled success=false.

The dataset is built in a staging folder beside ``out`` and renamed into place, so ``out`` is
either absent or complete, like ``ilgate.sim.writer.DatasetWriter``, whose camera support this
module will move onto when it lands (the sidecar and metadata are written the same way).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ilgate.errors import IlgateError, UsageError
from ilgate.fsio import atomic_write_json, make_dirs
from ilgate.release.manifest import SIDECAR
from ilgate.sim.aloha.env import INSTRUCTION, TASK, AlohaSimEnv, Camera, TransferCubePhase
from ilgate.sim.aloha.expert import ScriptedEpisode, scripted_targets
from ilgate.sim.tasks.base import ACTION_KEY, PHASE_KEY, STATE_KEY
from ilgate.sim.writer import canonical_metadata, check_out

GROUPS = {"operator": "scripted", "calibration_epoch": "cal0", "scene": "default", "object": "cube"}


def features(env: AlohaSimEnv) -> dict[str, dict]:
    """lerobot's feature spec of the recorded frames; ``names`` carry the component order."""
    cam = env.camera
    vec = lambda names: {"dtype": "float32", "shape": (len(names),), "names": list(names)}  # noqa: E731
    return {
        cam.key: {"dtype": "video", "shape": (cam.height, cam.width, 3),
                  "names": ["height", "width", "channels"]},
        STATE_KEY: vec(env.joint_names),
        ACTION_KEY: vec(env.task_card.action_names),
        PHASE_KEY: {"dtype": "int64", "shape": (1,), "names": ["phase"]},
    }


def replay(env: AlohaSimEnv, plan: ScriptedEpisode, record: Callable[[dict], None] | None = None) -> dict:
    """Replay ``plan`` in ``env`` from its seed; ``record(frame)`` receives each frame. Its facts."""
    obs = env.reset(plan.seed)
    if not np.allclose(env.box_pose(), plan.box_pose):
        raise RuntimeError(f"seed {plan.seed}: the env placed the cube at {env.box_pose()[:3]}, "
                           f"the plan at {plan.box_pose[:3]}")
    phases = TransferCubePhase(env.task_card.phases)
    index = {name: i for i, name in enumerate(env.task_card.phases)}
    steps = min(env.horizon, len(plan.targets) - 1)  # ACT drops the plan's last row too
    first_success, peak_force, projected = None, 0.0, 0
    for t in range(steps):
        action = np.asarray(plan.targets[t], dtype=np.float32)
        frame = {STATE_KEY: obs[STATE_KEY], env.camera.key: obs[env.camera.key], ACTION_KEY: action,
                 PHASE_KEY: np.array([index[phases.phase(env)]], dtype=np.int64)}
        result = env.step(action)
        if record is not None:
            record(frame)
        if result.success and first_success is None:
            first_success = t + 1
        peak_force = max(peak_force, result.contact_force)
        projected += int(result.projection_active)
        obs = result.obs
    return {"success": first_success is not None, "frames": steps, "init_bin": env.init_bin,
            "first_success_step": first_success, "final_reward": env.reward_level(),
            "peak_contact_force": peak_force, "projected_steps": projected}


def collect(episodes: int, seed: int, out: Path, *, camera: Camera | None = None, shadows: bool = False,
            on_episode: Callable[[int, dict], None] | None = None) -> dict:
    """Collect ``episodes`` scripted transfer-cube episodes (seeds seed, seed+1, …) into ``out``."""
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise UsageError(f"--seed must be non-negative (gym-aloha seeds numpy with it), got {seed}")
    out = Path(out).absolute()
    check_out(out)
    t0 = time.perf_counter()
    env = AlohaSimEnv(seed, camera=camera, shadows=shadows)
    staging = out.parent / f".{out.name}.staging-{os.getpid()}"
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy import, only when writing

    try:
        if staging.exists():
            shutil.rmtree(staging)
        make_dirs(out.parent)
        try:
            ds = LeRobotDataset.create(repo_id=f"ilgate/{TASK}", root=staging, fps=env.task_card.fps,
                                       features=features(env), robot_type="aloha", use_videos=True)
        except OSError as exc:
            raise IlgateError(f"--out {out}: cannot write a dataset there ({exc.strerror or exc})") from exc
        sidecar, frames, successes, per_episode = {}, 0, 0, []
        for i in range(episodes):
            t_ep = time.perf_counter()
            plan = scripted_targets(seed + i)
            facts = replay(env, plan, lambda frame: ds.add_frame({**frame, "task": INSTRUCTION}))
            ds.save_episode()
            facts = {**facts, "plan_s": plan.wall_s, "wall_s": time.perf_counter() - t_ep}
            sidecar[str(i)] = {"groups": dict(GROUPS), "seed": seed + i, "init_bin": facts["init_bin"],
                               "success": facts["success"], "noise_sigma": 0.0}
            frames += facts["frames"]
            successes += int(facts["success"])
            per_episode.append({"seed": seed + i, **facts})
            if on_episode is not None:
                on_episode(i, facts)
        ds.finalize()
        canonical_metadata(staging)
        atomic_write_json(staging / SIDECAR, {"task_card": env.task_card.model_dump(mode="json"),
                                              "episodes": sidecar})
        if out.exists():
            out.rmdir()  # empty (checked above); rename cannot replace it on every platform
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        env.close()
    wall = time.perf_counter() - t0
    return {"task": TASK, "out": str(out), "episodes": episodes, "frames": frames, "seed": seed,
            "camera": {"name": env.camera.name, "height": env.camera.height, "width": env.camera.width},
            "successes": successes, "success_rate": successes / episodes, "wall_s": wall,
            "per_episode": per_episode}


__all__ = ["GROUPS", "collect", "features", "replay"]
