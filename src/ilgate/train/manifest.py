"""The checkpoint manifest: what a checkpoint *is*. Gates and reports cite it by id.

The id is a digest of everything reproducible — the weights (through the per-file sha256 of the
checkpoint folder), the configs, the seed, the curves, the code and the dependency set — and of
nothing that varies from run to run: wall time and other measurements sit in `measurements`,
outside the hash. Same release, processor, config and seed on the same machine kind → same id.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ilgate.hashing import digest, short_id
from ilgate.policies.base import FeatureLayout
from ilgate.release.manifest import FileEntry

FORMAT = "ilgate.checkpoint/1"
# Fields left out of the digest: the id itself, the digest, and the run-to-run measurements.
UNHASHED = frozenset({"checkpoint_id", "content_digest", "measurements"})


class Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Features(Frozen):
    """The release columns the policy reads and how they are normalised (the FeatureLayout)."""

    state_key: str
    env_state_key: str | None
    action_key: str
    observation_keys: list[str] = Field(description="ordered; the window rungs concatenate them in this order")
    dims: dict[str, int] = Field(description="release feature -> width")
    normalization: dict[str, str] = Field(description="release feature -> mean_std | min_max | identity")
    feature_map: dict[str, str] = Field(description="release feature -> name inside the policy")

    @classmethod
    def of(cls, layout: FeatureLayout) -> Features:
        return cls(state_key=layout.state_key, env_state_key=layout.env_state_key, action_key=layout.action_key,
                   observation_keys=list(layout.observation_keys), dims=dict(layout.dims),
                   normalization=dict(layout.normalization), feature_map=layout.feature_map)

    def layout(self, fps: int) -> FeatureLayout:
        return FeatureLayout(state_key=self.state_key, env_state_key=self.env_state_key, action_key=self.action_key,
                             observation_keys=tuple(self.observation_keys), dims=dict(self.dims),
                             normalization=dict(self.normalization), fps=fps)


class Curve(Frozen):
    step: list[int] = Field(description="optimizer step after which each value was taken (1-based)")
    values: dict[str, list[float]] = Field(description="loss component -> one value per step")


class Curves(Frozen):
    train: Curve = Field(description="every step: total loss and each component (ACT: l1_loss, kld_loss)")
    val: Curve = Field(description="every val_every steps on the val split, eval mode")


class Measurements(Frozen):
    """Run-to-run facts, outside the hash."""

    wall_time_s: float = Field(description="training wall time, summed over resumed sessions")
    steps_per_s: float = Field(description="optimizer steps per second of the last session")
    resumed_from_step: int | None = Field(description="step the last session resumed from; None = fresh")
    torch_threads: int
    peak_rss_mb: float
    machine: str = Field(description="platform and processor")


class CheckpointManifest(Frozen):
    checkpoint_id: str = Field(description="ckpt-<16 hex> of content_digest")
    format: Literal["ilgate.checkpoint/1"] = FORMAT
    content_digest: str = Field(description="sha256 of the canonical JSON of every hashed field")
    release_id: str
    processor_id: str
    stage: str = Field(description="registry name of the rung")
    family: str = Field(description="lerobot.act | ilgate.window")
    policy_config: dict[str, Any] = Field(description="the stage's full policy config, defaults filled in")
    train_config: dict[str, Any] = Field(description="the full TrainConfig")
    seed: int
    steps: int
    n_obs_steps: int = Field(description="H_o: observations the policy conditions on")
    chunk_size: int = Field(description="K: actions predicted per request")
    n_action_steps: int = Field(description="H_e: actions executed before the next request")
    controller_rate_hz: float = Field(description="f_c: the task card's control rate")
    request_rate_hz: float = Field(description="chunk requests per second in closed loop: f_c / H_e")
    aggregation: str = Field(description="none | temporal_ensemble")
    aggregation_weight: float | None = Field(description="λ of exp(-λΔ); None without aggregation")
    features: Features
    code_commit: str = Field(description="git rev-parse HEAD of ilgate's source, or 'unknown'")
    code_dirty: bool = Field(description="tracked files differed from the commit")
    code_digest: str = Field(description="digest of ilgate's source files as run")
    dependencies_digest: str = Field(description="digest of every installed distribution name + version")
    key_versions: dict[str, str] = Field(description="python, torch, lerobot, numpy, ... versions")
    curves: Curves
    files: list[FileEntry] = Field(description="every file of the checkpoint folder with its sha256")
    evaluator_version: str
    device: str = Field(description="device the policy was trained on")
    limitations: list[str] = Field(description="known limitations of this checkpoint, in words")
    measurements: Measurements

    def hashed_content(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude=set(UNHASHED))


def seal(fields: dict[str, Any]) -> CheckpointManifest:
    """The manifest for ``fields`` (everything but the id and digest), with its id computed."""
    draft = CheckpointManifest(checkpoint_id="ckpt-pending", content_digest="", **fields)
    content = digest(draft.hashed_content())
    return draft.model_copy(update={"checkpoint_id": short_id("ckpt", content), "content_digest": content})
