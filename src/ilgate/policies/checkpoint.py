"""Checkpoints: the manifest that says what one *is*, writing its folder, loading it back.

A checkpoint is cited by id in gates and reports. The id is a digest of what determines the
weights — the data and processor (their ids), the configs, the seed, ilgate's source digest and
the dependency (lock) digest — and of the weights themselves (the per-file sha256 of the
checkpoint folder) and the curves; never of what varies from run to run or says nothing about
the weights. Wall time and other measurements sit in `measurements`, and the git commit and
dirty flag are recorded as provenance: all three outside the hash (format /2), so an edit of the
README, committed or not, leaves every id as it was. Same release, processor, config and seed on
the same machine kind → same id. Format /1 manifests (which hashed the commit) still verify.

Layout: ``ws.checkpoint_dir(id)/`` holds the policy as its family saves it (for the ACT and
diffusion rungs lerobot's `save_pretrained`: config.json, model.safetensors, policy_pre/postprocessor
JSON and one safetensors file per stateful step); ``manifests/checkpoints/<id>.json`` is the manifest.
Loading checks the manifest's own digest and every file's sha256 before any byte is parsed,
and never unpickles.

It lives in `policies` (not `train`) so that gates, reports and the ladder read checkpoints
without importing the training package; `train` writes them with :func:`write_checkpoint`.
"""

from __future__ import annotations

import errno
import os
import shutil
import uuid
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import (
    Field,
    model_validator,
)

from ilgate.errors import ConfigError, IntegrityError, NotFoundError
from ilgate.fsio import atomic_write_json, fsync_dir, fsync_tree, loads_json, make_dirs
from ilgate.hashing import digest_without, file_sha256, short_id
from ilgate.policies import PARTS, REGISTRY, STEERED
from ilgate.policies.base import FeatureLayout, InferencePolicy, Instruction, TrainablePolicy
from ilgate.policies.lerobot_folder import load_lerobot_folder
from ilgate.policies.steered import SteeredPolicy, SteeringConfig
from ilgate.release.manifest import FileEntry
from ilgate.verdicts import Frozen, Grown
from ilgate.workspace import Workspace

FORMAT = "ilgate.checkpoint/3"
# Checkpoints trained elsewhere (`ilgate adopt`): their origin is hashed; what ilgate's own run
# would pin (its source, lock and package versions) says nothing about weights it did not train,
# so the adopting environment is recorded outside the hash, like the folder it was adopted from.
ADOPTED_FORMAT = "ilgate.checkpoint/4"
# Fields left out of the digest, per format: the id itself, the digest, the run-to-run
# measurements and (from /2) the git provenance, which names the whole tree's state: a README
# edit changes it, while code_digest already pins every source file that runs. /3 hashes the
# world size (data-parallel replicas change the weights); /1 and /2 predate it (always 1).
UNHASHED = {
    "ilgate.checkpoint/1": frozenset({"checkpoint_id", "content_digest", "measurements", "world_size"}),
    "ilgate.checkpoint/2": frozenset({"checkpoint_id", "content_digest", "measurements", "code_commit",
                                      "code_dirty", "world_size"}),
    "ilgate.checkpoint/3": frozenset({"checkpoint_id", "content_digest", "measurements", "code_commit",
                                      "code_dirty"}),
    ADOPTED_FORMAT: frozenset({"checkpoint_id", "content_digest", "measurements", "code_commit", "code_dirty",
                               "code_digest", "dependencies_digest", "key_versions", "evaluator_version",
                               "adopted_from"}),
}
# Fields /1-/3 predate: never hashed there, and required to be empty (a downgraded /4 manifest
# would otherwise carry an origin its digest does not cover).
_ADOPTION_FIELDS = frozenset({"origin", "adopted_from"})
for _fmt in ("ilgate.checkpoint/1", "ilgate.checkpoint/2", "ilgate.checkpoint/3"):
    UNHASHED[_fmt] = UNHASHED[_fmt] | _ADOPTION_FIELDS


class Features(Grown):
    """The release columns the policy reads and how they are normalised (the FeatureLayout)."""

    UNWRITTEN_AT_DEFAULT = ("image_shapes",)  # checkpoints made before cameras keep their ids

    state_key: str
    env_state_key: str | None
    action_key: str
    observation_keys: list[str] = Field(
        description="ordered; the window rungs concatenate them in this order"
    )
    dims: dict[str, int] = Field(description="release feature -> width")
    normalization: dict[str, str] = Field(description="release feature -> mean_std | min_max | identity")
    feature_map: dict[str, str] = Field(description="release feature -> name inside the policy")
    image_shapes: dict[str, list[int]] = Field(
        default_factory=dict, description="camera feature -> its frame shape (H, W, C); none: no camera")


    @classmethod
    def of(cls, layout: FeatureLayout) -> Features:
        return cls(
            state_key=layout.state_key,
            env_state_key=layout.env_state_key,
            action_key=layout.action_key,
            observation_keys=list(layout.observation_keys),
            dims=dict(layout.dims),
            normalization=dict(layout.normalization),
            feature_map=layout.feature_map,
            image_shapes={k: list(v) for k, v in layout.image_shapes.items()},
        )

    def layout(self, fps: int) -> FeatureLayout:
        cameras = tuple(k for k in self.observation_keys if k in self.image_shapes)
        return FeatureLayout(
            state_key=self.state_key,
            env_state_key=self.env_state_key,
            action_key=self.action_key,
            observation_keys=tuple(self.observation_keys),
            dims=dict(self.dims),
            normalization=dict(self.normalization),
            fps=fps,
            image_keys=cameras,
            image_shapes={k: (int(h), int(w), int(c)) for k in cameras for h, w, c in [self.image_shapes[k]]},
        )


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
    device_name: str | None = Field(None, description="the GPU model when trained on cuda (replica 0's)")


class FeatureNormalisation(Frozen):
    """How an adopted checkpoint normalises one feature, and whose statistics those are."""

    feature: str = Field(description="release feature (lerobot key)")
    mode: str = Field(description="lerobot's mode: MEAN_STD | MIN_MAX | QUANTILES | QUANTILE10 | IDENTITY")
    statistics: Literal["train_split", "all_episodes", "other", "none"] = Field(
        description="train_split: the processor's; all_episodes: the release's meta/stats.json (test "
                    "split included); other: neither; none: the feature is not normalised")
    max_difference: float | None = Field(
        description="largest |checkpoint - train split| over the statistics the mode uses, relative to the "
                    "feature's scale; None when not normalised")


class EpisodesSeen(Frozen):
    """Which of the release's episodes the outside training read, as far as its folder says."""

    known: bool = Field(description="False: the folder does not say (the dataset root is elsewhere)")
    how: str = Field(description="where the answer comes from, in words")
    episodes: list[int] | None = Field(description="release episode indices; None when unknown")
    by_split: dict[str, int] | None = Field(description="split -> how many of them; None when unknown")


class Origin(Frozen):
    """Where an adopted checkpoint came from: its train_config.json and what adopt found."""

    trainer: Literal["lerobot-train"] = "lerobot-train"
    policy_type: str = Field(description="config.json's type (act, diffusion)")
    lerobot_version: str | None = Field(description="as the folder records it; None: lerobot-train does not")
    loaded_with_lerobot: str = Field(description="the lerobot version that loaded it at adoption")
    train_config: bool = Field(description="the folder had a train_config.json")
    dataset_repo_id: str | None
    dataset_root: str | None
    dataset_episodes: list[int] | None = Field(description="train_config's episode list (None: all)")
    steps: int | None
    seed: int | None
    batch_size: int | None
    normalisation: list[FeatureNormalisation]
    episodes_seen: EpisodesSeen


class CheckpointManifest(Frozen):
    checkpoint_id: str = Field(description="ckpt-<16 hex> of content_digest")
    format: Literal["ilgate.checkpoint/1", "ilgate.checkpoint/2", "ilgate.checkpoint/3",
                    "ilgate.checkpoint/4"] = Field(
        FORMAT, description="/4: adopted (trained elsewhere); /3: world size hashed; /2: git provenance "
                            "outside the hash; /1 (older) hashed it"
    )
    content_digest: str = Field(description="sha256 of the canonical JSON of every hashed field")
    release_id: str
    processor_id: str
    stage: str = Field(description="registry name of the rung")
    family: str = Field(description="lerobot.act | lerobot.diffusion | ilgate.window")
    policy_config: dict[str, Any] = Field(description="the stage's full policy config, defaults filled in")
    train_config: dict[str, Any] = Field(description="the full TrainConfig")
    seed: int
    steps: int
    # The timing fields are validated on load: a manifest is input, and the gates derive the
    # timing contract from these (K >= H_e >= 1, positive finite rates).
    n_obs_steps: int = Field(ge=1, description="H_o: observations the policy conditions on")
    chunk_size: int = Field(ge=1, description="K: actions predicted per request")
    n_action_steps: int = Field(ge=1, description="H_e: actions executed before the next request")
    controller_rate_hz: float = Field(gt=0, allow_inf_nan=False,
                                      description="f_c: the task card's control rate")
    request_rate_hz: float = Field(gt=0, allow_inf_nan=False,
                                   description="chunk requests per second in closed loop: f_c / H_e")
    aggregation: str = Field(description="none | temporal_ensemble")
    aggregation_weight: float | None = Field(ge=0, allow_inf_nan=False,
                                             description="λ of exp(-λΔ); None without aggregation")
    features: Features
    code_commit: str = Field(
        description="provenance, not hashed: git rev-parse HEAD of the first run, or 'unknown'"
    )
    code_dirty: bool = Field(description="provenance, not hashed: tracked files differed from the commit")
    code_digest: str = Field(description="digest of ilgate's source files as run")
    dependencies_digest: str = Field(description="the lock digest: the hash-locked requirements installed")
    key_versions: dict[str, str] = Field(description="python, torch, lerobot, numpy, ... versions")
    curves: Curves
    files: list[FileEntry] = Field(description="every file of the checkpoint folder with its sha256")
    evaluator_version: str
    device: str = Field(description="device the policy was trained on: cpu or cuda, as resolved and run")
    world_size: int = Field(1, ge=1, description="data-parallel replicas that trained it (accelerate launch)")
    limitations: list[str] = Field(description="known limitations of this checkpoint, in words")
    measurements: Measurements | None = Field(description="None when adopted (trained elsewhere)")
    origin: Origin | None = Field(None, description="adopted checkpoints (/4) only: where it was trained")
    adopted_from: str | None = Field(None, description="provenance, not hashed: the folder adopt copied")

    @model_validator(mode="after")
    def _chunk_holds_the_executed_steps(self) -> CheckpointManifest:
        if self.chunk_size < self.n_action_steps:
            raise ValueError(f"chunk_size (K) must be >= n_action_steps (H_e), got {self.chunk_size} "
                             f"and {self.n_action_steps}")
        adopted = self.format == ADOPTED_FORMAT
        if adopted != (self.origin is not None) or (self.measurements is None) != adopted:
            raise ValueError(f"format {self.format} must have an origin and no measurements exactly when "
                             f"it is {ADOPTED_FORMAT} (an adopted checkpoint)")
        return self

    @property
    def adopted(self) -> bool:
        """Trained outside ilgate (`ilgate adopt`)."""
        return self.origin is not None

    def computed_digest(self) -> str:
        """The digest of every hashed field (what ``content_digest`` must equal)."""
        return digest_without(self.model_dump(mode="json"), *UNHASHED[self.format])


def seal(fields: dict[str, Any]) -> CheckpointManifest:
    """The manifest for ``fields`` (everything but the id and digest), with its id computed."""
    draft = CheckpointManifest(checkpoint_id="ckpt-pending", content_digest="", **fields)
    content = draft.computed_digest()
    return draft.model_copy(update={"checkpoint_id": short_id("ckpt", content), "content_digest": content})


# ---- the checkpoint folder ------------------------------------------------------------------
def folder_files(folder: Path) -> list[FileEntry]:
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return [FileEntry(path=p.relative_to(folder).as_posix(), sha256=file_sha256(p), size=p.stat().st_size)
            for p in files]


def verify_folder(folder: Path, files: list[FileEntry], checkpoint_id: str) -> None:
    """IntegrityError naming the first file that is missing, altered or not in the manifest."""
    if not folder.is_dir():
        raise IntegrityError(f"checkpoint {checkpoint_id}: folder {folder} is missing")
    # The folder itself must be where the store keeps it: a link (to a copy outside the store,
    # which someone may change after this check) is refused like a link inside it. The store's
    # own folders may be links (a store moved to another disk): the folder is compared with its
    # parent as the system resolves it.
    if folder.is_symlink() or os.path.realpath(folder) != os.path.join(os.path.realpath(folder.parent),
                                                                       folder.name):
        raise IntegrityError(f"checkpoint {checkpoint_id}: folder {folder} is a symbolic link to "
                             f"{os.path.realpath(folder)}, outside the store")
    links = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_symlink())
    if links:  # ilgate writes none; a link could make a loader read a file from anywhere
        raise IntegrityError(f"checkpoint {checkpoint_id}: {links[0]} is a symbolic link")
    listed = {f.path for f in files}
    extra = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                   if p.is_file() and p.relative_to(folder).as_posix() not in listed)
    if extra:
        raise IntegrityError(f"checkpoint {checkpoint_id}: file {extra[0]} is not in its manifest")
    for entry in files:
        path = folder / entry.path
        if not path.is_file():
            raise IntegrityError(f"checkpoint {checkpoint_id}: file {entry.path} is missing")
        if path.stat().st_size != entry.size or file_sha256(path) != entry.sha256:
            raise IntegrityError(f"checkpoint {checkpoint_id}: file {entry.path} does not match its sha256 "
                                 "in the manifest (altered or corrupt)")


def write_checkpoint(ws: Workspace, policy: TrainablePolicy, fields: dict[str, Any]) -> CheckpointManifest:
    """Save ``policy``, hash its files into the manifest, and move both into place atomically."""
    staging = ws.scratch() / f"ckpt-staging-{uuid.uuid4().hex}"
    try:
        policy.save(staging)
        return publish_checkpoint(ws, staging, fields)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def publish_checkpoint(ws: Workspace, staging: Path, fields: dict[str, Any]) -> CheckpointManifest:
    """The folder ``staging`` (in ``ws.scratch()``) hashed into its manifest, both moved into place.

    Durable in order (the folder's files and names synced, then its rename, then the manifest),
    and race-free: two identical runs finishing together publish one folder, and the loser
    verifies the winner's (same id, same bytes).
    """
    manifest = seal({**fields, "files": folder_files(staging)})
    dest = ws.checkpoint_dir(manifest.checkpoint_id)
    if not _publish(staging, dest):
        # Same id = same content: an earlier (or a racing) identical run put it there.
        verify_folder(dest, manifest.files, manifest.checkpoint_id)
    path = ws.manifest_path("checkpoints", manifest.checkpoint_id)
    if not path.exists():  # the first run's measurements stay; a repeat adds no information to the id
        atomic_write_json(path, manifest.model_dump(mode="json"))
    return read_manifest(ws, manifest.checkpoint_id)


def _publish(staging: Path, dest: Path) -> bool:
    """Rename ``staging`` to ``dest``; False when a folder is already there (rename(2) onto a
    non-empty folder fails rather than replacing it)."""
    if dest.exists():
        return False
    fsync_tree(staging)
    make_dirs(dest.parent)
    try:
        os.replace(staging, dest)
    except OSError as exc:
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
            return False
        raise
    fsync_dir(dest.parent)
    return True


def read_manifest(ws: Workspace, checkpoint_id: str) -> CheckpointManifest:
    """The manifest for an id (or unambiguous prefix), its own digest verified."""
    path, manifest = ws.read_manifest("checkpoints", checkpoint_id, CheckpointManifest, "checkpoint_id")
    content = manifest.computed_digest()
    if content != manifest.content_digest or short_id("ckpt", content) != manifest.checkpoint_id:
        raise IntegrityError(f"checkpoint manifest {path.name} was altered: its content no longer hashes "
                             f"to {manifest.checkpoint_id}")
    return manifest


class LoadedPolicy:
    """A verified checkpoint, ready to act. Observations: raw units, keyed by release feature names."""

    def __init__(self, manifest: CheckpointManifest, folder: Path, policy: InferencePolicy):
        self.manifest, self.folder, self.policy = manifest, folder, policy

    def reset(self) -> None:
        """Clear queues / aggregation / history at an episode start."""
        self.policy.reset()

    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        """(K, A) raw actions from the observations so far (oldest first)."""
        return self.policy.predict_chunk(history)

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(A,) the next action, from the checkpoint's own queue or temporal aggregation."""
        return self.policy.select_action(obs)

    def normalization(self) -> dict[str, dict[str, np.ndarray]] | None:
        """The statistics the checkpoint's own processors normalise with (None: not known)."""
        return self.policy.normalization()

    @property
    def conditioned(self) -> bool:
        """Whether it acts on an instruction (an intent rung), which the gate file must name."""
        return self.policy.conditioned

    def labels(self) -> tuple[str, ...]:
        return self.policy.labels()

    def episode_log(self) -> dict[str, Any] | None:
        """What the policy recorded over the episode (a steered policy's choices; None: nothing)."""
        return self.policy.episode_log()

    def label_group(self) -> str | None:
        return self.policy.label_group()

    def instruction_source(self) -> str | None:
        """The instruction it acts on, in words (None: none given)."""
        ins = self.policy.instruction
        return None if ins is None else ins.source

    def instructed(self, instruction: Instruction) -> LoadedPolicy:
        """The same verified checkpoint acting on ``instruction`` (ConfigError: it takes none, or
        not this one)."""
        return LoadedPolicy(self.manifest, self.folder, self.policy.instructed(instruction))

    def __repr__(self) -> str:
        m = self.manifest
        return f"LoadedPolicy({m.checkpoint_id}, stage={m.stage}, K={m.chunk_size}, H_e={m.n_action_steps})"


# One inference thread: these networks are small, a closed loop calls them once per tick,
# and two OpenMP threads on a busy 2-core machine spin against each other (measured here:
# the offline gate took 34 s with torch's default threads, 1.2 s with one).
INFERENCE_THREADS = 1


def load_checkpoint(ws: Workspace, checkpoint_id: str) -> LoadedPolicy:
    """Verify every file against the manifest, then load with safetensors (no pickle anywhere)."""
    manifest = read_manifest(ws, checkpoint_id)
    folder = ws.checkpoint_dir(manifest.checkpoint_id)
    verify_folder(folder, manifest.files, manifest.checkpoint_id)
    torch.set_num_threads(INFERENCE_THREADS)
    if manifest.stage == STEERED:
        return LoadedPolicy(manifest, folder, _steered(manifest, folder))
    return LoadedPolicy(manifest, folder, _policy(manifest, folder))


def _policy(manifest: CheckpointManifest, folder: Path) -> InferencePolicy:
    """The policy of a verified checkpoint folder (ilgate's rungs by stage; adopted ones by type)."""
    layout = manifest.features.layout(fps=int(manifest.controller_rate_hz))
    if manifest.origin is not None:  # trained elsewhere: loaded by its lerobot policy type
        what = f"checkpoint {manifest.checkpoint_id}"
        return load_lerobot_folder(folder, manifest.origin.policy_type, layout, what=what)
    if manifest.stage in PARTS:
        raise ConfigError(f"checkpoint {manifest.checkpoint_id} is a {manifest.stage} (a steering part, "
                          "not a policy): combine it with a policy with `ilgate steer` and gate the result")
    if manifest.stage not in REGISTRY:
        raise NotFoundError(f"checkpoint {manifest.checkpoint_id} is a {manifest.stage!r} policy, "
                            f"which this ilgate does not know ({', '.join(REGISTRY)})")
    return REGISTRY[manifest.stage].load(folder, layout)


# ---- steered checkpoints (ilgate steer) -------------------------------------------------------
PARTS_FILE = "parts.json"  # the three parts' manifests, as they were when steered
PART_ROLES = {"base": None, "world_model": "world_model", "value": "value"}  # role -> required stage


def part_manifests(manifest: CheckpointManifest, folder: Path) -> dict[str, CheckpointManifest]:
    """The base's, the world model's and the value model's manifests inside a steered checkpoint
    (whose files were verified), each checked against its own digest, against the steered
    manifest's references and against the files of its copy."""
    what = f"steered checkpoint {manifest.checkpoint_id}"
    try:
        cfg = SteeringConfig.model_validate(manifest.policy_config)
        raw = loads_json((folder / PARTS_FILE).read_bytes())
        parts = {role: CheckpointManifest.model_validate(raw[role]) for role in PART_ROLES}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise IntegrityError(f"{what}: its steering config or {PARTS_FILE} is unreadable: "
                             f"{' '.join(str(exc).split())[:200]}") from None
    by_path = {f.path: f for f in manifest.files}
    for role, part in parts.items():
        ref = getattr(cfg, role)
        intact = part.computed_digest() == part.content_digest and short_id("ckpt", part.content_digest) == \
            part.checkpoint_id
        if not intact or (part.checkpoint_id, part.content_digest) != (ref.checkpoint_id, ref.content_digest):
            raise IntegrityError(f"{what}: its {role} manifest does not hash to the {role} it names "
                                 f"({ref.checkpoint_id})")
        if PART_ROLES[role] is not None and part.stage != PART_ROLES[role]:
            raise IntegrityError(f"{what}: its {role} is a {part.stage} checkpoint")
        if part.processor_id != manifest.processor_id or part.release_id != manifest.release_id:
            raise IntegrityError(f"{what}: its {role} was trained on {part.release_id}/{part.processor_id}, "
                                 f"not {manifest.release_id}/{manifest.processor_id}")
        copied = {f.path.removeprefix(f"{role}/"): f for p, f in by_path.items() if p.startswith(f"{role}/")}
        listed = {f.path: (f.sha256, f.size) for f in part.files}
        if listed != {k: (f.sha256, f.size) for k, f in copied.items()}:
            raise IntegrityError(f"{what}: its {role}/ folder is not the checkpoint {part.checkpoint_id} "
                                 "its manifest lists")
    return parts


def _steered(manifest: CheckpointManifest, folder: Path) -> InferencePolicy:
    parts = part_manifests(manifest, folder)
    base = _policy(parts["base"], folder / "base")
    layout = parts["world_model"].features.layout(fps=int(manifest.controller_rate_hz))
    world = PARTS["world_model"].load(folder / "world_model", layout)
    value = PARTS["value"].load(folder / "value", layout)
    cfg = SteeringConfig.model_validate(manifest.policy_config)
    dim = manifest.features.dims.get(manifest.features.action_key, 0)
    named = [*cfg.motion_dims, *cfg.gripper_dims,
             *(i for p in cfg.primitive_set for i in [*p.motion, *(p.grippers or {})])]
    bad_dims = len(cfg.action_std) != dim or any(not 0 <= i < dim for i in named)
    if bad_dims or cfg.horizon > manifest.chunk_size:
        raise IntegrityError(f"steered checkpoint {manifest.checkpoint_id}: its steering config names action "
                             f"dimensions or a horizon its {dim}-dimensional actions and K = "
                             f"{manifest.chunk_size} do not have")
    return SteeredPolicy(cfg, base, world, value, manifest.chunk_size,  # type: ignore[arg-type]
                         manifest.n_action_steps)
