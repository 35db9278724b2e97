"""A tiny real world for the timing gates: scripted Lift episodes collected in robosuite,
frozen into a release, a processor, and three tiny trained checkpoints (chunked K=4/H_e=2,
plain BC, and ACT with temporal ensembling). Built once per test process (about 20 s on 2 cores)
and shared by the tests of sequence_replay, delay_drop, shadow and hardware_card.

The checkpoints are trained for a handful of steps: they are real lerobot ACT networks loaded
through ``load_checkpoint`` but do not solve the task. The tests check the gates' mechanics
and invariants, not a success rate.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ilgate.gates import GATES
from ilgate.gates.base import RunContext
from ilgate.gates.config import parse_gate_text
from ilgate.gates.runner import held_out_seeds

TASK, EPISODES, COLLECT_SEED = "lift", 6, 0
ACT_TINY = {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1}
TRAIN_TINY = {"steps": 20, "batch_size": 16, "val_every": 10}


@dataclass(frozen=True)
class World:
    ws: Any
    release: Any
    release_path: Path
    processor: Any
    chunked: Any  # LoadedPolicy, K=4, H_e=2
    bc: Any  # LoadedPolicy, K=1
    ensembled: Any  # LoadedPolicy, ACT K=4, H_e=1, temporal ensembling (the aggregating executor path)


@functools.lru_cache(maxsize=1)
def _scratch() -> Path:
    """One folder for this test process's shared world and report folders, removed at exit."""
    root = Path(tempfile.mkdtemp(prefix="ilgate-tests-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    return root


@functools.lru_cache(maxsize=1)
def world() -> World:
    from ilgate.policies.checkpoint import load_checkpoint
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import freeze_dataset, load_release
    from ilgate.sim.collect import collect
    from ilgate.train.loop import train
    from ilgate.workspace import init_workspace

    root = Path(tempfile.mkdtemp(prefix="timing-", dir=_scratch()))
    ws = init_workspace(root / "ws")
    collect(TASK, EPISODES, COLLECT_SEED, root / "source", progress=False)
    release = freeze_dataset(ws, root / "source")
    proc = freeze_processor(ws, release.release_id)
    ids = {}
    for stage, extra in (("chunked", {"chunk_size": 4, "n_action_steps": 2}), ("bc", {}),
                         ("act", {"chunk_size": 4, "n_action_steps": 1, "temporal_ensemble_coeff": 0.01})):
        m = train(ws, stage, release.release_id, proc.processor_id,
                  {"policy": {**ACT_TINY, **extra}, "train": TRAIN_TINY}, progress=False)
        ids[stage] = m.checkpoint_id
    release, path = load_release(ws, release.release_id)
    return World(ws=ws, release=release, release_path=Path(path), processor=proc,
                 chunked=load_checkpoint(ws, ids["chunked"]), bc=load_checkpoint(ws, ids["bc"]),
                 ensembled=load_checkpoint(ws, ids["act"]))


def gate_text(name: str, options: str = "", thresholds: str = "") -> str:
    return f'[ladder]\nname = "test"\n\n[[gate]]\nname = "{name}"\n{options}\n{thresholds}\n'


def context(name: str, options: str = "", thresholds: str = "", *, candidate: Any = None,
            baseline: Any = None, earlier: dict | None = None, summaries: dict | None = None,
            previous_approved: Any = None, out: Path | None = None, parallel: Any = None) -> RunContext:
    """The RunContext the runner would build for gate ``name`` with these gate-file lines."""
    w = world()
    cfg = parse_gate_text(gate_text(name, options, thresholds), registry=GATES).gates[0]
    opts = cfg.options
    episodes = getattr(opts, "episodes", None)
    seeds = held_out_seeds(w.release, getattr(opts, "seed", 0) or 0, episodes) if episodes else ()
    report_dir = Path(out or tempfile.mkdtemp(prefix="report-", dir=_scratch()))
    return RunContext(workspace=w.ws, candidate=candidate or w.chunked, baseline=baseline, release=w.release,
                      release_path=w.release_path, processor=w.processor, config=cfg, seeds=seeds,
                      episodes=episodes, artifacts_dir=report_dir / "artifacts" / name, report_dir=report_dir,
                      earlier=earlier or {}, summaries=summaries or {}, previous_approved=previous_approved,
                      **({"parallel": parallel} if parallel is not None else {}))


os.environ.setdefault("HF_HUB_OFFLINE", "1")
