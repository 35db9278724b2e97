"""The executor's configuration: the controller side of the timing contract, as gate-file data."""

from __future__ import annotations

import math
from typing import Any

from pydantic import Field, ValidationError, model_validator

from ilgate.errors import ConfigError
from ilgate.runtime.chunk import ABSOLUTE_MODES, ControllerMode, FallbackKind
from ilgate.verdicts import Frozen


def validate_config(cls, data: dict, what: str):
    """``cls.model_validate(data)`` with pydantic's errors as one ConfigError line naming the bad values."""
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        msg = "; ".join(f"{'.'.join(map(str, err['loc'])) or what}: {err['msg']} (got {err.get('input')!r})"
                        for err in e.errors())
        raise ConfigError(f"bad {what}: {msg}") from None


class ExecutorConfig(Frozen):
    """The controller side's contract. All times in seconds on ``clock_domain``."""

    clock_domain: str = Field(min_length=1, description="the one clock chunks and ticks must share")
    control_period: float = Field(
        gt=0, description="1/f_c (s): each action row owns one period around its time"
    )
    controller_mode: ControllerMode = Field(
        ControllerMode.OSC_POSE_DELTA,
        description="what action numbers mean; chunks for another mode are refused",
    )
    action_dim: int = Field(7, ge=1, description="A; ilgate's OSC_POSE action is 6 pose deltas + gripper")
    grippers: tuple[int, ...] = Field(
        (6,), description="action dimensions held at their last value on fallback (none, one, two)")
    initial_gripper: float = Field(
        -1.0, description="gripper value held before any command (robosuite: -1 open)"
    )
    initial_command: tuple[float, ...] | None = Field(
        None, description="absolute modes: the command held before any chunk ran (e.g. the measured "
                          "joint positions at start); required there, unused for delta modes")
    max_age: float | None = Field(
        None,
        gt=0,
        description="the controller's own cap (s) on a chunk's max_age: the policy cannot extend it",
    )
    state_threshold: float | None = Field(
        None, gt=0, description="largest scaled L2 distance current vs conditioning state; None = no check")
    state_scale: tuple[float, ...] | None = Field(
        None, description="per-dimension divisor before the distance (e.g. train-split std)")
    state_step: float = Field(
        0.0, ge=0, description="allowance added to state_threshold per control period since the chunk's "
                               "observation: the robot moving along the chunk is not divergence")
    aggregate: bool = Field(
        True, description="False: the newest valid chunk replaces the queue (no blending)"
    )
    aggregation_lambda: float = Field(
        0.5, ge=0, description="lambda in exp(-lambda * age), 1/s; 0.5 ~ ACT's m=0.01 per step at 50 Hz")
    deadline: float | None = Field(
        None, gt=0, description="decision budget (s): a chunk arriving after obs_time + deadline is a miss")
    action_bound: float | None = Field(
        None, gt=0, description="largest |action| accepted in any dimension (1.0 for normalised OSC)")
    action_range: tuple[tuple[float, ...], tuple[float, ...]] | None = Field(
        None, description="(lo, hi) per action dimension a chunk's every row must stay inside (e.g. a "
                          "joint's limits); None = not checked")
    config_hash: str | None = Field(None, description="the policy config expected; None = not checked")
    calibration_epoch: str | None = Field(None, description="the calibration in force; None = not checked")
    fallback: dict[str, FallbackKind] = Field(
        default_factory=dict, description="phase -> controller-validated fallback; wins over the chunk's own")
    default_fallback: FallbackKind = Field(FallbackKind.HOLD, description="fallback for a phase nobody named")

    @model_validator(mode="before")
    @classmethod
    def _one_gripper(cls, data: Any) -> Any:
        """``gripper_index`` (one index, or None for none) is the one-gripper spelling of ``grippers``."""
        if isinstance(data, dict) and "gripper_index" in data:
            data = dict(data)
            gi = data.pop("gripper_index")
            if "grippers" in data:
                raise ValueError("give grippers or gripper_index, not both")
            data["grippers"] = () if gi is None else (gi,)
        return data

    @property
    def absolute(self) -> bool:
        """Actions are targets: the fallback holds the last command, not zero motion."""
        return self.controller_mode in ABSOLUTE_MODES

    @model_validator(mode="after")
    def _check(self):
        bad = [g for g in self.grippers if not 0 <= g < self.action_dim]
        if bad or len(set(self.grippers)) != len(self.grippers):
            raise ValueError(f"grippers must be distinct indices of an action of dim {self.action_dim}, "
                             f"got {list(self.grippers)}")
        # An absolute mode's initial_command may be left for each episode to set (the command in
        # force when it starts); the executor refuses to run without one.
        if self.absolute and self.initial_command is not None:
            if len(self.initial_command) != self.action_dim or not all(
                    math.isfinite(v) for v in self.initial_command):
                raise ValueError(f"initial_command must be {self.action_dim} finite numbers, "
                                 f"got {list(self.initial_command)[:12]}")
        if self.action_range is not None:
            lo, hi = self.action_range
            if len(lo) != self.action_dim or len(hi) != self.action_dim or not all(
                    math.isfinite(a) and math.isfinite(b) and a <= b for a, b in zip(lo, hi, strict=True)):
                raise ValueError(f"action_range must be two lists of {self.action_dim} finite numbers with "
                                 f"lo <= hi, got {[list(lo)[:8], list(hi)[:8]]}")
        if self.state_scale is not None and not all(s > 0 and math.isfinite(s) for s in self.state_scale):
            raise ValueError(f"state_scale entries must be finite and > 0, got {list(self.state_scale)}")
        if self.state_scale is not None and self.state_threshold is None:
            raise ValueError("state_scale is set but state_threshold is None: the scale would be unused")
        return self

    @classmethod
    def from_dict(cls, data: dict) -> ExecutorConfig:
        """Validate a gate-file table; pydantic's errors become one ConfigError line."""
        return validate_config(cls, data, "executor config")
