"""ilgate.runtime: the timing contract between a chunking policy and a controller (seed 004 §4).

Pure Python + numpy; no simulator. ``Chunk`` carries a prediction and its provenance,
``ChunkExecutor`` decides tick by tick what may run, ``FaultProfile``/``ChunkPipeline``/``simulate``
inject latency, jitter, drop, reorder and duplication, and ``InvariantMonitor`` checks from the
outside that nothing expired or rejected was ever executed.
"""

from ilgate.runtime.chunk import Authority, Chunk, ControllerMode, FallbackKind, ReplacementRule
from ilgate.runtime.clock import (
    SIM_CLOCK,
    ConstantLatency,
    EmpiricalLatency,
    FaultDraw,
    FaultProfile,
    FaultSampler,
    LogNormalLatency,
    MonotonicClock,
    SimClock,
    SpikeLatency,
)
from ilgate.runtime.config import ExecutorConfig
from ilgate.runtime.events import (
    STALE_REASONS,
    ActionSource,
    Event,
    EventKind,
    ExecutedAction,
    ExecutorMetrics,
    Percentiles,
    RejectReason,
)
from ilgate.runtime.executor import ChunkExecutor, Submission
from ilgate.runtime.invariant import InvariantMonitor
from ilgate.runtime.pipeline import (
    ChunkPipeline,
    ChunkStamp,
    PipelineStats,
    Plant,
    PlantStep,
    SimulationResult,
    simulate,
)

__all__ = [
    "SIM_CLOCK", "STALE_REASONS", "ActionSource", "Authority", "Chunk", "ChunkExecutor", "ChunkPipeline",
    "ChunkStamp", "ConstantLatency", "ControllerMode", "EmpiricalLatency", "Event", "EventKind",
    "ExecutedAction", "ExecutorConfig", "ExecutorMetrics", "FallbackKind", "FaultDraw", "FaultProfile",
    "FaultSampler", "InvariantMonitor", "LogNormalLatency", "MonotonicClock", "Percentiles", "PipelineStats",
    "Plant", "PlantStep", "RejectReason", "ReplacementRule", "SimClock", "SimulationResult", "SpikeLatency",
    "Submission", "simulate",
]
