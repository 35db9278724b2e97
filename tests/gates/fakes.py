"""Small fakes for the gate runner: a workspace with fake (but hashed) manifests and files,
policies that return fixed chunks, and scripted gates whose metrics the test chooses."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ilgate.fsio import atomic_write_bytes, atomic_write_json
from ilgate.gates import GATES
from ilgate.gates.base import Gate, GateOptions, Metric, RunContext
from ilgate.gates.config import parse_gate_text
from ilgate.gates.runner import RunInputs, input_refs
from ilgate.release.manifest import TaskCard
from ilgate.verdicts import GateResult, PairedValues
from ilgate.workspace import Workspace, init_workspace

RELEASE_ID = "rel-00000000000000aa"
PROCESSOR_ID = "proc-00000000000000bb"


class FakePolicy:
    """Predicts ``fn(history)`` (default zeros) as a (K, A) chunk; closed loop takes step 0."""

    def __init__(self, manifest: SimpleNamespace, fn=None, action_dim: int = 7):
        self.manifest, self.fn, self.action_dim = manifest, fn, action_dim
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def predict_chunk(self, history):
        if self.fn is not None:
            return np.asarray(self.fn(history), dtype=np.float64)
        return np.zeros((self.manifest.chunk_size, self.action_dim))

    def select_action(self, obs):
        return self.predict_chunk([obs])[0]


def fake_manifest(checkpoint_id: str, stage: str = "bc", chunk_size: int = 1, n_action_steps: int = 1,
                  n_obs_steps: int = 1) -> SimpleNamespace:
    curves = {"train": {"step": [1, 2, 3], "values": {"loss": [1.0, 0.5, 0.25]}},
              "val": {"step": [3], "values": {"loss": [0.4]}}}
    # The rung's facts the gates ask for (ilgate.gates.rung): an "act" fake trains with the VAE.
    return SimpleNamespace(
        checkpoint_id=checkpoint_id,
        stage=stage,
        release_id=RELEASE_ID,
        processor_id=PROCESSOR_ID,
        n_obs_steps=n_obs_steps,
        chunk_size=chunk_size,
        n_action_steps=n_action_steps,
        seed=0,
        steps=3,
        curves=curves,
        policy_config={"use_vae": stage == "act"},
        aggregation="none",
        aggregation_weight=None,
    )


def make_workspace(root: Path) -> Workspace:
    return init_workspace(root)


def add_checkpoint(ws: Workspace, checkpoint_id: str, stage: str = "bc", **kw) -> FakePolicy:
    manifest = fake_manifest(checkpoint_id, stage, **kw)
    atomic_write_json(ws.manifest_path("checkpoints", checkpoint_id),
                      {"checkpoint_id": checkpoint_id, "stage": stage})
    atomic_write_bytes(ws.checkpoint_dir(checkpoint_id) / "model.safetensors", checkpoint_id.encode() * 8)
    atomic_write_json(ws.checkpoint_dir(checkpoint_id) / "config.json", {"stage": stage})
    return FakePolicy(manifest)


def add_release(ws: Workspace) -> SimpleNamespace:
    data = b"parquet bytes"
    atomic_write_bytes(ws.release_dir(RELEASE_ID) / "data/chunk-000/file-000.parquet", data)
    from ilgate.hashing import sha256_bytes

    atomic_write_json(
        ws.manifest_path("datasets", RELEASE_ID),
        {
            "release_id": RELEASE_ID,
            "files": [
                {"path": "data/chunk-000/file-000.parquet", "sha256": sha256_bytes(data), "size": len(data)}
            ],
        },
    )
    card = TaskCard(task="lift", env_name="Lift", controller="OSC_POSE", fps=20, action_key="action",
                    action_semantics="proposal", state_key="observation.state",
                    env_state_key="observation.environment_state",
                    action_names=["dx", "dy", "dz", "dax", "day", "daz", "gripper"],
                    phases=["acquire", "grasp", "transport"])
    episodes = [SimpleNamespace(episode_index=i, seed=s) for i, s in enumerate((0, 1, 2, 5))]
    stats = SimpleNamespace(digest="stats-digest")
    return SimpleNamespace(release_id=RELEASE_ID, task_card=card, episodes=episodes, stats=stats, schema_={})


def add_processor(ws: Workspace) -> SimpleNamespace:
    atomic_write_json(ws.manifest_path("processors", PROCESSOR_ID), {"processor_id": PROCESSOR_ID})
    return SimpleNamespace(processor_id=PROCESSOR_ID, stats_digest="stats-digest",
                           observation_keys=["observation.state", "observation.environment_state"])


# ---- scripted gates -----------------------------------------------------------------------
class ScriptedOptions(GateOptions):
    value: float = 1.0
    episodes: int | None = None
    seed: int = 0


class ScriptedGate(Gate):
    """Reports metric ``score`` = options.value (and the baseline's = ``baseline_value``).

    Named after a real gate, it takes that gate's owner and checklist declarations."""

    Options = ScriptedOptions
    metrics = (
        Metric("score", "1", "what the test chose", paired=True),
        Metric("episodes", "count", "rollouts"),
    )
    episodes_override = True  # behaves like the simulation gate: --episodes sets its rollouts

    def __init__(self, name: str, calls: list[str] | None = None, baseline_value: float = 1.0):
        real = GATES.get(name)
        self.name, self.owner = name, real.owner if real else f"{name} owners"
        self.checklist, self.supports = (real.checklist, real.supports) if real else ((), ())
        self.calls = calls if calls is not None else []
        self.baseline_value = baseline_value
        self.contexts: list[RunContext] = []

    def run(self, ctx: RunContext) -> GateResult:
        self.calls.append(self.name)
        self.contexts.append(ctx)
        metrics = {"score": ctx.options.value, "episodes": ctx.episodes}
        base = {"score": self.baseline_value, "episodes": ctx.episodes} if ctx.baseline else None
        # Every matched unit scores the same, so the paired bound is the point difference.
        units = list(ctx.seeds) or [0]
        paired = (
            {
                "score": PairedValues(
                    unit="episode",
                    keys=units,
                    candidate=[ctx.options.value] * len(units),
                    baseline=[self.baseline_value] * len(units),
                )
            }
            if ctx.baseline
            else None
        )
        art = ctx.write_artifact("scores", {"value": ctx.options.value, "seeds": list(ctx.seeds)})
        return self.result(ctx, metrics, base, artifacts=[art], details={"seeds": list(ctx.seeds)},
                           evidence={"bc_failure": "scripted"}, paired=paired)


def registry(calls: list[str] | None = None, baseline_value: float = 1.0) -> dict[str, Gate]:
    calls = calls if calls is not None else []
    return {n: ScriptedGate(n, calls, baseline_value) for n in ("offline", "sequence_replay", "simulation")}


LADDER = """
[ladder]
name = "test"
allow_first_approval = true

[[gate]]
name = "offline"
value = {offline}
  [[gate.threshold]]
  metric = "score"
  lower = 0.5

[[gate]]
name = "sequence_replay"
value = {replay}
  [[gate.threshold]]
  metric = "score"
  lower = 0.5
  [[gate.threshold]]
  metric = "score"
  direction = "higher_is_better"
  absolute = -0.1

[[gate]]
name = "simulation"
value = {sim}
episodes = 3
seed = 0
  [[gate.threshold]]
  metric = "score"
  lower = 0.5
"""


def ladder_text(offline: float = 1.0, replay: float = 1.0, sim: float = 1.0) -> str:
    return LADDER.format(offline=offline, replay=replay, sim=sim)


def make_inputs(ws: Workspace, gate_text: str, reg: dict[str, Gate], *, baseline: bool = False,
                candidate_id: str = "ckpt-00000000000000c1", stage: str = "bc") -> RunInputs:
    gate_path = ws.gate_file
    gate_path.write_text(gate_text)
    ladder = parse_gate_text(gate_text, registry=reg)
    cand = add_checkpoint(ws, candidate_id, stage)
    base = add_checkpoint(ws, "ckpt-00000000000000b0", "bc") if baseline else None
    release, processor = add_release(ws), add_processor(ws)
    refs = input_refs(ws, cand, base, release, processor, gate_path, ws.release_dir(RELEASE_ID))
    return RunInputs(workspace=ws, candidate=cand, baseline=base, release=release,
                     release_path=ws.release_dir(RELEASE_ID), processor=processor, ladder=ladder,
                     gate_file=gate_path, refs=refs)


def read_json(path: Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())
