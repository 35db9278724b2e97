"""The dataset-release manifest: what a frozen release *is*. Every later artifact cites it.

All models are frozen and refuse unknown fields. The release id is a digest of the
manifest's content (never of a timestamp or a path), computed in :mod:`ilgate.hashing`:
``release_id = short_id("rel", digest_without(manifest, "release_id"))``.
"""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal

from pydantic import (
    ConfigDict,
    Field,
    field_validator,
)

from ilgate.hashing import digest, digest_without, short_id
from ilgate.release.robot import RobotCard
from ilgate.verdicts import Frozen, Grown

SplitName = Literal["train", "val", "test"]
SPLITS: tuple[SplitName, ...] = ("train", "val", "test")
EXCLUDED = "excluded"
# The seed's evaluator phases (004 §6); Lift uses the ones that apply.
PHASES: tuple[str, ...] = ("acquire", "grasp", "transport", "pre_contact", "insert", "release", "retreat")
# Name of the sidecar ilgate's collector writes inside a LeRobotDataset (task card + episode groups).
SIDECAR = "meta/ilgate.json"
RELEASE_FORMAT: Final = "ilgate.release/1"
RELEASE_PREFIX = "rel"


class SafetyCard(Frozen):
    """The safety projection between the expert/policy proposal and the controller."""

    workspace_lo: list[float] = Field(description="eef position box lower corner (m, robot base frame)")
    workspace_hi: list[float] = Field(description="eef position box upper corner (m, robot base frame)")
    max_delta: list[float] = Field(
        description="per-step bound per action dimension, in the action's units: |action| for OSC_POSE "
        "(normalised), |target - current joint position| (rad) for JOINT_POSITION"
    )
    contact_force_limit: float = Field(description="N; a contact above this counts as a safety event")


class CameraCard(Frozen):
    """One camera stream of a task: what the policy sees, at which size (issue 23)."""

    name: str = Field(description="the simulator's (or rig's) camera name, e.g. robosuite's 'agentview'")
    key: str = Field(description="the dataset feature, observation.images.<name>")
    height: int = Field(gt=0, description="pixels")
    width: int = Field(gt=0, description="pixels")
    sees: str = Field("", description="what the camera looks at, in words")
    encoding: dict[str, str] = Field(
        default_factory=dict, description="how the frames are stored: codec, pixel format, container")


class TaskCard(Grown):
    """What the actions mean and how the data was produced (004 §5.1 step 1)."""

    # Releases frozen before robot cards and cameras keep their ids.
    UNWRITTEN_AT_DEFAULT = ("robot_card", "cameras")

    task: str = Field(description="task name, e.g. 'lift' or 'square'")
    env_name: str | None = Field(
        None, description="robosuite environment to evaluate in; None = no simulator"
    )
    robot: str = Field("unknown", description="robot model")
    controller: str = Field("unknown", description="controller that consumed the actions, e.g. OSC_POSE")
    fps: int = Field(description="control / recording rate (Hz)")
    horizon: int | None = Field(None, description="max control steps per episode in the simulator")
    action_key: str = Field(description="the dataset column that is the training target")
    action_semantics: str = Field(
        description="'proposal' (before safety projection), 'sent' (after) or 'unknown'"
    )
    action_units: str = Field("", description="units and scaling of the action vector")
    action_frame: str = Field("", description="frame of the action's Cartesian parts")
    action_names: list[str] = Field(default_factory=list, description="one name per action dimension")
    state_key: str = Field(description="proprioception column")
    env_state_key: str | None = Field(None, description="object-state column")
    observation_layout: dict[str, list[str]] = Field(
        default_factory=dict, description="feature -> ordered component names")
    observation_units: dict[str, list[str]] = Field(
        default_factory=dict, description="feature -> unit (and frame) of each component, in layout order")
    phases: list[str] = Field(
        default_factory=list, description="phase names; the `phase` column indexes this"
    )
    label_sources: list[str] = Field(
        default_factory=list, description="label source names; the `label_source` column indexes this")
    calibration_bias: dict[str, dict[str, list[float]]] = Field(
        default_factory=dict,
        description="calibration epoch -> feature -> additive bias on the *observed* vector")
    init_bins: dict[str, list[float]] = Field(
        default_factory=dict, description="initial-state bin -> [x_lo, x_hi, y_lo, y_hi] of the object")
    safety: SafetyCard | None = Field(None, description="projection limits (None when unknown)")
    robot_card: RobotCard | None = Field(
        None, description="what the action numbers mean (ilgate.release.robot; None: not given)")
    cameras: list[CameraCard] = Field(
        default_factory=list, description="camera streams recorded beside the state (empty: none)")


    def camera(self, key: str) -> CameraCard | None:
        """The card of the camera feeding feature ``key`` (None: not a camera of this task)."""
        return next((c for c in self.cameras if c.key == key), None)

    @field_validator("fps")
    @classmethod
    def _fps_positive(cls, v: int) -> int:
        if v <= 0:
            raise ValueError(f"fps must be > 0, got {v}")
        return v


class FileEntry(Frozen):
    path: str = Field(description="path inside the release, POSIX separators; the key verify compares on")
    sha256: str = Field(description="content digest; also the blob's name in the store")
    size: int = Field(description="bytes; a cheap first check before re-hashing")

    @field_validator("path")
    @classmethod
    def _inside(cls, v: str) -> str:
        # A manifest is read from disk and may have been edited: its paths are joined to a root
        # (verify, the store, a checkpoint folder), so each must stay inside that root.
        parts = v.split("/")
        if (not v or v.startswith("/") or "\\" in v or "\0" in v
                or any(part in ("", ".", "..") for part in parts)):
            raise ValueError(f"file path must be relative, normalised and inside its root, got {v[:120]!r}")
        return v

    @field_validator("sha256")
    @classmethod
    def _hex(cls, v: str) -> str:
        if len(v) != 64 or v.strip("0123456789abcdef"):
            raise ValueError(f"sha256 must be 64 lowercase hex digits, got {v[:80]!r}")
        return v


class Episode(Frozen):
    episode_index: int = Field(description="lerobot's episode index (the key of every other table)")
    length: int = Field(description="frames")
    groups: dict[str, str] = Field(
        description="group key -> value (operator, scene, object, calibration_epoch, ...)"
    )
    seed: int | None = Field(None, description="simulator seed that produced it")
    init_bin: str | None = Field(None, description="initial-state bin")
    success: bool | None = Field(None, description="task success; failures are kept, never dropped")
    noise_sigma: float | None = Field(
        None, description="DART σ on the executed action (0: none; None: unknown)"
    )
    dagger_round: int | None = Field(
        None, description="DAgger round that collected it (None: not a DAgger episode)"
    )
    split: Literal["train", "val", "test", "excluded"] = Field(description="where the split rule put it")


class Exclusion(Frozen):
    episode_index: int = Field(description="the episode left out of every split")
    reason: str = Field(description="why, naming the keys and values that straddle")


class SplitManifest(Frozen):
    rule: Literal["held_out", "splits_file", "default_holdout", "inherited", "random_80_10_10"] = Field(
        description="which rule made the split")
    description: str = Field(description="the rule in words, with the held-out values")
    split_by: list[str] = Field(description="group keys kept independent across splits")
    held_out: dict[str, dict[str, list[str]]] = Field(
        description="'val'/'test' -> key -> held-out values")
    episodes: dict[str, list[int]] = Field(description="split -> episode indices (sorted)")
    group_map: dict[str, dict[str, str]] = Field(
        description="split-by key -> value -> split ('excluded' when only excluded episodes carry it)")
    excluded: list[Exclusion] = Field(
        default_factory=list, description="episodes in no split, with the reason"
    )
    seed: int | None = Field(None, description="seed of the random rule (default rule: of the val sample)")
    purpose: dict[str, str] = Field(
        default_factory=dict, description="split -> what it is for (val measures fit, test generalisation)")


class FeatureStats(Frozen):
    mean: list[float] = Field(description="per-dimension mean over train frames")
    std: list[float] = Field(description="population std, floored at NormStats.std_floor")
    min: list[float] = Field(description="per-dimension minimum over train frames")
    max: list[float] = Field(description="per-dimension maximum over train frames")
    q01: list[float] = Field(description="1st percentile (linear interpolation)")
    q99: list[float] = Field(description="99th percentile (linear interpolation)")
    count: int = Field(description="frames the statistics were computed from (train split only)")

    @field_validator("std")
    @classmethod
    def _std_positive(cls, v: list[float]) -> list[float]:
        bad = [s for s in v if not s > 0]
        if bad:
            raise ValueError(f"std must be > 0 (floored), got {bad[0]}")
        return v


class NormStats(Frozen):
    split: Literal["train"] = Field("train", description="statistics never see val/test frames")
    std_floor: float = Field(
        description="std below this is raised to it, so near-constant dims do not explode"
    )
    quantile_stride: int = Field(
        1, description="q01/q99 use every k-th train frame (1 = exact); bounds the sort on big releases")
    features: dict[str, FeatureStats] = Field(description="numeric feature -> statistics")
    digest: str = Field(description="digest of `features`, `std_floor` and `quantile_stride`")

    @staticmethod
    def compute_digest(features: dict[str, Any], std_floor: float, quantile_stride: int) -> str:
        return digest({"features": features, "std_floor": std_floor, "quantile_stride": quantile_stride})


class FeatureSchema(Frozen):
    dtype: str = Field(description="lerobot dtype (float32, int64, image, video, ...)")
    shape: list[Annotated[int, Field(ge=0)]] = Field(description="per-frame shape")
    names: list[str] | dict[str, Any] | None = Field(
        None, description="component names as info.json gives them"
    )


class ReleaseManifest(Frozen):
    release_id: str = Field(description="rel-<16 hex> of the digest of everything below")
    format: Literal["ilgate.release/1"] = Field(RELEASE_FORMAT, description="manifest layout version")
    parent: str | None = Field(None, description="release this one derives from")
    source: str = Field(description="codebase_version of the LeRobotDataset, e.g. v3.0")
    task_card: TaskCard = Field(description="what the actions and observations mean")
    schema_: dict[str, FeatureSchema] = Field(alias="schema", description="info.json features")
    schema_digest: str = Field(description="digest of the schema; a changed feature changes it")
    files: list[FileEntry] = Field(description="every file of the release, sorted by path")
    episodes: list[Episode] = Field(description="the episode table, sorted by index")
    splits: SplitManifest = Field(description="which episode is in which split, and why")
    stats: NormStats = Field(description="train-only normalisation statistics")

    model_config = ConfigDict(populate_by_name=True)  # merged with Frozen's: `schema` or `schema_`

    def split_episodes(self, split: SplitName) -> list[int]:
        return list(self.splits.episodes.get(split, []))

    def episode(self, index: int) -> Episode:
        for ep in self.episodes:
            if ep.episode_index == index:
                return ep
        raise KeyError(index)

    def computed_id(self) -> str:
        return release_id_for(self.model_dump(mode="json", by_alias=True))


def release_id_for(content: dict[str, Any]) -> str:
    """The id of a manifest's JSON form (its ``release_id`` key, if present, is left out)."""
    return short_id(RELEASE_PREFIX, digest_without(content, "release_id"))
