"""Small synthetic-but-real LeRobotDatasets, written with lerobot's own writer.

For tests and for trying the release tools without a simulator: the layout, dtypes and sidecar
are those ``ilgate collect`` writes (docs/INTERFACES.md); only the numbers are made up. Each
calibration epoch adds its own offset to the observations, so statistics over the train split
differ visibly from statistics over every episode.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.fsio import atomic_write_text
from ilgate.release.manifest import SIDECAR

STATE_DIM, ENV_DIM, ACTION_DIM = 6, 4, 7
OPERATORS = ("op_a", "op_b", "op_c")
EPOCHS = ("epoch_0", "epoch_1", "epoch_2")


def ilgate_features(state_dim: int = STATE_DIM, env_dim: int = ENV_DIM, action_dim: int = ACTION_DIM) -> dict:
    f32 = "float32"
    return {
        "observation.state": {"dtype": f32, "shape": (state_dim,), "names": None},
        "observation.environment_state": {"dtype": f32, "shape": (env_dim,), "names": None},
        "action": {"dtype": f32, "shape": (action_dim,), "names": None},
        "sent_action": {"dtype": f32, "shape": (action_dim,), "names": None},
        "projection_active": {"dtype": f32, "shape": (1,), "names": None},
        "phase": {"dtype": "int64", "shape": (1,), "names": None},
    }


def task_card(fps: int = 20) -> dict[str, Any]:
    return {"task": "lift", "env_name": "Lift", "robot": "Panda", "controller": "OSC_POSE", "fps": fps,
            "horizon": 200, "action_key": "action", "action_semantics": "proposal",
            "action_units": "normalised OSC_POSE delta in [-1, 1]", "action_frame": "robot base",
            "action_names": ["dx", "dy", "dz", "dax", "day", "daz", "gripper"],
            "state_key": "observation.state", "env_state_key": "observation.environment_state",
            "phases": ["acquire", "grasp", "transport", "release", "retreat"]}


def default_groups(n_episodes: int) -> list[dict[str, str]]:
    """Operator cycles fastest, calibration epoch every three episodes (so a dozen can be split)."""
    return [{"operator": OPERATORS[i % 3], "calibration_epoch": EPOCHS[(i // 3) % 3],
             "scene": f"scene_{i % 2}", "object": "cube"} for i in range(n_episodes)]


def episode_frames(i: int, length: int, groups: dict[str, str], rng: np.random.Generator,
                   dims: tuple[int, int, int] = (STATE_DIM, ENV_DIM, ACTION_DIM)) -> dict[str, np.ndarray]:
    """(T, D) arrays for one episode; the epoch's bias shifts the observations."""
    s, e, a = dims
    bias = 0.5 * (
        EPOCHS.index(groups["calibration_epoch"]) if groups.get("calibration_epoch") in EPOCHS else 0
    )
    t = np.linspace(0.0, 1.0, length, dtype=np.float32)[:, None]  # (T, 1)
    state = (np.sin(t * (1 + np.arange(s)) + i) + bias + 0.01 * rng.standard_normal((length, s))).astype(
        np.float32
    )
    env = (np.cos(t * (1 + np.arange(e))) + bias + 0.01 * rng.standard_normal((length, e))).astype(np.float32)
    action = np.clip(0.3 * rng.standard_normal((length, a)) + 0.1 * i, -1, 1).astype(np.float32)
    sent = np.clip(action, -0.8, 0.8)
    return {
        "observation.state": state,
        "observation.environment_state": env,
        "action": action,
        "sent_action": sent,
        "projection_active": (np.abs(action) > 0.8).any(1, keepdims=True).astype(np.float32),
        "phase": np.minimum((t[:, 0] * 5).astype(np.int64), 4)[:, None],
    }


def write_dataset(root: Path, features: dict, episodes: list[dict[str, np.ndarray]], *, fps: int = 20,
                  task: str = "lift", repo_id: str = "local/synthetic") -> Path:
    """A LeRobotDataset v3 at root from per-episode (T, D) arrays, via lerobot's writer."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy import, only when writing

    ds = LeRobotDataset.create(repo_id=repo_id, root=root, fps=fps, features=features, use_videos=False)
    for frames in episodes:
        length = len(next(iter(frames.values())))
        for t in range(length):
            ds.add_frame({**{k: v[t] for k, v in frames.items()}, "task": task})
        ds.save_episode()
    ds.finalize()
    return Path(root)


def write_ilgate_dataset(
    root: Path,
    n_episodes: int = 12,
    *,
    seed: int = 0,
    fps: int = 20,
    lengths: list[int] | None = None,
    groups: list[dict[str, str]] | None = None,
) -> Path:
    """An ilgate-style dataset: INTERFACES.md features plus the meta/ilgate.json sidecar."""
    rng = np.random.default_rng(seed)
    groups = groups or default_groups(n_episodes)
    lengths = lengths or [8 + (3 * i) % 7 for i in range(n_episodes)]
    episodes = [episode_frames(i, lengths[i], groups[i], rng) for i in range(n_episodes)]
    write_dataset(root, ilgate_features(), episodes, fps=fps)
    sidecar = {"task_card": task_card(fps),
               "episodes": {str(i): {"groups": groups[i], "seed": 1000 + i, "init_bin": f"bin_{i % 2}",
                                     "success": bool(i % 4 != 3)} for i in range(n_episodes)}}
    atomic_write_text(Path(root) / SIDECAR, json.dumps(sidecar, indent=2, sort_keys=True))
    return Path(root)


def write_foreign_dataset(root: Path, n_episodes: int = 6, *, seed: int = 1, fps: int = 10) -> Path:
    """A dataset ilgate did not write: other feature names, no sidecar (groups come from a file)."""
    rng = np.random.default_rng(seed)
    features = {"observation.qpos": {"dtype": "float32", "shape": (5,), "names": None},
                "act": {"dtype": "float32", "shape": (3,), "names": None}}
    episodes = []
    for i in range(n_episodes):
        length = 6 + i % 3
        episodes.append({"observation.qpos": rng.standard_normal((length, 5)).astype(np.float32) + i,
                         "act": rng.standard_normal((length, 3)).astype(np.float32)})
    return write_dataset(root, features, episodes, fps=fps, task="push", repo_id="local/foreign")


SO100_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")


SO100_GOAL = np.array([40.0, -35.0, 50.0, 20.0, -10.0, 0.0])  # degrees: the reach's end, near the cube


def write_so100_dataset(root: Path, n_episodes: int = 10, *, seed: int = 2, fps: int = 30,
                        with_object: bool = False) -> Path:
    """A LeRobot team's dataset as lerobot's own recorder writes one for an SO-100-style arm: six
    absolute joint positions in degrees (the gripper one of them) as ``observation.state`` and
    as the ``action`` target, named per joint; no sidecar, no simulator. No environment state,
    unless ``with_object``: then a tracked cube's position (m) as ``observation.environment_state``,
    which the reach's goal follows (what lerobot's ACT and Diffusion need besides the state)."""
    rng = np.random.default_rng(seed)
    names = list(SO100_JOINTS)
    features = {"observation.state": {"dtype": "float32", "shape": (6,), "names": names},
                "action": {"dtype": "float32", "shape": (6,), "names": names}}
    if with_object:
        features["observation.environment_state"] = {"dtype": "float32", "shape": (3,),
                                                     "names": ["cube.x", "cube.y", "cube.z"]}
    episodes = []
    for i in range(n_episodes):
        length = 12 + i % 5
        t = np.linspace(0.0, 1.0, length)[:, None]
        start = rng.uniform(-30, 30, 6)
        goal = SO100_GOAL + rng.normal(0.0, 3.0, 6)  # where the cube is, about: learnable from the state
        target = start + (goal - start) * t  # (T, 6) degrees: a reach, the gripper closing
        target[:, 5] = np.where(t[:, 0] > 0.6, 5.0, 35.0)
        state = np.vstack([start, target[:-1]]) + rng.normal(0, 0.2, (length, 6))  # tracks one tick late
        frames = {"observation.state": state.astype(np.float32), "action": target.astype(np.float32)}
        if with_object:  # the cube where the goal is: 1 cm per degree of the pan and lift offsets
            cube = np.array([0.20 + 0.01 * (goal[0] - SO100_GOAL[0]), 0.01 * (goal[1] - SO100_GOAL[1]), 0.02])
            frames["observation.environment_state"] = np.repeat(cube[None], length, 0).astype(np.float32)
        episodes.append(frames)
    return write_dataset(root, features, episodes, fps=fps, task="pick the cube", repo_id="local/so100")


ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
BIMANUAL_JOINTS = tuple(f"{side}_{j}" for side in ("left", "right") for j in ARM_JOINTS)


def write_bimanual_dataset(root: Path, n_episodes: int = 10, *, seed: int = 3, fps: int = 50) -> Path:
    """A bimanual ALOHA-style dataset as lerobot's recorder writes one: two 6-joint arms in rad and
    two grippers in normalised opening (0 closed, 1 open), 14 absolute targets as the ``action``
    and the measured positions as ``observation.state``; no sidecar, no simulator. Each arm reaches
    towards a fixed handover pose and closes its gripper near it."""
    rng = np.random.default_rng(seed)
    goal = np.tile([0.3, -0.6, 0.9, 0.0, 0.4, 0.0, 0.0], 2)  # (14,) the handover pose
    grippers = [ARM_JOINTS.index("gripper"), len(ARM_JOINTS) + ARM_JOINTS.index("gripper")]
    names = list(BIMANUAL_JOINTS)
    features = {"observation.state": {"dtype": "float32", "shape": (14,), "names": names},
                "action": {"dtype": "float32", "shape": (14,), "names": names}}
    episodes = []
    for i in range(n_episodes):
        length = 14 + i % 4
        t = np.linspace(0.0, 1.0, length)[:, None]
        start = rng.uniform(-0.4, 0.4, 14)
        end = goal + rng.normal(0.0, 0.05, 14)
        target = start + (end - start) * t  # (T, 14) rad, and the grippers below
        target[:, grippers] = np.where(t > 0.7, 0.1, 0.9)
        state = np.vstack([start, target[:-1]]) + rng.normal(0, 0.005, (length, 14))  # one tick behind
        episodes.append({"observation.state": state.astype(np.float32), "action": target.astype(np.float32)})
    return write_dataset(root, features, episodes, fps=fps, task="hand over the block",
                         repo_id="local/bimanual")
