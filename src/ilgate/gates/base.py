"""The gate interface: a gate takes the run context and returns a result.

A gate measures the candidate (and, on the same frames or seeds, the baseline), hands the
metrics to :meth:`Gate.result`, which judges the gate file's thresholds, and returns a
:class:`GateResult`. It never decides promotion and never writes outside
``ctx.artifacts_dir`` (the hardware card's documents sit beside the report, see that gate).

Everything a gate *is* lives on its ``Gate`` subclass, in its one module: its name and owner,
its ``Options`` (its block in the gate file), the metrics it reports with their units and
notes, its part of the report (headline metrics, tables, figures), the checklist items it
gives evidence for, the gates whose results it needs, and the one metric the ladder's table
shows. Adding a gate = that module + one line in ``ilgate.gates.REGISTRY`` (+ its block in
the gate file).

Everything in a ``GateResult`` is hashed into the report, so it must be a deterministic
function of the inputs and seeds: no wall-clock times (the runner records those outside
the hashed content). What a later gate (or the ladder) reads of an earlier one is that gate's
typed :class:`GateSummary`, never its ``details`` dict: the gate builds it from its own result
and artifacts in :meth:`Gate.summarize`, which the runner calls for every gate it runs (and for
every gate of a finished run it reuses), and hands it to the gates that ``need`` it.
"""

from __future__ import annotations

import fnmatch
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from ilgate.errors import ConfigError, IlgateError
from ilgate.fsio import atomic_write_json
from ilgate.gate_file import GateConfig, GateOptions
from ilgate.hashing import canonical, file_sha256
from ilgate.ledger import LedgerEntry
from ilgate.parallel import SERIAL, Parallel
from ilgate.policies.checkpoint import CheckpointManifest, LoadedPolicy
from ilgate.processor import ProcessorManifest
from ilgate.progress import Advance, ProgressFactory, no_progress  # noqa: F401 - re-exported
from ilgate.release.manifest import CameraCard, ReleaseManifest
from ilgate.release.robot import RobotCard
from ilgate.report.section import Figure, GateSection, ResultJson, Table
from ilgate.verdicts import (
    ArtifactRef,
    Frozen,
    GateResult,
    GateStatus,
    Metrics,
    PairedValues,
    Rules,
    Verdict,
    judge,
)
from ilgate.workspace import Workspace


@dataclass(frozen=True)
class Metric:
    """A metric, or a family of them, that a gate reports."""

    pattern: str  # the name, or an fnmatch pattern for a family ("action_l1.dim.*")
    unit: str  # "m", "s", "fraction", "count", "normalised OSC", ...
    note: str  # what it measures, in one line
    # The gate hands over both arms' values per matched episode / frame (GateResult.paired),
    # so a change bound on it is a paired test. A change bound on any other metric is refused
    # when the gate file is loaded: comparing two point estimates is not a verdict.
    paired: bool = False


class GateSummary(Frozen):
    """What a gate tells the gates after it and the ladder, typed. Derived from the same
    measurements as its result; not itself part of the hashed report."""


@dataclass(frozen=True)
class GateRun:
    """A gate's result with the typed summary it leaves (:meth:`Gate.measure`: run, then summarize)."""

    result: GateResult
    summary: GateSummary | None = None


S = TypeVar("S", bound=GateSummary)
OptionsT = TypeVar("OptionsT", bound=GateOptions)


def summary_of(summaries: Mapping[str, GateSummary], gate: str, kind: type[S]) -> S | None:
    """The summary ``gate`` left, as ``kind``; None when it did not run (or left none)."""
    found = summaries.get(gate)
    if found is None:
        return None
    if not isinstance(found, kind):
        raise IlgateError(f"gate {gate!r} left a {type(found).__name__}, not the {kind.__name__} asked for")
    return found


def reads(policy: Any) -> set[str]:
    """The observation keys a policy's checkpoint reads (none when its manifest does not say: a
    stand-in policy that takes whatever the plant shows it)."""
    features = getattr(getattr(policy, "manifest", None), "features", None)
    return set(getattr(features, "observation_keys", None) or ())


def conditioned(policy: Any) -> bool:
    """Whether a policy acts on an instruction (an intent checkpoint); a stand-in policy does not."""
    return bool(getattr(policy, "conditioned", False))


@dataclass(frozen=True)
class RunContext:
    """Everything a gate may read. Built by the runner for each gate; frozen."""

    workspace: Workspace
    candidate: LoadedPolicy
    baseline: LoadedPolicy | None  # None: no baseline -> change bounds are not evaluated
    release: ReleaseManifest
    release_path: Path  # the release's LeRobotDataset root
    processor: ProcessorManifest
    config: GateConfig
    seeds: tuple[int, ...]  # this gate's seeds; for rollouts disjoint from every seed in the release
    episodes: int | None  # rollouts to run (None for gates that do not roll out)
    artifacts_dir: Path  # this gate's folder inside the report; write only via write_artifact
    earlier: Mapping[str, GateResult] = field(default_factory=dict)  # results of gates already run
    summaries: Mapping[str, GateSummary] = field(default_factory=dict)  # of the ``needs`` gates that ran
    # The ledger's rollback target for this candidate (ilgate.ledger.previous_approved), looked
    # up once by the runner: the decision and the trial card name the same checkpoint.
    previous_approved: LedgerEntry | None = None
    progress: ProgressFactory = no_progress
    report_dir: Path | None = None  # artifacts_dir's report folder (ArtifactRef paths are relative to it)
    # How rollouts are spread (workers, Ray). Wall time only: results are the same bits either way.
    parallel: Parallel = SERIAL
    # The attempts the gate file allows a checkpoint ([ladder] attempts): every bound is judged
    # at its level divided by them, so the error rate a promotion claims holds over every attempt.
    attempts: int = 1

    @property
    def rules(self) -> Rules:
        return Rules(attempts=self.attempts)

    @property
    def cameras(self) -> list[CameraCard]:
        """The release's cameras that either arm reads: what a simulator must render each tick
        (the same camera, at the same size, as was recorded); none for state-based checkpoints."""
        keys = reads(self.candidate) | (reads(self.baseline) if self.baseline is not None else set())
        return [c for c in self.release.task_card.cameras if c.key in keys]

    @property
    def candidate_manifest(self) -> CheckpointManifest:
        return self.candidate.manifest

    @property
    def baseline_manifest(self) -> CheckpointManifest | None:
        return None if self.baseline is None else self.baseline.manifest

    @property
    def options(self) -> GateOptions:
        return self.config.options

    def options_for(self, kind: type[OptionsT]) -> OptionsT:
        """This gate's options as its Options model ``kind``: ``opts = ctx.options_for(MyOptions)``
        (ConfigError when the gate file's options for it are another model)."""
        return self.config.options_as(kind)

    def summary(self, gate: str, kind: type[S]) -> S | None:
        """The typed summary of a gate this one ``needs``; None when that gate did not run."""
        return summary_of(self.summaries, gate, kind)

    def write_artifact(self, name: str, payload: Any) -> ArtifactRef:
        """Write ``payload`` as canonical JSON under this gate's artifact folder."""
        path = self.artifacts_dir / f"{name}.json"
        atomic_write_json(path, canonical(payload))
        root = self.report_dir or self.artifacts_dir.parent
        return ArtifactRef(name=name, path=path.relative_to(root).as_posix(), sha256=file_sha256(path))


class Gate(ABC):
    """Subclass, set the class attributes, implement :meth:`run`, register in ``ilgate.gates``."""

    name: ClassVar[str]
    owner: ClassVar[str]  # who a failure returns to (seed 004 §5.2); the gate file may name another
    Options: ClassVar[type[GateOptions]] = GateOptions
    # What it reports. A threshold on a metric matching none of the patterns is a typo,
    # refused when the gate file is loaded rather than after a long run.
    metrics: ClassVar[tuple[Metric, ...]] = (Metric("*", "", "anything"),)
    # Its part of report.md: the metrics worth a line in a pull-request comment, in order.
    headline: ClassVar[tuple[str, ...]] = ()
    # Promotion-checklist items (ilgate.report.checklist) it gives the main evidence for, and
    # those it adds supporting evidence to (listed after the main evidence).
    checklist: ClassVar[tuple[str, ...]] = ()
    supports: ClassVar[tuple[str, ...]] = ()
    # Gates whose typed summaries it reads (ctx.summary); those that ran before it are handed over.
    needs: ClassVar[tuple[str, ...]] = ()
    # The typed summary it leaves for the gates that need it and the ladder (see summarize); None: none.
    Summary: ClassVar[type[GateSummary] | None] = None
    # The metric `ilgate ladder run` shows for this gate in its table of rungs (None: none).
    ladder_metric: ClassVar[str | None] = None
    # Whether `gate run --episodes N` sets this gate's rollouts. Only the main closed-loop
    # gate scales; per-profile or per-mode gates (delay_drop, shadow) keep the gate file's
    # counts, or --episodes 100 would multiply a fault grid by a hundred.
    episodes_override: ClassVar[bool] = False
    # Whether it rolls out in a simulator (a gate may say so per configuration: needs_simulator).
    simulated: ClassVar[bool] = False
    # Metrics whose change bounds are tested on paired per-episode success/failure outcomes (an
    # exact non-inferiority test, ilgate.noninferiority): `gate plan` and `gate run` size them.
    paired_binary: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def run(self, ctx: RunContext) -> GateResult:
        """Measure candidate and baseline; return ``self.result(ctx, ...)`` or ``self.skip(...)``.
        The summary for the gates after it comes from :meth:`summarize`, not from here."""

    def summarize(self, result: GateResult, artifacts_dir: Path) -> GateSummary | None:
        """The typed summary this gate leaves for the gates that need it, built from its own
        result and the artifacts it wrote under ``artifacts_dir``; None when it leaves none (it
        did not run, or declares no ``Summary``). The runner calls it after every run of the
        gate, and on a finished run it reuses, so it must read only what the run kept."""
        return None

    def measure(self, ctx: RunContext) -> GateRun:
        """Run, then summarize: what a caller outside the runner (a study, an ablation) gets."""
        result = self.run(ctx)
        return GateRun(result, self.summarize(result, ctx.artifacts_dir))

    # ---- its part of the report (pure functions of the result as report.json holds it) ----
    def tables(self, result: ResultJson) -> list[Table]:
        return []

    def figures(self, result: ResultJson) -> list[Figure]:
        return []

    def section(self, result: ResultJson) -> GateSection:
        return GateSection(headline=self.headline, tables=tuple(self.tables(result)),
                           figures=tuple(self.figures(result)))

    # ---- helpers every gate uses --------------------------------------------------------
    @property
    def metric_patterns(self) -> tuple[str, ...]:
        return tuple(m.pattern for m in self.metrics)

    def knows_metric(self, metric: str) -> bool:
        return any(fnmatch.fnmatchcase(metric, p) for p in self.metric_patterns)

    def pairs_metric(self, metric: str) -> bool:
        """Whether the gate reports matched per-unit values of ``metric`` (a change bound's data)."""
        return any(m.paired and fnmatch.fnmatchcase(metric, m.pattern) for m in self.metrics)

    def result(self, ctx: RunContext, metrics: Metrics, baseline_metrics: Metrics | None = None, *,
               details: dict[str, Any] | None = None, artifacts: list[ArtifactRef] | None = None,
               evidence: dict[str, str] | None = None,
               paired: dict[str, PairedValues] | None = None) -> GateResult:
        """Judge the configured thresholds on ``metrics``; fail when any threshold fails.

        paired: metric -> both arms' values on the matched episodes / frames; every change bound
        with a baseline is tested on them (a ConfigError names a change bound left without).
        """
        has_baseline = ctx.baseline is not None and baseline_metrics is not None
        paired = dict(paired or {}) if has_baseline else {}
        judged = []
        for t in ctx.config.thresholds:
            if t.kind == "change" and has_baseline and t.metric in metrics and t.metric not in paired:
                raise ConfigError(
                    f"gate {self.name}: change bound {t.describe()} has no paired data: the gate reported "
                    f"matched per-unit values for {', '.join(sorted(paired)) or 'no metric'}")
            verdict = judge(t, metrics, baseline_metrics, has_baseline=has_baseline,
                            paired=paired.get(t.metric), rules=ctx.rules)
            if verdict is None:
                raise ConfigError(
                    f"gate {self.name}: threshold on metric {t.metric!r}, which this run did not "
                    f"report (mark it optional = true where a robot may lack it); reported: "
                    f"{', '.join(sorted(metrics)) or 'none'}"[:600])
            judged.append(verdict)
        failed = [j for j in judged if j.verdict == Verdict.FAIL]
        return GateResult(
            gate=self.name, owner=ctx.config.owner or self.owner,
            status=GateStatus.FAIL if failed else GateStatus.PASS,
            reason="; ".join(j.reason for j in failed),
            metrics=metrics, baseline_metrics=baseline_metrics if has_baseline else None,
            thresholds=judged, paired=paired, details=details or {}, artifacts=artifacts or [],
            evidence=evidence or {})

    def cannot_report(self, metric: str, space: RobotCard) -> str | None:
        """Why this gate cannot report ``metric`` for a robot whose action space is ``space`` (None:
        it can): a per-dimension metric (``*.dim.<name>``) of a dimension the card does not have."""
        parts = metric.split(".")
        if "dim" in parts[:-1]:
            name = parts[parts.index("dim") + 1]
            if name not in space.names:
                return f"the robot card has no action dimension {name!r} (it has {', '.join(space.names)})"
        return None

    def needs_simulator(self, options: GateOptions) -> bool:
        """Whether the gate, so configured, rolls out in a simulator (checked before a run starts)."""
        return self.simulated

    def skip(self, ctx: RunContext, reason: str) -> GateResult:
        """The gate cannot run on these inputs (e.g. no simulator for the task). Blocks promotion."""
        return GateResult(gate=self.name, owner=ctx.config.owner or self.owner, status=GateStatus.SKIPPED,
                          reason=reason)
