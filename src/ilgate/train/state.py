"""Resumable training state under ``ws.scratch()``: safetensors for tensors, JSON for the rest.

One folder per run, keyed by a digest of the run's inputs (release, processor, stage, configs,
seed, code, dependencies), so a re-run of the same command finds its own state and nothing else.
``state.json`` names the tensor file it goes with (and its sha256); it is replaced atomically
after that file is fully written, and older tensor files are removed only afterwards, so a crash
at any point leaves one consistent state. The sampler and the per-step RNG are functions of
(seed, step), so the step number is all the randomness there is to restore.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_tensors
from safetensors.torch import save as save_tensors

from ilgate.errors import IntegrityError
from ilgate.fsio import atomic_write_bytes, atomic_write_text, loads_json
from ilgate.hashing import file_sha256

STATE_FILE = "state.json"
DONE_FILE = "done.json"
_TENSORS = re.compile(r"tensors-\d{9}\.safetensors")
# What a damaged state raises while it is parsed and put back into the module and optimizer.
_BROKEN = (LookupError, TypeError, ValueError, AttributeError, RuntimeError, SafetensorError)


def _pack(module: torch.nn.Module, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {f"model/{k}": v.detach().cpu().clone().contiguous() for k, v in module.state_dict().items()}
    opt_state = opt.state_dict()
    scalars: dict[str, dict[str, Any]] = {}
    for pid, entry in opt_state["state"].items():
        for name, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"optim/{pid}/{name}"] = value.detach().cpu().clone().contiguous()
            else:
                scalars.setdefault(str(pid), {})[name] = value
    return tensors, {"param_groups": opt_state["param_groups"], "scalars": scalars}


def save_state(run_dir: Path, step: int, module: torch.nn.Module, opt: torch.optim.Optimizer,
               extra: dict[str, Any]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tensors, optim_meta = _pack(module, opt)
    name = f"tensors-{step:09d}.safetensors"
    atomic_write_bytes(run_dir / name, save_tensors(tensors))
    meta = {"step": step, "tensors": name, "tensors_sha256": file_sha256(run_dir / name),
            "optimizer": optim_meta, **extra}
    # Plain json.dumps, not the canonical writer: it keeps every float exactly (repr round-trips),
    # where the canonical form rounds to 12 digits and would nudge a resumed run off course.
    atomic_write_text(run_dir / STATE_FILE, json.dumps(meta, sort_keys=True, allow_nan=False))
    for old in run_dir.glob("tensors-*.safetensors"):
        if old.name != name:
            old.unlink(missing_ok=True)


def load_state(run_dir: Path, module: torch.nn.Module, opt: torch.optim.Optimizer) -> dict[str, Any] | None:
    """Restore module and optimizer in place; the saved JSON (step, curves, …) or None."""
    path = run_dir / STATE_FILE
    if not path.is_file():
        return None
    try:
        meta = loads_json(path.read_bytes())
        name, sha = meta["tensors"], meta["tensors_sha256"]
        if not isinstance(name, str) or not _TENSORS.fullmatch(name):
            raise ValueError(f"it names tensor file {str(name)[:80]!r}")
        _check_extra(meta)
    except _BROKEN as exc:
        raise IntegrityError(f"training state {path} is unreadable ({exc}); "
                             "re-run with --fresh to start over") from exc
    tensor_path = run_dir / name
    if not tensor_path.is_file() or file_sha256(tensor_path) != sha:
        raise IntegrityError(f"training state {tensor_path} is missing or altered; "
                             "re-run with --fresh to start over")
    try:
        return _restore(meta, load_tensors(tensor_path.read_bytes()), module, opt)
    except _BROKEN as exc:
        raise IntegrityError(
            f"training state {path} does not fit this run ({' '.join(str(exc).split())[:200]}); "
            "re-run with --fresh to start over"
        ) from exc


def _check_extra(meta: dict[str, Any]) -> None:
    """The loop's part of the state (step, curves, wall time) has the shape the loop reads."""
    curves = meta.get("curves")
    if not isinstance(meta.get("step"), int) or meta["step"] < 0:
        raise ValueError(f"step must be a non-negative integer, got {meta.get('step')!r}")
    if not isinstance(meta.get("wall_time_s", 0.0), (int, float)):
        raise ValueError(f"wall_time_s must be a number, got {meta.get('wall_time_s')!r}")
    if "curves" in meta and not (isinstance(curves, dict) and all(
            isinstance(curves.get(s), dict) and isinstance(curves[s].get("step"), list)
            and isinstance(curves[s].get("values"), dict)
            and all(isinstance(v, list) for v in curves[s]["values"].values()) for s in ("train", "val"))):
        raise ValueError("curves must hold train and val, each with a step list and a values object")


def _restore(meta: dict[str, Any], tensors: dict[str, torch.Tensor], module: torch.nn.Module,
             opt: torch.optim.Optimizer) -> dict[str, Any]:
    module.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")},
                           strict=True)
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optim/"):
            _, pid, name = key.split("/", 2)
            state.setdefault(int(pid), {})[name] = value
    for pid, scalars in meta["optimizer"]["scalars"].items():
        state.setdefault(int(pid), {}).update(scalars)
    groups = meta["optimizer"]["param_groups"]
    for group in groups:
        if "betas" in group:
            group["betas"] = tuple(group["betas"])
    opt.load_state_dict({"state": state, "param_groups": groups})
    return meta


def clear_state(run_dir: Path) -> None:
    for path in [run_dir / STATE_FILE, *run_dir.glob("tensors-*.safetensors")]:
        path.unlink(missing_ok=True)
