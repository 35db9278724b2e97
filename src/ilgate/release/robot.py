"""The robot card: what a release's action numbers mean, read from the data and a small card.

A LeRobotDataset names its action dimensions (``info.json`` features' ``names``) but not what they
are: absolute joint targets or deltas, degrees or radians, which one is a gripper. Those are
claims about the robot, so ilgate takes them from the user once, at freeze, and hashes them into
the release's task card, where everything downstream reads them instead of a constant::

    # robot.toml — `ilgate freeze-dataset DIR --robot-card robot.toml`
    action_kind = "joint_position"      # joint_position | joint_delta | ee_pose_delta | ee_pose
    units = "deg"                       # one unit for every dimension, or a table by name
    grippers = ["gripper"]              # action dimension names; [] for none, two for bimanual
    names = ["shoulder_pan", …]         # optional when the dataset names its action dimensions
    fps = 30                            # optional: must equal the dataset's
    [limits]                            # optional, by name: [lo, hi] in the card's units
    shoulder_pan = [-110.0, 110.0]

A card that contradicts the data — another dimension count, a gripper that is no dimension, a
limit the recorded actions leave, a non-finite number — is a :class:`~ilgate.errors.DatasetError`
at freeze, before anything is written. ilgate's own robosuite releases carry the same card
(:func:`osc_pose_card`: OSC pose deltas, gripper at 6), so nothing special remains for them.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator

from ilgate.errors import DatasetError
from ilgate.fsio import loads_toml
from ilgate.verdicts import Frozen

ActionKind = Literal["joint_position", "joint_delta", "ee_pose_delta", "ee_pose"]
ACTION_KINDS: tuple[str, ...] = ("joint_position", "joint_delta", "ee_pose_delta", "ee_pose")
# Kinds whose "do nothing" is holding the last command, not the zero vector.
ABSOLUTE_KINDS = ("joint_position", "ee_pose")
CARD_KEYS = ("action_kind", "units", "grippers", "names", "limits", "fps")


class RobotCard(Frozen):
    """The action space of one robot, one entry per action dimension."""

    action_kind: ActionKind = Field(description="what an action row commands")
    names: tuple[str, ...] = Field(description="one name per action dimension, in order")
    units: tuple[str, ...] = Field(description="unit of each dimension, in order (e.g. deg, rad, m)")
    grippers: tuple[str, ...] = Field(description="names of the gripper dimensions (none, one, two)")
    limits: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="name -> [lo, hi] the commands must stay in (card units)")

    @model_validator(mode="after")
    def _consistent(self) -> RobotCard:
        if not self.names:
            raise ValueError("names must name at least one action dimension")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"names must be distinct, got {list(self.names)}")
        if len(self.units) != len(self.names):
            raise ValueError(f"units must give one unit per action dimension ({len(self.names)}), "
                             f"got {len(self.units)}")
        if any(not isinstance(u, str) or not u for u in self.units):
            raise ValueError("every unit must be a non-empty string")
        unknown = [g for g in self.grippers if g not in self.names]
        if unknown:
            raise ValueError(f"grippers {unknown} are not action dimensions (names: {', '.join(self.names)})")
        if len(set(self.grippers)) != len(self.grippers):
            raise ValueError(f"grippers must be distinct, got {list(self.grippers)}")
        for name, (lo, hi) in self.limits.items():
            if name not in self.names:
                raise ValueError(f"limits.{name}: no action dimension of that name")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"limits.{name} must be finite with lo < hi, got [{lo}, {hi}]")
        return self

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def gripper_indices(self) -> tuple[int, ...]:
        return tuple(self.names.index(g) for g in self.grippers)

    @property
    def absolute(self) -> bool:
        """True when an action is a target (hold = repeat the last command), not a delta (hold = 0)."""
        return self.action_kind in ABSOLUTE_KINDS

    def unit(self, name: str) -> str:
        return self.units[self.names.index(name)]


OSC_UNIT = "normalised OSC"  # ilgate's OSC_POSE deltas: ±1 = ±0.05 m, ±0.5 rad per step


OSC_NAMES = ("dx", "dy", "dz", "dax", "day", "daz", "gripper")


def osc_pose_card(names: Sequence[str] = OSC_NAMES) -> RobotCard:
    """ilgate's own robosuite action space: six normalised OSC pose deltas and the gripper (last);
    ``names``: what the release calls the seven dimensions."""
    return RobotCard(action_kind="ee_pose_delta", names=tuple(names), units=(OSC_UNIT,) * 6 + ("command",),
                     grippers=(names[6],))


def is_osc(space: RobotCard) -> bool:
    """Whether ``space`` is ilgate's own OSC pose-delta action space (under any names)."""
    return space.dim == len(OSC_NAMES) and space == osc_pose_card(space.names)


def read_card_file(path: Path) -> dict[str, Any]:
    """A robot card file's TOML table (DatasetError naming the file when it is none: missing,
    unreadable, not UTF-8, not TOML, nested too deeply, a non-finite number)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"robot card {path} does not exist") from None
    except OSError as exc:
        raise DatasetError(f"robot card {path}: {exc.strerror or exc}") from None
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        raise DatasetError(f"robot card {path} is not UTF-8 text") from None
    try:
        return loads_toml(data, finite=False)  # a non-finite limit is refused by name, below
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(f"robot card {path}: not valid TOML: {exc}") from None


def card_from(raw: Mapping[str, Any], *, source: str, action_key: str, dim: int,
              data_names: Sequence[str] | None, fps: int) -> RobotCard:
    """The card ``raw`` (a robot card file's table) for an action feature of ``dim`` dimensions.

    ``data_names``: the dataset's own names for the action dimensions (info.json), which the card
    may omit and must not contradict; ``fps``: the dataset's, which the card may repeat.
    """
    unknown = sorted(set(raw) - set(CARD_KEYS))
    if unknown:
        raise DatasetError(f"{source}: unknown field {unknown[0]!r} (known: {', '.join(CARD_KEYS)})")
    kind = raw.get("action_kind")
    if kind not in ACTION_KINDS:
        raise DatasetError(f"{source}: action_kind must be one of {', '.join(ACTION_KINDS)}, "
                           f"got {kind!r}"[:300])
    names = raw.get("names", list(data_names) if data_names else None)
    if names is None:
        raise DatasetError(f"{source}: the dataset does not name the {dim} dimensions of {action_key!r}; "
                           "the card must (names = [...])")
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise DatasetError(f"{source}: names must be a list of non-empty strings")
    if len(names) != dim:
        raise DatasetError(f"{source}: names {len(names)} action dimensions, the dataset's {action_key!r} "
                           f"has {dim}")
    if data_names and list(data_names) != names:
        raise DatasetError(f"{source}: names {names} contradict the dataset's names for {action_key!r} "
                           f"({list(data_names)})"[:400])
    units = raw.get("units")
    if isinstance(units, str):
        units = [units] * dim
    elif isinstance(units, dict):
        missing = [n for n in names if n not in units]
        extra = sorted(set(units) - set(names))
        if missing or extra:
            raise DatasetError(f"{source}: units must name every action dimension exactly"
                               + (f"; missing {missing}" if missing else "")
                               + (f"; no dimension named {extra}" if extra else ""))
        units = [units[n] for n in names]
    else:
        raise DatasetError(f"{source}: units must be one unit for every dimension or a table by dimension "
                           f"name, got {units!r}"[:300])
    grippers = raw.get("grippers")
    if not isinstance(grippers, list) or not all(isinstance(g, str) for g in grippers):
        raise DatasetError(f"{source}: grippers must be a list of action dimension names ([] for none)")
    limits = raw.get("limits", {})
    def pair(v: Any) -> bool:
        return isinstance(v, list) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)

    if not isinstance(limits, dict) or not all(pair(v) for v in limits.values()):
        raise DatasetError(f"{source}: limits must be a table of name = [lo, hi] numbers")
    if "fps" in raw and raw["fps"] != fps:
        raise DatasetError(f"{source}: fps {raw['fps']!r} disagrees with the dataset's fps {fps}")
    try:
        return RobotCard(action_kind=kind, names=tuple(names), units=tuple(units), grippers=tuple(grippers),
                         limits={k: (float(v[0]), float(v[1])) for k, v in limits.items()})
    except ValidationError as exc:
        raise DatasetError(f"{source}: {exc.errors()[0]['msg'].removeprefix('Value error, ')}") from None


def check_limits(card: RobotCard, lo: Sequence[float], hi: Sequence[float], *, source: str,
                 what: str) -> None:
    """Refuse a card whose limits the recorded actions (their min ``lo`` and max ``hi``) leave."""
    for name, (a, b) in card.limits.items():
        i = card.names.index(name)
        if lo[i] < a or hi[i] > b:
            raise DatasetError(f"{source}: limits.{name} = [{a}, {b}] {card.units[i]}, but {what} reach "
                               f"[{lo[i]:.6g}, {hi[i]:.6g}]")
