"""The tracked run: what one ilgate run becomes in an experiment tracker, before any tracker is touched.

A :class:`TrackedRun` is a pure value (params, metrics, curves, tags, artifact files, child runs)
built from evidence ilgate has verified (:mod:`ilgate.tracking.sources`); the MLflow and W&B
writers only copy it out. Its :attr:`~TrackedRun.digest` is what makes an export idempotent: a
tracker run tagged with the same ilgate id and digest is the same export.

Names and values are made to fit every MLflow store (the strictest tracker) once, here, so both
trackers show the same keys:

- a **key** keeps ASCII letters, digits and ``_ - . /`` and space; any other character becomes
  ``_``; empty, ``.`` and ``..`` path segments are dropped or become ``__`` (MLflow refuses a name
  that normalises to another path); a key over 250 characters is cut to 237 and ends in ``_`` and
  12 hex digits of the sha256 of the original name. Two names that would meet on one key each
  take ``_`` and 8 hex digits of their own sha256 instead, so no value overwrites another.
- a **param value** is the string itself or compact canonical JSON (numbers, booleans, ``null``,
  lists and tables); over 500 characters (MLflow's limit in its older stores and on hosted
  servers) it is cut so that it ends in ``…[N chars, sha256 <16 hex>]`` of the whole value. Tag
  values are cut the same way at 5,000.
- a **metric** is a finite number; a metric a run reported as none (or not finite) is left out.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from ilgate.errors import IntegrityError
from ilgate.hashing import canonical, digest, file_sha256, sha256_bytes
from ilgate.verdicts import Frozen

MAX_KEY = 250  # MLflow's limit on a param, metric or tag key
MAX_PARAM_VALUE = 500  # the smallest limit any MLflow store has had (6,000 in MLflow 3's own)
MAX_TAG_VALUE = 5000  # likewise (8,000 in MLflow 3's own)
_NOT_KEY = re.compile(r"[^A-Za-z0-9_\-. /]")

Kind = Literal["gate_run", "ladder", "ladder_seed", "ladder_matched"]


class TrackedArtifact(Frozen):
    name: str = Field(description="file name in the tracker run's artifacts")
    path: str = Field(description="the verified file on this machine")
    sha256: str = Field(description="its sha256 when it was verified: the copy sent must match")
    size: int


class TrackedRun(Frozen):
    key: str = Field(description="ilgate's identity of the run: run-…, ladder-…, ladder-…/RUNG/seedN")
    kind: Kind
    name: str = Field(description="the run name a tracker shows")
    started_at: str | None = Field(description="when the report was written (ISO 8601, from its unhashed "
                                               "part): the start time a tracker shows; not in the digest")
    params: dict[str, str]
    metrics: dict[str, float] = Field(description="one value each (gate metrics)")
    curves: dict[str, list[tuple[int, float]]] = Field(description="(step, value) series: training curves")
    tags: dict[str, str]
    labels: list[str] = Field(description="short labels (W&B tags): verdict, kind, first approval")
    artifacts: list[TrackedArtifact]
    children: list[TrackedRun] = Field(default_factory=list, description="a ladder's rung x seed runs")
    group: str | None = Field(None, description="the ladder id a child belongs to")

    @property
    def digest(self) -> str:
        """Everything a tracker would hold of this run and its children (not the start time)."""
        curves = {k: [list(p) for p in v] for k, v in self.curves.items()}
        return digest({"key": self.key, "kind": self.kind, "name": self.name, "params": self.params,
                       "metrics": self.metrics, "curves": curves,
                       "tags": self.tags, "labels": self.labels,
                       "artifacts": [[a.name, a.sha256] for a in self.artifacts],
                       "children": [c.digest for c in self.children]})

    def runs(self) -> list[TrackedRun]:
        """This run and its children, parent first."""
        return [self, *self.children]


# ---- names and values ------------------------------------------------------------------------
def _hex(text: str, n: int) -> str:
    return sha256_bytes(text.encode("utf-8"))[:n]


def _plain_key(name: str) -> str:
    segments = [s for s in _NOT_KEY.sub("_", name).split("/") if s not in ("", ".")]
    key = "/".join("__" if s == ".." else s for s in segments) or "_"
    if len(key) > MAX_KEY:
        key = f"{key[:MAX_KEY - 13]}_{_hex(name, 12)}"
    return key


def tracking_keys(names: Iterable[str]) -> dict[str, str]:
    """Each name -> the key it is logged under (the module's rule), no two names on one key."""
    names = list(dict.fromkeys(names))
    plain = {n: _plain_key(n) for n in names}
    taken: dict[str, list[str]] = {}
    for n, k in plain.items():
        taken.setdefault(k, []).append(n)
    out = {}
    for n, k in plain.items():
        if len(taken[k]) > 1 and k != n:  # a name kept as it is keeps its key; the others move aside
            k = f"{k[:MAX_KEY - 9]}_{_hex(n, 8)}"
        out[n] = k
    return out


def rekey(values: Mapping[str, Any]) -> dict[str, Any]:
    keys = tracking_keys(values)
    return {keys[n]: v for n, v in values.items()}


def _cut(text: str, limit: int) -> str:
    if len(text) <= limit:
        return text
    tail = f"…[{len(text)} chars, sha256 {_hex(text, 16)}]"
    return text[:limit - len(tail)] + tail


def param_value(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(canonical(value), sort_keys=True,
                                                           separators=(",", ":"), ensure_ascii=False)
    return _cut(text, MAX_PARAM_VALUE)


def tag_value(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(canonical(value), sort_keys=True)
    return _cut(text, MAX_TAG_VALUE)


def metric_value(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    if not isinstance(value, (int, float)):
        return None
    x = float(value)
    return x if x == x and abs(x) != float("inf") else None


def flatten(prefix: str, value: Any) -> dict[str, Any]:
    """A nested table as ``prefix.key.sub`` -> leaf (lists stay whole: one param each)."""
    if isinstance(value, Mapping) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flatten(f"{prefix}.{k}" if prefix else str(k), v))
        return out
    return {prefix: value}


def artifact(name: str, path: Path) -> TrackedArtifact:
    return TrackedArtifact(name=name, path=str(path), sha256=file_sha256(path), size=path.stat().st_size)


def stage_artifacts(run: TrackedRun, folder: Path) -> Path:
    """Copy ``run``'s artifacts into ``folder`` and check each copy against the sha256 it was verified
    with, so what a tracker receives is what was verified (a file changed since: IntegrityError)."""
    folder.mkdir(parents=True, exist_ok=True)
    for a in run.artifacts:
        copy = folder / a.name
        shutil.copyfile(a.path, copy)
        if file_sha256(copy) != a.sha256:
            raise IntegrityError(f"{a.path} changed after it was verified (sha256 differs); nothing was "
                                 "exported: export again")
    return folder
