"""What a rung is, to the training loop and to the gates.

A *stage* (one registry entry) knows three things: its config (defaults plus the rules that make
it that rung), how to build a trainable policy from a release's feature layout and the frozen
processor's statistics, and how to load a saved one for inference. The loop owns everything
else: data, sampling, optimisation, validation, resume and the checkpoint manifest.

Every policy normalises with lerobot's processor pipelines fed the processor's train-only
statistics, so all rungs see identical inputs. Observations cross this boundary as dicts keyed
by the *release's* feature names in raw units; the `FeatureLayout` maps them onto the names the
networks use.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from pydantic import BaseModel

from ilgate.errors import ConfigError
from ilgate.release.frames import EpisodeArrays

# lerobot's batch keys: the names the networks and lerobot's processors use.
OBS_STATE = "observation.state"
OBS_ENV_STATE = "observation.environment_state"
IMAGE_PREFIX = "observation.images."
ACTION = "action"
ACTION_IS_PAD = "action_is_pad"

Stats = dict[str, dict[str, np.ndarray]]  # lerobot name -> stat name -> (D,)
# float32 in a checkpoint's processor files against a manifest's float64: agreement to this
# relative tolerance is the same statistics; anything more is another split's (or a stale) set.
STATS_RTOL = 1e-5


@dataclass(frozen=True)
class FeatureLayout:
    """Which release column feeds which network input, and how wide each is."""

    state_key: str
    env_state_key: str | None
    action_key: str
    observation_keys: tuple[str, ...]  # ordered, as the processor lists them
    dims: dict[str, int]  # release feature name -> width
    normalization: dict[str, str]  # release feature name -> "mean_std" | "min_max" | "identity"
    fps: int  # controller rate of the release's task card
    # Cameras among the observation keys (observation.images.<name>), fed to lerobot under their own
    # names as (C, H, W) images in [0, 1]; their stored frame shape (H, W, C).
    image_keys: tuple[str, ...] = ()
    image_shapes: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    # Every train episode -> its group values (operator, calibration epoch, ...), for a rung that
    # learns from labels on a fraction of them (`intent`); empty where a layout is rebuilt from a
    # checkpoint manifest (a loaded policy's config already records what it was given).
    train_groups: dict[int, dict[str, str]] = field(default_factory=dict)
    # The task card's phases when the release has a per-frame `phase` column (empty: none, or a
    # layout rebuilt from a checkpoint manifest), for a part that learns progress from them (`value`).
    phases: tuple[str, ...] = ()

    def lerobot_name(self, key: str) -> str:
        """The lerobot batch key a release column is fed as."""
        if key in self.image_keys:
            if not key.startswith(IMAGE_PREFIX):
                raise ConfigError(f"camera feature {key!r} must be named {IMAGE_PREFIX}<camera> for lerobot")
            return key
        if key == self.state_key:
            return OBS_STATE
        if self.env_state_key is not None and key == self.env_state_key:
            return OBS_ENV_STATE
        if key == self.action_key:
            return ACTION
        raise ConfigError(f"feature {key!r} is neither the state, the environment state nor the action "
                          f"({self.state_key!r}, {self.env_state_key!r}, {self.action_key!r})")

    @property
    def feature_map(self) -> dict[str, str]:
        """release feature name -> lerobot name, for every column a policy reads."""
        keys = [*self.observation_keys, self.action_key]
        return {k: self.lerobot_name(k) for k in keys}

    @property
    def action_dim(self) -> int:
        return self.dims[self.action_key]


def layout_for(release, proc) -> FeatureLayout:
    """The feature layout a processor defines over its release."""
    schema = release.schema_
    keys = [*proc.observation_keys, proc.action_key]
    missing = [k for k in keys if k not in schema]
    if missing:
        raise ConfigError(
            f"processor {proc.processor_id} names {missing}, which release {release.release_id} lacks"
        )
    cameras = tuple(proc.image_keys)
    return FeatureLayout(
        state_key=proc.state_key, env_state_key=proc.env_state_key, action_key=proc.action_key,
        observation_keys=tuple(proc.observation_keys),
        dims={k: int(np.prod(schema[k].shape)) for k in keys},
        normalization={k: str(getattr(v, "value", v)) for k, v in dict(proc.normalization).items()},
        fps=int(release.task_card.fps),
        image_keys=cameras,
        image_shapes={k: tuple(int(x) for x in schema[k].shape) for k in cameras},  # type: ignore[misc]
        train_groups={int(e.episode_index): dict(e.groups) for e in release.episodes if e.split == "train"},
        phases=tuple(release.task_card.phases) if "phase" in schema else (),
    )


class BatchSource(Protocol):
    """Normalised training samples of one split, gathered by frame index."""

    def __len__(self) -> int: ...

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]: ...


@dataclass(frozen=True)
class Timing:
    """The seed's timing contract (004 §3, §6), recorded in every checkpoint manifest."""

    n_obs_steps: int  # H_o
    chunk_size: int  # K
    n_action_steps: int  # H_e: executed before a new chunk is requested
    aggregation: str  # "none" | "temporal_ensemble"
    # λ of w(Δ) = exp(-λΔ), Δ in steps (lerobot's name); None without aggregation. The
    # checkpoint manifest keeps its key `aggregation_weight`.
    temporal_ensemble_coeff: float | None


class TrainablePolicy(ABC):
    """A policy under training. The loop calls these and nothing else."""

    module: torch.nn.Module

    @abstractmethod
    def batches(self, data: EpisodeArrays) -> BatchSource:
        """Normalise ``data`` once and return its samples (called once per split)."""

    @abstractmethod
    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Total loss and its named components (floats) for one batch."""

    @abstractmethod
    def save(self, folder: Path) -> None:
        """Write the weights, config and processors (safetensors + JSON only)."""

    @abstractmethod
    def inference(self) -> InferencePolicy:
        """The in-memory policy behind the inference interface (what a reload must reproduce)."""


class InstructionKind(StrEnum):
    LABEL = "label"  # a label of the group the rung learned from (e.g. an operator style)
    REFERENCE = "reference"  # a reference demonstration: one episode of the checkpoint's release
    INITIAL_STATE = "initial_state"  # no instruction: the intention inferred from the episode's first state


@dataclass(frozen=True)
class Instruction:
    """What a conditioned rung is asked to do at deployment, resolved from the gate file."""

    kind: InstructionKind
    label: str | None = None
    # The reference episode's observation columns in raw units, keyed by release feature name.
    reference: dict[str, np.ndarray] | None = None
    source: str = ""  # in words, for the report ("label operator=direct", "reference episode 12 of rel-…")


class InferencePolicy(ABC):
    """A loaded policy acting on raw-unit observation dicts keyed by release feature names."""

    # Whether it acts on an instruction (seed 001's intention-conditioned rungs); one that is
    # cannot act until :meth:`instructed` gave it one.
    conditioned: bool = False
    instruction: Instruction | None = None  # what it was told (instructed's copy holds it)

    def labels(self) -> tuple[str, ...]:
        """The instruction labels it learned (empty: none, or not conditioned)."""
        return ()

    def label_group(self) -> str | None:
        """The episode group its labels are values of (None: not conditioned)."""
        return None

    def instructed(self, instruction: Instruction) -> InferencePolicy:
        """A copy that acts on ``instruction`` (ConfigError: this policy takes none)."""
        raise ConfigError("this checkpoint's rung takes no instruction; remove [instruction] from the gate "
                          "file or gate a conditioned rung (intent)")

    # Whether :meth:`sample_chunks` draws from the policy's own distribution (seed 002's steering
    # takes its candidates from it); False: the policy gives one chunk per observation.
    can_sample: bool = False

    def sample_chunks(self, history: list[dict[str, np.ndarray]], n: int, seed: int) -> np.ndarray:
        """(n, K, A) raw chunks drawn from the policy's own distribution with ``seed``."""
        raise ConfigError("this checkpoint's rung has no sampler: it gives one chunk per observation")

    def episode_log(self) -> dict[str, Any] | None:
        """What the policy itself recorded over the episode since :meth:`reset` (a steered policy's
        choices); None: nothing."""
        return None

    @abstractmethod
    def reset(self) -> None:
        """Clear the action queue / aggregation / history at an episode start."""

    @abstractmethod
    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        """(K, A) raw actions for the newest observation in ``history`` (oldest first)."""

    @abstractmethod
    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(A,) the next action to execute, using the policy's own queue or aggregation."""

    def normalization(self) -> dict[str, dict[str, np.ndarray]] | None:
        """The statistics this policy's own processors normalise with, by release feature name
        (``{"observation.state": {"mean": ..., "std": ...}, ...}``); None when it cannot say."""
        return None


def pipeline_stats(pipelines, layout: FeatureLayout) -> dict[str, dict[str, np.ndarray]]:
    """Every normaliser step's statistics in lerobot processor ``pipelines``, keyed by the release
    feature each lerobot key is fed from (what a deployed checkpoint really divides by)."""
    names = {layout.lerobot_name(k): k for k in (layout.state_key, layout.env_state_key, layout.action_key)
             if k is not None}
    out: dict[str, dict[str, np.ndarray]] = {}
    for pipe in pipelines:
        for step in getattr(pipe, "steps", ()):
            for key, stats in (getattr(step, "stats", None) or {}).items():
                if key in names and isinstance(stats, dict):
                    out.setdefault(
                        names[key],
                        {
                            k: np.asarray(v, dtype=np.float64).reshape(-1)
                            for k, v in stats.items()
                            if k in ("mean", "std", "min", "max")
                        },
                    )
    return out


class Stage(ABC):
    """One rung of the ladder: a registry entry."""

    name: str
    family: str  # "lerobot.act" | "lerobot.diffusion" | "ilgate.window"
    # Training fields this family changes from TrainConfig's defaults (never steps or batch
    # size: every rung gets the same budget).
    train_defaults: dict[str, Any] = {}
    # Whether its config has a label_fraction: it learns from labels on a fraction of the train
    # episodes (`ilgate train --label-fraction`).
    learns_from_labels: bool = False
    # Release columns it reads besides the layout's, when the release has them (`value`: phase).
    extra_columns: tuple[str, ...] = ()

    @abstractmethod
    def config(self, overrides: dict[str, Any], layout: FeatureLayout) -> BaseModel:
        """The full policy config: stage defaults, then ``overrides``, then the stage's rules."""

    @abstractmethod
    def timing(self, cfg: BaseModel) -> Timing: ...

    def limitations(self, cfg: BaseModel) -> list[str]:
        """What a checkpoint of this rung cannot do or claim, in words (its manifest lists them)."""
        return []

    @abstractmethod
    def build(self, cfg: BaseModel, layout: FeatureLayout, stats: Stats, device: str) -> TrainablePolicy:
        """A freshly initialised policy (the caller seeds torch first)."""

    @abstractmethod
    def load(self, folder: Path, layout: FeatureLayout) -> InferencePolicy:
        """The policy saved in ``folder`` by :meth:`TrainablePolicy.save`."""


def require_fields(cfg_cls: type[BaseModel], overrides: dict[str, Any], stage: str) -> None:
    """Refuse override keys the stage's config does not have, naming them."""
    unknown = sorted(set(overrides) - set(cfg_cls.model_fields))
    if unknown:
        raise ConfigError(f"stage {stage!r} has no policy field(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(cfg_cls.model_fields))}")


def vector_config(stage: str, config_cls: type[BaseModel], overrides: dict[str, Any], layout: FeatureLayout,
                  derived: tuple[str, ...]) -> Any:
    """The config of a network on the processor's observation vector (the window rungs, `intent`,
    the steering parts): ``obs_dim`` and ``action_dim`` from the layout and the other ``derived``
    fields never from ``overrides``; anything wrong is one ConfigError naming the stage."""
    refuse_cameras(stage, layout)
    given = sorted(set(overrides) & set(derived))
    if given:
        raise ConfigError(f"stage {stage!r}: {', '.join(given)} come from the release, not the config")
    require_fields(config_cls, overrides, stage)
    obs_dim = sum(layout.dims[k] for k in layout.observation_keys)
    try:
        return config_cls(obs_dim=obs_dim, action_dim=layout.action_dim, **overrides)
    except ValueError as exc:
        raise ConfigError(f"stage {stage!r}: {exc}") from exc


def refuse_cameras(stage: str, layout: FeatureLayout) -> None:
    """A rung that has no image encoder refuses a processor with cameras instead of ignoring them."""
    if layout.image_keys:
        raise ConfigError(f"stage {stage!r} takes no camera inputs; the processor lists "
                          f"{', '.join(layout.image_keys)} (camera rungs: bc, chunked, act)")


def as_image(obs: dict[str, Any], key: str, shape: tuple[int, ...]) -> np.ndarray:
    """One camera frame as (H, W, 3) uint8, with a message naming a missing or bad key."""
    if key not in obs:
        raise ConfigError(f"observation lacks camera {key!r}; it has {sorted(obs)}")
    value = np.asarray(obs[key])
    if value.dtype != np.uint8 or value.shape != tuple(shape):
        raise ConfigError(f"camera {key!r} must be a uint8 frame of shape {tuple(shape)}, got {value.dtype} "
                          f"{value.shape}")
    return value


def as_numpy(obs: dict[str, Any], key: str, width: int) -> np.ndarray:
    """One observation vector as float32 (D,), with a message naming a missing or bad key."""
    if key not in obs:
        raise ConfigError(f"observation lacks {key!r}; it has {sorted(obs)}")
    value = np.asarray(obs[key], dtype=np.float32).reshape(-1)
    if value.shape != (width,):
        raise ConfigError(f"observation {key!r} must have shape ({width},), got {value.shape}")
    return value
