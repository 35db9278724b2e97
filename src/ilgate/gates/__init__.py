"""The gates' registry. Adding a gate = one module defining a ``Gate`` subclass (which declares
everything the gate is: see :mod:`ilgate.gates.base`) + one line in ``REGISTRY`` (+ its block
in the gate file, ``src/ilgate/data/ladder.toml``).

``REGISTRY`` is in the canonical order: the order the default gate file follows and the order
the report lists a checklist item's evidence in. The order a run uses is its gate file's.
"""

from ilgate.gates.base import Gate, GateResult, GateStatus, RunContext
from ilgate.gates.delay_drop import DelayDropGate
from ilgate.gates.hardware_card import HardwareCardGate
from ilgate.gates.offline import OfflineGate
from ilgate.gates.sequence_replay import SequenceReplayGate
from ilgate.gates.shadow import ShadowGate
from ilgate.gates.simulation import SimulationGate

REGISTRY: tuple[Gate, ...] = (
    OfflineGate(),
    SequenceReplayGate(),
    SimulationGate(),
    DelayDropGate(),
    ShadowGate(),
    HardwareCardGate(),
)
GATES: dict[str, Gate] = {g.name: g for g in REGISTRY}  # by name, in REGISTRY's order
GATE_ORDER: tuple[str, ...] = tuple(GATES)

__all__ = ["GATES", "GATE_ORDER", "REGISTRY", "Gate", "GateResult", "GateStatus", "RunContext"]
