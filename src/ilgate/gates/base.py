"""The gate contract: a gate takes the run context and returns a result.

A gate measures the candidate (and, on the same frames or seeds, the baseline), hands the
metrics to :meth:`Gate.result`, which judges the gate file's thresholds, and returns a
:class:`GateResult`. It never decides promotion and never writes outside
``ctx.artifacts_dir``. Adding a gate = one module with a ``Gate`` subclass + one line in
``ilgate.gates.GATES`` / ``GATE_ORDER``.

Everything in a ``GateResult`` is hashed into the report, so it must be a deterministic
function of the inputs and seeds: no wall-clock times (the runner records those outside
the hashed content).
"""

from __future__ import annotations

import fnmatch
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, SerializeAsAny

from ilgate.errors import ConfigError
from ilgate.fsio import atomic_write_json
from ilgate.contracts import (ArtifactRef, Frozen, GateResult, GateStatus, Metrics, Threshold, ThresholdResult,  # noqa: F401 (re-exported)
                              Verdict, evaluate)
from ilgate.hashing import canonical, file_sha256

# Who a failure goes back to, per gate (seed 004 §5.2, "Return on failure").
OWNERS = {
    "offline": "dataset/processors",
    "sequence_replay": "horizon/aggregation config",
    "simulation": "coverage/model",
    "delay_drop": "client/server contract",
    "shadow": "policy/data",
    "hardware_card": "previous approved checkpoint",
}

class GateOptions(Frozen):
    """A gate's own settings from the gate file; each gate subclasses this (unknown keys refused)."""


class GateConfig(Frozen):
    """One gate's section of the gate file, parsed (see :mod:`ilgate.gates.config`)."""

    name: str
    owner: str = Field(description="who a failure returns to")
    thresholds: tuple[Threshold, ...] = ()
    options: SerializeAsAny[GateOptions] = Field(default_factory=GateOptions,
                                                 description="the gate's own Options model")


# progress(description, total) -> a context manager yielding advance(n=1). The runner passes
# a rich progress bar; tests and --json runs pass the silent default.
Advance = Callable[[int], None]
ProgressFactory = Callable[[str, int], AbstractContextManager[Advance]]


def no_progress(description: str, total: int) -> AbstractContextManager[Advance]:
    return nullcontext(lambda n=1: None)


@dataclass
class RunContext:
    """Everything a gate may read. Loaded once by the runner; gates must not mutate it."""

    workspace: Any  # ilgate.workspace.Workspace
    candidate: Any  # ilgate.policies.checkpoint.LoadedPolicy (its .manifest is the CheckpointManifest)
    baseline: Any | None  # LoadedPolicy or None: no baseline -> change bounds are not evaluated
    release: Any  # ilgate.release.manifest.ReleaseManifest
    release_path: Path  # the release's LeRobotDataset root
    processor: Any  # ilgate.processor.ProcessorManifest
    config: GateConfig
    seeds: tuple[int, ...]  # this gate's seeds; for rollouts disjoint from every seed in the release
    episodes: int | None  # rollouts to run (None for gates that do not roll out)
    artifacts_dir: Path  # this gate's folder inside the report; write only via write_artifact
    earlier: Mapping[str, GateResult] = field(default_factory=dict)  # results of gates already run
    progress: ProgressFactory = no_progress
    report_dir: Path | None = None  # artifacts_dir's report folder (ArtifactRef paths are relative to it)

    @property
    def candidate_manifest(self) -> Any:
        return self.candidate.manifest

    @property
    def baseline_manifest(self) -> Any | None:
        return None if self.baseline is None else self.baseline.manifest

    @property
    def options(self) -> GateOptions:
        return self.config.options

    def write_artifact(self, name: str, payload: Any) -> ArtifactRef:
        """Write ``payload`` as canonical JSON under this gate's artifact folder."""
        path = self.artifacts_dir / f"{name}.json"
        atomic_write_json(path, canonical(payload))
        root = self.report_dir or self.artifacts_dir.parent
        return ArtifactRef(name=name, path=path.relative_to(root).as_posix(), sha256=file_sha256(path))


class Gate(ABC):
    """Subclass, set the class attributes, implement :meth:`run`, register in ``ilgate.gates``."""

    name: ClassVar[str]
    owner: ClassVar[str]  # default owner; the gate file may name another
    Options: ClassVar[type[GateOptions]] = GateOptions
    # fnmatch patterns of the metric names this gate reports: a threshold on anything else
    # is a typo, refused when the gate file is loaded rather than after a long run.
    metric_patterns: ClassVar[tuple[str, ...]] = ("*",)
    # Whether `gate run --episodes N` sets this gate's rollouts. Only the main closed-loop
    # gate scales; per-profile or per-mode gates (delay_drop, shadow) keep the gate file's
    # counts, or --episodes 100 would multiply a fault grid by a hundred.
    episodes_override: ClassVar[bool] = False

    @abstractmethod
    def run(self, ctx: RunContext) -> GateResult:
        """Measure candidate and baseline; return ``self.result(ctx, ...)`` or ``self.skip(...)``."""

    # ---- helpers every gate uses --------------------------------------------------------
    def knows_metric(self, metric: str) -> bool:
        return any(fnmatch.fnmatchcase(metric, p) for p in self.metric_patterns)

    def result(self, ctx: RunContext, metrics: Metrics, baseline_metrics: Metrics | None = None, *,
               details: dict[str, Any] | None = None, artifacts: list[ArtifactRef] | None = None,
               evidence: dict[str, str] | None = None) -> GateResult:
        """Judge the configured thresholds on ``metrics``; fail when any threshold fails."""
        has_baseline = ctx.baseline is not None and baseline_metrics is not None
        judged = []
        for t in ctx.config.thresholds:
            if t.metric not in metrics:
                raise ConfigError(
                    f"gate {self.name}: threshold on metric {t.metric!r}, which this run did not "
                    f"report; reported: {', '.join(sorted(metrics)) or 'none'}")
            base = baseline_metrics.get(t.metric) if baseline_metrics else None
            judged.append(evaluate(t, metrics[t.metric], base, has_baseline=has_baseline))
        failed = [j for j in judged if j.verdict == Verdict.FAIL]
        return GateResult(
            gate=self.name, owner=ctx.config.owner,
            status=GateStatus.FAIL if failed else GateStatus.PASS,
            reason="; ".join(j.reason for j in failed),
            metrics=metrics, baseline_metrics=baseline_metrics if has_baseline else None,
            thresholds=judged, details=details or {}, artifacts=artifacts or [],
            evidence=evidence or {})

    def skip(self, ctx: RunContext, reason: str) -> GateResult:
        """The gate cannot run on these inputs (e.g. no simulator for the task). Blocks promotion."""
        return GateResult(gate=self.name, owner=ctx.config.owner, status=GateStatus.SKIPPED, reason=reason)
