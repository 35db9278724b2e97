"""The safety projection between a proposal (expert or policy) and the OSC controller.

Two rules, applied in this order: the position part may not carry the end effector out of
the workspace box within one step, and every dimension is clipped to ``|a_i| <= max_delta_i``.
The box rule is a one-step prediction (eef + a * POS_SCALE), the same approximation the
controller's delta semantics make; it never pushes further outward when already outside.
"""

from __future__ import annotations

import numpy as np

from ilgate.release.manifest import SafetyCard
from ilgate.sim.tasks import POS_SCALE


class Projection:
    def __init__(self, safety: SafetyCard):
        self.lo = np.asarray(safety.workspace_lo, dtype=np.float64)  # (3,)
        self.hi = np.asarray(safety.workspace_hi, dtype=np.float64)  # (3,)
        self.max_delta = np.asarray(safety.max_delta, dtype=np.float64)  # (7,)

    def __call__(self, action: np.ndarray, eef_pos: np.ndarray) -> tuple[np.ndarray, bool]:
        """(sent action (7,) float32, whether it differs from the proposal)."""
        proposal = np.asarray(action, dtype=np.float32)
        if proposal.shape != (7,):
            raise ValueError(f"action must have shape (7,), got {proposal.shape}")
        a = proposal.astype(np.float64)
        a = np.where(np.isfinite(a), a, 0.0)  # a NaN proposal must not reach the controller
        # Box rule: the step may go at most as far as the box face; if already outside, only inward.
        lo = np.minimum((self.lo - eef_pos) / POS_SCALE, 0.0)
        hi = np.maximum((self.hi - eef_pos) / POS_SCALE, 0.0)
        a[:3] = np.clip(a[:3], lo, hi)
        a = np.clip(a, -self.max_delta, self.max_delta)
        sent = a.astype(np.float32)
        return sent, bool(np.any(sent != proposal))
