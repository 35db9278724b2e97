"""A tracked run into W&B, offline: one run folder per tracked run, for the user to `wandb sync`.

Each tracked run becomes one W&B run whose id is derived from its ilgate id (``run-…``,
``ladder-…``, ``ladder-…-RUNG-seedN``: :func:`wandb_id`), in ``<dir>/wandb/offline-run-<time>-<id>``:
config = params, summary = metrics and the ``ilgate.*`` tags, history = the training curves by
step, W&B tags = the short labels (verdict, kind, rung, first approval), and the artifacts as
files of the run. A ladder's runs share the W&B group ``<ladder id>`` (W&B has no nested runs).

Idempotent on the folder: after ``finish()`` the run folder gets ``ilgate-export.json`` (the
ilgate id and :attr:`TrackedRun.digest`). A run whose folder holds it with the same digest is
"already exported" and not written again (so a sync cannot see two histories); a folder without it
is an export that did not finish and is replaced; a folder with another digest is refused (it
may have been synced: delete the W&B run and the folder to export again). Any failure while
writing removes the run's folder before the error is raised.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ilgate.errors import IlgateError
from ilgate.fsio import atomic_write_json, read_json
from ilgate.hashing import sha256_bytes
from ilgate.tracking.record import TrackedRun, stage_artifacts

DEFAULT_PROJECT = "ilgate"
MARKER = "ilgate-export.json"
_FOLDER = re.compile(r"offline-run-\d{8}_\d{6}-(?P<id>.+)")
_NOT_ID = re.compile(r"[^A-Za-z0-9_-]")
MAX_ID = 64


@dataclass
class WandbExport:
    status: Literal["created", "unchanged", "partly unchanged"]
    folders: dict[str, Path] = field(default_factory=dict)  # ilgate id -> offline run folder, parent first
    unchanged: list[str] = field(default_factory=list)  # ilgate ids already exported


def wandb_id(key: str) -> str:
    """A W&B run id for an ilgate id: ``/`` -> ``-``, other characters outside [A-Za-z0-9_-] -> ``_``,
    cut to 64 characters with 12 hex digits of the id's sha256 at the end."""
    out = _NOT_ID.sub("_", key.replace("/", "-"))
    return out if len(out) <= MAX_ID else f"{out[:MAX_ID - 13]}_{sha256_bytes(key.encode())[:12]}"


def _wandb() -> Any:
    try:
        import wandb  # noqa: PLC0415 - the optional extra, only here
    except ImportError:
        raise IlgateError("W&B is not installed: pip install 'ilgate[wandb]'") from None
    return wandb


def _folder(root: Path, run_id: str) -> Path | None:
    base = root / "wandb"
    hits = sorted(p for p in base.glob(f"offline-run-*-{run_id}")
                  if (m := _FOLDER.fullmatch(p.name)) and m.group("id") == run_id) if base.is_dir() else []
    return hits[-1] if hits else None


def _state(root: Path, run: TrackedRun) -> tuple[str, Path | None]:
    """("new" | "done" | "partial" | "other", the folder)."""
    folder = _folder(root, wandb_id(run.key))
    if folder is None:
        return "new", None
    marker = folder / MARKER
    if not marker.is_file():
        return "partial", folder
    mark = read_json(marker)
    same = isinstance(mark, dict) and mark.get("content_digest") == run.digest
    return ("done" if same else "other"), folder


def export_wandb(run: TrackedRun, root: Path, project: str = DEFAULT_PROJECT) -> WandbExport:
    """Write ``run`` and its children as offline W&B runs under ``root/wandb/``."""
    states = {r.key: _state(root, r) for r in run.runs()}
    other = [f"{k} ({folder})" for k, (s, folder) in states.items() if s == "other"]
    if other:
        raise IlgateError("already exported from other evidence: " + ", ".join(other) + "; delete that W&B "
                          "run and its folder to export again (nothing was written)")
    result = WandbExport("created")
    for r in run.runs():
        state, folder = states[r.key]
        if state == "done" and folder is not None:
            result.folders[r.key] = folder
            result.unchanged.append(r.key)
    todo = [r for r in run.runs() if r.key not in result.unchanged]
    if not todo:
        result.status = "unchanged"
        return result
    if result.unchanged:
        result.status = "partly unchanged"
    wandb = _wandb()
    root.mkdir(parents=True, exist_ok=True)
    for r in todo:
        partial = states[r.key][1]
        if partial is not None:
            shutil.rmtree(partial)
        result.folders[r.key] = _write(wandb, r, root, project)
    return result


def _settings(wandb: Any) -> Any:
    # Nothing but what ilgate hands over: no console capture, system metrics, host facts or code.
    return wandb.Settings(console="off", silent=True, x_disable_stats=True, x_disable_meta=True,
                          x_disable_machine_info=True, disable_git=True, save_code=False,
                          x_save_requirements=False)


def _write(wandb: Any, run: TrackedRun, root: Path, project: str) -> Path:
    try:
        wb = wandb.init(mode="offline", dir=str(root), id=wandb_id(run.key), project=project, name=run.name,
                        group=run.group, job_type=run.kind, config=dict(run.params),
                        tags=[label[:64] for label in run.labels], settings=_settings(wandb))
    except Exception as exc:  # whatever W&B raises on a bad folder or setting
        raise IlgateError(f"W&B could not start an offline run in {root}: {_one_line(exc)}; nothing was "
                          "exported") from None
    folder = Path(wb.dir).parent
    try:
        for step, row in _history(run):
            wb.log(row, step=step)
        wb.summary.update({**run.metrics, **run.tags})
        with tempfile.TemporaryDirectory(prefix="ilgate-wandb-") as tmp:
            staged = stage_artifacts(run, Path(tmp))
            for a in run.artifacts:
                copy = Path(wb.dir) / a.name
                shutil.copyfile(staged / a.name, copy)
                wb.save(str(copy), base_path=wb.dir, policy="now")
        wb.finish()
        atomic_write_json(folder / MARKER, {"ilgate_id": run.key, "content_digest": run.digest})
    except Exception as exc:
        try:
            wb.finish(exit_code=1)
        except Exception:  # noqa: BLE001 - the folder goes either way
            pass
        shutil.rmtree(folder, ignore_errors=True)
        raise IlgateError(f"W&B export of {run.key} failed ({_one_line(exc)}); its run folder was removed, "
                          "nothing was kept: export again") from None
    return folder


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300] or type(exc).__name__


def _history(run: TrackedRun) -> list[tuple[int, dict[str, float]]]:
    """The curves merged by step (W&B's steps only go forward within a run)."""
    rows: dict[int, dict[str, float]] = {}
    for name, points in run.curves.items():
        for step, value in points:
            rows.setdefault(step, {})[name] = value
    return sorted(rows.items())
