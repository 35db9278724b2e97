"""Scripted ALOHA transfer-cube episodes written as a LeRobotDataset v3 with ilgate's sidecar.

Episode i is seed ``seed + i``: the expert's plan for that seed (``expert.scripted_targets``)
replayed in ``AlohaSimEnv`` from the same cube pose, every one of its 400 steps recorded (as ACT
records them: the episode does not stop when gym-aloha's reward first reaches 4, which happens
mid-handover, when the left fingers first touch the lifted cube). A frame is the observation
shown (``observation.state`` (14,), ``observation.images.<camera>`` (H, W, 3) uint8, stored as
lerobot video), the joint target sent on it (``action`` (14,), the label), what reached the
actuators (``sent_action``), whether the projection changed it, the DART σ (always 0 here), the
evaluator's phase and the label source (demo): the columns of ``ilgate collect``'s robosuite
data, less the privileged ``observation.environment_state`` (the ALOHA card has none). Failed
episodes are kept, labelled success=false.

The dataset is written through ``ilgate.sim.writer.DatasetWriter``, like robosuite's: ``out`` is
either absent or complete, and the task card lists the camera (``CameraCard``) with the encoding
lerobot's writer used.

Groups. The scene has no calibration epochs (no sensor bias is modelled), so the episodes carry
no ``calibration_epoch`` group: recording a single one would give the default split nothing to
hold out. Their groups are operator (scripted), scene and object, and ``init_bin`` (the cube's
placement quadrant) is an episode attribute. The default freeze split is then the seeded
80/10/10 over episodes (``release.splits``): test holds out unseen placements from the same
distribution, as ACT's evaluation draws them; ``--split-by init_bin`` is the
placement-extrapolation study (train never sees one quadrant).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import CameraCard, TaskCard
from ilgate.sim.aloha.env import INSTRUCTION, TASK, AlohaSimEnv, Camera, TransferCubePhase
from ilgate.sim.aloha.expert import ScriptedEpisode, scripted_targets
from ilgate.sim.cameras import CameraSpec, parse_cameras
from ilgate.sim.tasks.base import (
    ACTION_KEY,
    LABEL_SOURCE_KEY,
    LABEL_SOURCES,
    NOISE_KEY,
    PHASE_KEY,
    PROJECTION_KEY,
    SENT_KEY,
    STATE_KEY,
)
from ilgate.sim.writer import DatasetWriter, check_out
from ilgate.sim.writer import features as writer_features

GROUPS = {"operator": "scripted", "scene": "default", "object": "cube"}
# ``ilgate collect --task aloha_transfer_cube``'s camera when --cameras is not given (or names no size):
# the top camera at 48x64 (4:3 like gym-aloha's 480x640). Rendering costs about the same at 96x128
# (a frame's cost is mostly fixed), but a CPU trains ACT's ResNet-18 on 48x64 frames ~4x faster.
CLI_HEIGHT, CLI_WIDTH = 48, 64
SEES = {"top": "both arms, the table and the cube from straight above the workspace"}
ROBOT_TYPE = "aloha"


def camera_card(camera: Camera) -> CameraCard:
    """The task card's entry for ``camera`` (``sim.cameras.camera_cards``' fields, ALOHA's renderer)."""
    return CameraCard(name=camera.name, key=camera.key, height=camera.height, width=camera.width,
                      sees=SEES.get(camera.name, ""),
                      encoding={"renderer": "mujoco", "render_samples": "0", "shadows": "off"})


def card_with_camera(env: AlohaSimEnv) -> TaskCard:
    """``env``'s task card listing the camera it draws (what a collection's sidecar records)."""
    cam = camera_card(env.camera)
    if env._shadows:
        cam = cam.model_copy(update={"encoding": {**cam.encoding, "shadows": "on"}})
    return env.task_card.model_copy(update={"cameras": [cam]})


def cli_camera(cameras: str | None) -> Camera:
    """``--cameras`` for ALOHA: one camera, ``NAME[:HxW]`` (default top, 48x64 when no size is given)."""
    if cameras is None:
        return Camera("top", CLI_HEIGHT, CLI_WIDTH)
    items = [t.strip() for t in cameras.split(",")]
    specs: list[CameraSpec] = parse_cameras(cameras)
    if len(specs) != 1:
        raise UsageError(f"--cameras: the ALOHA adapter draws one camera, got {len(specs)} ({cameras})")
    (spec,) = specs
    if ":" not in items[0]:
        return Camera(spec.name, CLI_HEIGHT, CLI_WIDTH)
    return Camera(spec.name, spec.height, spec.width)


def features(env: AlohaSimEnv) -> dict[str, dict]:
    """lerobot's feature spec of the recorded frames (the writer's, from the card with its camera)."""
    return writer_features(card_with_camera(env))


def replay(env: AlohaSimEnv, plan: ScriptedEpisode, record: Callable[[dict], None] | None = None) -> dict:
    """Replay ``plan`` in ``env`` from its seed; ``record(frame)`` receives each frame. Its facts."""
    obs = env.reset(plan.seed)
    if not np.allclose(env.box_pose(), plan.box_pose):
        raise RuntimeError(f"seed {plan.seed}: the env placed the cube at {env.box_pose()[:3]}, "
                           f"the plan at {plan.box_pose[:3]}")
    phases = TransferCubePhase(env.task_card.phases)
    index = {name: i for i, name in enumerate(env.task_card.phases)}
    demo = np.array([LABEL_SOURCES.index("demo")], dtype=np.int64)
    steps = min(env.horizon, len(plan.targets) - 1)  # ACT drops the plan's last row too
    first_success, peak_force, peak_raw, projected, events = None, 0.0, 0.0, 0, 0
    limit = float(env.task_card.safety.contact_force_limit)  # type: ignore[union-attr]
    for t in range(steps):
        action = np.asarray(plan.targets[t], dtype=np.float32)
        phase = np.array([index[phases.phase(env)]], dtype=np.int64)
        shown = {STATE_KEY: obs[STATE_KEY], env.camera.key: obs[env.camera.key]}
        result = env.step(action)
        if record is not None:
            record({**shown, ACTION_KEY: action,
                    SENT_KEY: np.asarray(result.sent_action, dtype=np.float32),
                    PROJECTION_KEY: np.array([float(result.projection_active)], dtype=np.float32),
                    NOISE_KEY: np.zeros(1, dtype=np.float32), PHASE_KEY: phase, LABEL_SOURCE_KEY: demo})
        if result.success and first_success is None:
            first_success = t + 1
        peak_force = max(peak_force, result.contact_force)  # filtered (the card's limit is on it)
        peak_raw = max(peak_raw, env.peak_force)
        events += int(result.contact_force > limit)
        projected += int(result.projection_active)
        obs = result.obs
    return {"success": first_success is not None, "frames": steps, "init_bin": env.init_bin,
            "first_success_step": first_success, "final_reward": env.reward_level(),
            "peak_contact_force": peak_force, "peak_raw_contact_force": peak_raw,
            "contact_events": events, "projected_steps": projected}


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
    try:
        card = card_with_camera(env)
        sidecar, frames, successes, per_episode = {}, 0, 0, []
        with DatasetWriter(out, card, f"ilgate/{TASK}", INSTRUCTION, robot_type=ROBOT_TYPE) as writer:
            for i in range(episodes):
                t_ep = time.perf_counter()
                plan = scripted_targets(seed + i)
                facts = replay(env, plan, writer.add)
                writer.end_episode()
                facts = {**facts, "plan_s": plan.wall_s, "wall_s": time.perf_counter() - t_ep}
                sidecar[str(i)] = {"groups": dict(GROUPS), "seed": seed + i, "init_bin": facts["init_bin"],
                                   "success": facts["success"], "noise_sigma": 0.0}
                frames += facts["frames"]
                successes += int(facts["success"])
                per_episode.append({"seed": seed + i, **facts})
                if on_episode is not None:
                    on_episode(i, facts)
            writer.commit(sidecar)
            card = writer.card
    finally:
        env.close()
    wall = time.perf_counter() - t0
    return {"task": TASK, "out": str(out), "episodes": episodes, "frames": frames, "seed": seed,
            "controller": card.controller,
            "camera": {"name": env.camera.name, "height": env.camera.height, "width": env.camera.width},
            "cameras": [c.model_dump(mode="json") for c in card.cameras],
            "successes": successes, "success_rate": successes / episodes, "wall_s": wall,
            "frames_per_s": frames / wall if wall > 0 else None,
            "per_operator": {"scripted": {"episodes": episodes, "successes": successes,
                                          "success_rate": successes / episodes}},
            "per_episode": per_episode}


__all__ = ["CLI_HEIGHT", "CLI_WIDTH", "GROUPS", "camera_card", "card_with_camera", "cli_camera", "collect",
           "features", "replay"]
