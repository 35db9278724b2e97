"""Small builders shared by the runtime tests: a chunk and an executor (the toy plant and policy
live in ilgate.runtime.testing).

Times use a 0.1 s control period so that expected ages and weights are easy to write down.
"""

from __future__ import annotations

import numpy as np

from ilgate.runtime import Chunk, ChunkExecutor, ExecutorConfig

DT = 0.1
A = 3  # two motion dims + gripper (index 2)


def config(**kw) -> ExecutorConfig:
    base = dict(clock_domain="sim", control_period=DT, action_dim=A, grippers=(2,), aggregation_lambda=0.0)
    base.update(kw)
    return ExecutorConfig(**base)


def executor(**kw) -> ChunkExecutor:
    return ChunkExecutor(config(**kw))


def chunk(seq: int = 0, obs_time: float = 0.0, k: int = 4, *, actions=None, state=(0.0, 0.0), phase="a",
          max_age: float = 1.0, **kw) -> Chunk:
    """A chunk whose row j is intended for obs_time + j*DT; by default row j = (seq+1, j+1, 0.5)."""
    if actions is None:
        actions = np.array([[seq + 1.0, j + 1.0, 0.5] for j in range(k)])
    actions = np.asarray(actions, dtype=float)
    fields = dict(
        checkpoint_id="ckpt-test", config_hash="cfg", chunk_id=f"c{seq}", sequence=seq, obs_time=obs_time,
        clock_domain="sim", inference_start=obs_time, inference_end=obs_time,
        action_times=obs_time + DT * np.arange(len(actions)), max_age=max_age, phase=phase,
        controller_mode="osc_pose_delta", calibration_epoch="e0", state=np.asarray(state, dtype=float),
        actions=actions)
    fields.update(kw)
    return Chunk(**fields)


def tick(ex: ChunkExecutor, now: float, state=(0.0, 0.0), phase="a", authority="autonomous"):
    return ex.tick(now, np.asarray(state, dtype=float), phase, authority)
