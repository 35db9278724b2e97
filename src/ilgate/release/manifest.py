"""The dataset-release manifest: what a frozen release *is*. Every later artifact cites it.

All models are frozen and refuse unknown fields. The release id is a digest of the
manifest's content (never of a timestamp or a path), computed in :mod:`ilgate.hashing`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

SplitName = Literal["train", "val", "test"]
SPLITS: tuple[SplitName, ...] = ("train", "val", "test")
# The seed's evaluator phases (004 §6); Lift uses the ones that apply.
PHASES: tuple[str, ...] = ("acquire", "grasp", "transport", "pre_contact", "insert", "release", "retreat")
# Name of the sidecar ilgate's collector writes inside a LeRobotDataset (task card + episode groups).
SIDECAR = "meta/ilgate.json"


class Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class SafetyCard(Frozen):
    """The safety projection between the expert/policy proposal and the controller."""

    workspace_lo: list[float] = Field(description="eef position box lower corner (m, robot base frame)")
    workspace_hi: list[float] = Field(description="eef position box upper corner (m, robot base frame)")
    max_delta: list[float] = Field(description="per-step bound on |action| per dimension (normalised OSC units)")
    contact_force_limit: float = Field(description="N; a contact above this counts as a safety event")


class TaskCard(Frozen):
    """What the actions mean and how the data was produced (004 §5.1 step 1)."""

    task: str = Field(description="task name, e.g. 'lift' or 'square'")
    env_name: str | None = Field(None, description="robosuite environment to evaluate in; None = no simulator")
    robot: str = Field("unknown", description="robot model")
    controller: str = Field("unknown", description="controller that consumed the actions, e.g. OSC_POSE")
    fps: int = Field(description="control / recording rate (Hz)")
    horizon: int | None = Field(None, description="max control steps per episode in the simulator")
    action_key: str = Field(description="the dataset column that is the training target")
    action_semantics: str = Field(description="'proposal' (before safety projection) or 'sent' (after)")
    action_units: str = Field("", description="units and scaling of the action vector")
    action_frame: str = Field("", description="frame of the action's Cartesian parts")
    action_names: list[str] = Field(default_factory=list, description="one name per action dimension")
    state_key: str = Field(description="proprioception column")
    env_state_key: str | None = Field(None, description="object-state column")
    observation_layout: dict[str, list[str]] = Field(
        default_factory=dict, description="feature -> ordered component names")
    phases: list[str] = Field(default_factory=list, description="phase names; the `phase` column indexes this")
    calibration_bias: dict[str, dict[str, list[float]]] = Field(
        default_factory=dict,
        description="calibration epoch -> feature -> additive bias on the *observed* vector")
    init_bins: dict[str, list[float]] = Field(
        default_factory=dict, description="initial-state bin -> [x_lo, x_hi, y_lo, y_hi] of the object")
    safety: SafetyCard | None = Field(None, description="projection limits (None when unknown)")


class FileEntry(Frozen):
    path: str = Field(description="path inside the release, POSIX separators")
    sha256: str
    size: int


class Episode(Frozen):
    episode_index: int
    length: int = Field(description="frames")
    groups: dict[str, str] = Field(description="group key -> value (operator, scene, object, calibration_epoch, ...)")
    seed: int | None = Field(None, description="simulator seed that produced it")
    init_bin: str | None = Field(None, description="initial-state bin")
    success: bool | None = Field(None, description="task success; failures are kept, never dropped")
    split: Literal["train", "val", "test", "excluded"]


class Exclusion(Frozen):
    episode_index: int
    reason: str


class SplitManifest(Frozen):
    rule: str = Field(description="which rule made the split: held_out | splits_file | default_holdout | random_80_10_10")
    description: str = Field(description="the rule in words, with the held-out values")
    split_by: list[str] = Field(description="group keys kept independent across splits")
    held_out: dict[str, dict[str, list[str]]] = Field(
        description="'val'/'test' -> key -> held-out values")
    episodes: dict[str, list[int]] = Field(description="split -> episode indices")
    group_map: dict[str, dict[str, str]] = Field(description="key -> value -> split ('mixed' never occurs)")
    excluded: list[Exclusion] = Field(default_factory=list)
    seed: int | None = Field(None, description="seed of the random rule")


class FeatureStats(Frozen):
    mean: list[float]
    std: list[float] = Field(description="floored at std_floor")
    min: list[float]
    max: list[float]
    q01: list[float]
    q99: list[float]
    count: int = Field(description="frames the statistics were computed from (train split only)")


class NormStats(Frozen):
    split: Literal["train"] = "train"
    std_floor: float
    features: dict[str, FeatureStats]
    digest: str = Field(description="digest of `features` and `std_floor`")


class FeatureSchema(Frozen):
    dtype: str
    shape: list[int]
    names: list[str] | None = None


class ReleaseManifest(Frozen):
    release_id: str
    format: Literal["ilgate.release/1"] = "ilgate.release/1"
    parent: str | None = Field(None, description="release this one derives from")
    source: str = Field(description="codebase_version of the LeRobotDataset, e.g. v3.0")
    task_card: TaskCard
    schema_: dict[str, FeatureSchema] = Field(alias="schema")
    schema_digest: str
    files: list[FileEntry]
    episodes: list[Episode]
    splits: SplitManifest
    stats: NormStats

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    def split_episodes(self, split: SplitName) -> list[int]:
        return list(self.splits.episodes.get(split, []))

    def episode(self, index: int) -> Episode:
        for ep in self.episodes:
            if ep.episode_index == index:
                return ep
        raise KeyError(index)
