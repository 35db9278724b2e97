"""The gate ladder's registry. Adding a gate = one module defining a ``Gate`` subclass + one
line in ``GATES`` (and its place in ``GATE_ORDER``, the default order of the ladder).

The order a run uses is the gate file's; ``GATE_ORDER`` is the canonical order that the
default gate file follows and that ``ilgate init`` writes.
"""

from ilgate.gates.base import Gate, GateResult, GateStatus, RunContext
from ilgate.gates.offline import OfflineGate
from ilgate.gates.simulation import SimulationGate

GATES: dict[str, Gate] = {
    "offline": OfflineGate(),
    "simulation": SimulationGate(),
}
GATE_ORDER: tuple[str, ...] = ("offline", "simulation")

__all__ = ["GATES", "GATE_ORDER", "Gate", "GateResult", "GateStatus", "RunContext"]
