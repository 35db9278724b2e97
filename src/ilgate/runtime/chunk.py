"""One action chunk and the metadata the seed (004 §4.2) attaches to it.

A chunk is built once per inference (~10 Hz) and read on every control tick (~50 Hz), so it is
a slotted frozen dataclass rather than a pydantic model: attribute reads stay plain slot loads,
and the validation below runs once, at construction. Arrays are copied and made read-only so
that no one can change a chunk after the executor has checked it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from types import MappingProxyType

import numpy as np

from ilgate.errors import IlgateError
from ilgate.hashing import digest


class ReplacementRule(StrEnum):
    REPLACE = "replace"  # once it covers the current tick, the chunk alone drives; older chunks go
    AGGREGATE = "aggregate"  # it is blended with older overlapping chunks (ACT temporal ensembling)


class FallbackKind(StrEnum):
    # Both send zero motion with the gripper held at its last commanded value: for a delta
    # controller zero keeps the target where the arm is, for a velocity controller it stops.
    # They stay distinct names because the trial card records which one was validated.
    HOLD = "hold"
    ZERO_VELOCITY = "zero_velocity"


class ControllerMode(StrEnum):
    # What "do nothing" is decides the fallback. For the delta and velocity modes it is the zero
    # vector (grippers held); for the absolute modes (ABSOLUTE_MODES) it is the last command sent,
    # every dimension — zero there would command every joint to 0.
    OSC_POSE_DELTA = "osc_pose_delta"
    OSC_POSITION_DELTA = "osc_position_delta"
    JOINT_VELOCITY = "joint_velocity"
    JOINT_DELTA = "joint_delta"
    JOINT_POSITION = "joint_position"
    EE_POSE = "ee_pose"


ABSOLUTE_MODES = frozenset({ControllerMode.JOINT_POSITION, ControllerMode.EE_POSE})


class Authority(StrEnum):
    AUTONOMOUS = "autonomous"  # the policy's chunks may drive the controller
    OPERATOR = "operator"  # takeover: a human drives, chunks are refused and the queue purged
    STOPPED = "stopped"  # an independent stop holds the robot; nothing from the policy runs


def _frozen_array(value, name: str, ndim: int) -> np.ndarray:
    arr = np.array(value, dtype=np.float64, copy=True)
    if arr.ndim != ndim:
        raise IlgateError(f"chunk {name} must have {ndim} dimension(s), got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class Chunk:
    """K predicted actions and the provenance needed to decide whether any of them may run.

    Times are seconds on the clock named by ``clock_domain``; the executor refuses a chunk from
    another domain. ``actions[k]`` is intended for ``action_times[k]`` (ACT's a_{t+k|t}).
    """

    checkpoint_id: str  # which policy produced it: provenance in every executed action
    config_hash: str  # processor + model config digest: a chunk from another config is refused
    chunk_id: str  # unique per inference; duplicated deliveries share it
    sequence: int  # monotonic per policy stream: reorder and duplicate detection
    obs_time: float  # event time of the conditioning observation: every age is measured from it
    clock_domain: str  # which monotonic clock all the times above and below are on
    inference_start: float  # when the policy began: with inference_end, the measured latency
    inference_end: float  # when the chunk left the policy
    action_times: np.ndarray  # (K,) intended execution time of each action row, increasing
    max_age: float  # seconds after obs_time past which no row of the chunk may execute
    phase: str  # task phase the observation was in: a phase change invalidates the chunk
    controller_mode: ControllerMode  # what the action numbers mean; must match the controller
    calibration_epoch: str  # sensor calibration the observation was taken under
    state: np.ndarray  # (S,) conditioning state vector, for the divergence check
    actions: np.ndarray  # (K, A) the predicted actions, raw controller units
    aggregation_eligible: bool = True  # False: never blended with other chunks
    replacement: ReplacementRule = ReplacementRule.AGGREGATE  # how it meets older chunks
    fallback: Mapping[str, FallbackKind] = field(default_factory=dict)  # phase -> validated fallback
    _times: tuple[float, ...] = field(init=False, repr=False)  # action_times as floats, for bisect
    _digest: list = field(init=False, repr=False)  # lazily filled one-slot cache of state_digest

    def __post_init__(self):
        set_ = object.__setattr__
        actions = _frozen_array(self.actions, "actions", 2)
        times = _frozen_array(self.action_times, "action_times", 1)
        state = _frozen_array(self.state, "state", 1)
        k, a = actions.shape
        if k < 1 or a < 1:
            raise IlgateError(f"chunk {self.chunk_id!r}: actions must be (K>=1, A>=1), got {actions.shape}")
        if times.shape != (k,):
            raise IlgateError(f"chunk {self.chunk_id!r}: action_times must have one entry per action row "
                              f"(K={k}), got shape {times.shape}")
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
            raise IlgateError(f"chunk {self.chunk_id!r}: action_times must be finite and strictly "
                              f"increasing, got {times.tolist()}")
        for name in ("obs_time", "inference_start", "inference_end", "max_age"):
            if not math.isfinite(getattr(self, name)):
                raise IlgateError(
                    f"chunk {self.chunk_id!r}: {name} must be finite, got {getattr(self, name)!r}"
                )
        if not self.obs_time <= self.inference_start <= self.inference_end:
            raise IlgateError(f"chunk {self.chunk_id!r}: need obs_time <= inference_start <= inference_end, "
                              f"got {self.obs_time}, {self.inference_start}, {self.inference_end}")
        if self.max_age <= 0:
            raise IlgateError(f"chunk {self.chunk_id!r}: max_age must be > 0 s, got {self.max_age}")
        if self.sequence < 0:
            raise IlgateError(f"chunk {self.chunk_id!r}: sequence must be >= 0, got {self.sequence}")
        if not self.clock_domain:
            raise IlgateError(
                f"chunk {self.chunk_id!r}: clock_domain must be named, got {self.clock_domain!r}"
            )
        set_(self, "actions", actions)
        set_(self, "action_times", times)
        set_(self, "state", state)
        try:
            set_(self, "controller_mode", ControllerMode(self.controller_mode))
            set_(self, "replacement", ReplacementRule(self.replacement))
            set_(
                self,
                "fallback",
                MappingProxyType({str(p): FallbackKind(f) for p, f in self.fallback.items()}),
            )
        except ValueError as e:  # the enum's own message names the bad value
            raise IlgateError(f"chunk {self.chunk_id!r}: {e}") from None
        set_(self, "_times", tuple(times.tolist()))
        set_(self, "_digest", [])

    @property
    def chunk_size(self) -> int:
        """K, the number of action rows."""
        return self.actions.shape[0]

    @property
    def state_digest(self) -> str:
        """Compact fingerprint of the conditioning state (for logs; the vector is for distances)."""
        if not self._digest:
            self._digest.append(digest(self.state))
        return self._digest[0]

    def expires_at(self, cap: float | None = None) -> float:
        """The time after which no row may run: obs_time + max_age (capped by the executor's limit)."""
        age = self.max_age if cap is None else min(self.max_age, cap)
        return self.obs_time + age

    def provenance(self) -> dict:
        """JSON-ready metadata (no action values) for reports and event logs."""
        return {
            "checkpoint_id": self.checkpoint_id, "config_hash": self.config_hash, "chunk_id": self.chunk_id,
            "sequence": self.sequence, "obs_time": self.obs_time, "clock_domain": self.clock_domain,
            "inference_start": self.inference_start, "inference_end": self.inference_end,
            "action_times": list(self._times), "max_age": self.max_age, "phase": self.phase,
            "controller_mode": str(self.controller_mode), "calibration_epoch": self.calibration_epoch,
            "state_digest": self.state_digest, "aggregation_eligible": self.aggregation_eligible,
            "replacement": str(self.replacement), "fallback": {p: str(f) for p, f in self.fallback.items()},
            "chunk_size": self.chunk_size, "action_dim": int(self.actions.shape[1]),
        }
