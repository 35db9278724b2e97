"""The gate ladder's registry. Adding a gate = one module defining a ``Gate`` subclass + one
line in ``GATES`` (and its place in ``GATE_ORDER``, the default order of the ladder).

The order a run uses is the gate file's; ``GATE_ORDER`` is the canonical order that the
default gate file follows and that ``ilgate init`` writes.
"""

from ilgate.gates.base import Gate, GateResult, GateStatus, RunContext
from ilgate.gates.delay_drop import DelayDropGate
from ilgate.gates.hardware_card import HardwareCardGate
from ilgate.gates.offline import OfflineGate
from ilgate.gates.sequence_replay import SequenceReplayGate
from ilgate.gates.shadow import ShadowGate
from ilgate.gates.simulation import SimulationGate

GATES: dict[str, Gate] = {
    "offline": OfflineGate(),
    "sequence_replay": SequenceReplayGate(),
    "simulation": SimulationGate(),
    "delay_drop": DelayDropGate(),
    "shadow": ShadowGate(),
    "hardware_card": HardwareCardGate(),
}
GATE_ORDER: tuple[str, ...] = ("offline", "sequence_replay", "simulation", "delay_drop", "shadow", "hardware_card")

__all__ = ["GATES", "GATE_ORDER", "Gate", "GateResult", "GateStatus", "RunContext"]
