"""Camera checkpoints through the gates: a tiny real world with two rendered cameras.

Lift episodes collected in robosuite with agentview and the wrist camera at 32x32, frozen, a
processor reading the state and both cameras (no object state), and a tiny vision chunked ACT
(ResNet-18 from scratch) trained a few steps. The tests check the mechanics: the simulation gate
renders what the checkpoint reads every tick, delay_drop's camera faults reach the policy with the
executor's invariant intact, and efficacy's camera perturbations change what the policy is shown.
"""

from __future__ import annotations

import functools
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ilgate.efficacy.perturb import (
    CAMERA_FAMILIES,
    OWNER,
    CameraBlackout,
    CameraBrightness,
    CamerasSwapped,
    camera_families,
)
from ilgate.errors import ConfigError
from ilgate.gates import GATES
from ilgate.gates.base import RunContext
from ilgate.gates.camera_faults import CameraFaultEnv, applicable
from ilgate.gates.config import parse_gate_text
from ilgate.gates.runner import held_out_seeds
from ilgate.processor import ProcessorConfig
from ilgate.sim.envs import StepResult

from .timing_world import ACT_TINY, _scratch, gate_text

pytestmark = pytest.mark.sim
CAMS = "agentview:32x32,robot0_eye_in_hand:32x32"
KEYS = ["observation.images.agentview", "observation.images.robot0_eye_in_hand"]


@functools.lru_cache(maxsize=1)
def world():
    from ilgate.policies.checkpoint import load_checkpoint
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset, load_release
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train
    from ilgate.workspace import init_workspace

    root = Path(tempfile.mkdtemp(prefix="cameras-", dir=_scratch()))
    ws = init_workspace(root / "ws")
    collect("lift", 4, 0, root / "source", progress=False, cameras=CAMS)
    release = freeze_dataset(ws, root / "source")
    proc = freeze_processor(ws, release.release_id, ProcessorConfig(
        observation_keys=["observation.state", *KEYS], image_stats_frames=64))
    m = train(ws, "chunked", release.release_id, proc.processor_id,
              {"policy": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2},
               "train": {"steps": 4, "batch_size": 4, "val_every": 2}}, progress=False)
    release, path = load_release(ws, release.release_id)
    return ws, release, Path(path), proc, load_checkpoint(ws, m.checkpoint_id)


def context(name: str, options: str) -> RunContext:
    ws, release, path, proc, policy = world()
    cfg = parse_gate_text(gate_text(name, options), registry=GATES).gates[0]
    episodes = cfg.options.episodes
    report = Path(tempfile.mkdtemp(prefix="report-", dir=_scratch()))
    return RunContext(workspace=ws, candidate=policy, baseline=None, release=release, release_path=path,
                      processor=proc, config=cfg, seeds=held_out_seeds(release, cfg.options.seed, episodes),
                      episodes=episodes, artifacts_dir=report / "artifacts" / name, report_dir=report)


def test_the_vision_checkpoint_records_and_needs_its_cameras():
    ws, release, path, proc, policy = world()
    feats = policy.manifest.features
    assert feats.image_shapes == {k: [32, 32, 3] for k in KEYS}
    assert "observation.environment_state" not in feats.observation_keys
    assert [c.key for c in release.task_card.cameras] == KEYS
    obs = {"observation.state": np.zeros(feats.dims["observation.state"], np.float32),
           **{k: np.full((32, 32, 3), 128, np.uint8) for k in KEYS}}
    chunk = policy.predict_chunk([obs])
    assert chunk.shape == (4, 7) and np.isfinite(chunk).all()
    # A black wrist camera changes the chunk: the network reads the image.
    assert not np.allclose(policy.predict_chunk([{**obs, KEYS[1]: np.zeros((32, 32, 3), np.uint8)}]), chunk)
    with pytest.raises(ConfigError, match="lacks camera 'observation.images.agentview'"):
        policy.predict_chunk([{k: v for k, v in obs.items() if k != KEYS[0]}])
    with pytest.raises(ConfigError, match="uint8 frame of shape"):
        policy.predict_chunk([{**obs, KEYS[0]: np.zeros((16, 16, 3), np.uint8)}])


def test_the_simulation_gate_renders_what_the_checkpoint_reads():
    ctx = context("simulation", "episodes = 1\nhorizon = 12")
    assert [c.key for c in ctx.cameras] == KEYS
    r = GATES["simulation"].measure(ctx).result
    # The rollout ran its 12 ticks: every chunk request held both rendered frames (a missing one
    # is a ConfigError from the policy, which would have stopped it).
    rows = json.loads((ctx.artifacts_dir / "episodes.json").read_text())["candidate"]
    assert [(row["length"], row["policy_calls"] > 0) for row in rows] == [(12, True)]
    assert r.metrics["episodes"] == 1 and r.metrics["success_rate"] == 0.0  # four steps do not lift a cube


def test_delay_drop_camera_faults_keep_the_invariant():
    ctx = context("delay_drop", "episodes = 1\nhorizon = 12\nlatency_steps = [0]\ndrop_rates = [0.0]\n"
                                "measure_latency = false")
    r = GATES["delay_drop"].measure(ctx).result
    faults = r.details["camera_faults"]
    assert sorted(faults) == ["camera_drop25", "camera_stale4", "camera_swap"]
    assert r.metrics["invariant_violations"] == 0
    assert r.metrics["ticks_checked"] == 4 * 12  # the nominal profile and three camera faults
    assert faults["camera_drop25"]["lost_frames"] > 0 and faults["camera_drop25"]["shown_frames"] == 13
    assert faults["camera_stale4"]["lost_frames"] == 0
    for name in faults:
        assert r.metrics[f"invariant_violations.{name}"] == 0
        assert f"success_rate.{name}" in r.metrics
    tables = GATES["delay_drop"].tables(r.model_dump(mode="json"))
    assert any("camera faults" in title for title, _, _ in tables)


class FrameEnv:
    """A stand-in simulator whose camera frames are the tick number (a unit test of the wrapper)."""

    def __init__(self):
        self.t, self.horizon = 0, 100

    def _obs(self):
        return {"observation.state": np.array([self.t], np.float32),
                "a": np.full((2, 2, 3), self.t, np.uint8), "b": np.full((2, 2, 3), 100 + self.t, np.uint8)}

    def reset(self, seed=None):
        self.t = 0
        return self._obs()

    def step(self, action):
        self.t += 1
        return StepResult(obs=self._obs(), sent_action=np.zeros(1), projection_active=False,
                          contact_force=0.0, success=False, done=False)


def _frames(fault: str, seed: int = 3, ticks: int = 10, **kw):
    env = CameraFaultEnv(FrameEnv(), fault, ["a", "b"], seed, **kw)
    seen = [env.reset(0)]
    seen += [env.step(None).obs for _ in range(ticks)]
    return env, [(int(o["a"][0, 0, 0]), int(o["b"][0, 0, 0]), int(o["observation.state"][0])) for o in seen]


def test_camera_fault_wrapper_stale_drop_swap():
    _, stale = _frames("stale", stale_steps=3)
    assert [a for a, _, _ in stale] == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7]  # 3 ticks behind; the state not
    assert [s for _, _, s in stale] == list(range(11))
    env, drop = _frames("drop", drop_rate=0.5)
    held = [a for a, _, _ in drop]
    assert held[0] == 0 and all(x <= t for t, x in enumerate(held)) and 0 < env.lost < 10
    assert len(set(held)) == 11 - env.lost  # a lost frame leaves the last one that arrived
    assert _frames("drop", drop_rate=0.5)[1] == drop  # the same seed, the same lost frames
    _, swap = _frames("swap")
    assert all(a == 100 + s and b == s for a, b, s in swap)
    assert applicable("swap", {"a": (2, 2)}) is not None
    assert applicable("swap", {"a": (2, 2), "b": (2, 2)}) is None
    with pytest.raises(ConfigError, match="unknown camera fault"):
        CameraFaultEnv(FrameEnv(), "blur", ["a"], 0)


def test_efficacy_camera_perturbations_and_their_owners():
    _, _, _, proc, policy = world()
    fams = camera_families(proc)
    assert {f.name for f in fams} == CAMERA_FAMILIES
    assert {OWNER[f].name for f in CAMERA_FAMILIES} == {"offline", "simulation"}
    obs = {"observation.state": np.zeros(9, np.float32), KEYS[0]: np.full((32, 32, 3), 10, np.uint8),
           KEYS[1]: np.full((32, 32, 3), 250, np.uint8)}
    black = CameraBlackout(policy, KEYS[0]).observe([obs])[0]
    assert black[KEYS[0]].max() == 0 and black[KEYS[1]].min() == 250
    swapped = CamerasSwapped(policy, KEYS).observe([obs])[0]
    assert swapped[KEYS[0]].min() == 250 and swapped[KEYS[1]].max() == 10
    bright = CameraBrightness(policy, KEYS, 0.2).observe([obs])[0]
    assert bright[KEYS[0]].max() == 10 + 51 and bright[KEYS[1]].min() == 255  # clipped, not wrapped
    assert bright[KEYS[0]].dtype == np.uint8
