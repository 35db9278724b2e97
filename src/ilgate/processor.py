"""The processor manifest: how raw release features become the tensors a policy sees, frozen.

It fixes the observation keys and their order, the action key, a normalisation mode per
feature, the train-only statistics (copied from the release, with the release's digest), the
padding/mask rules, and a golden batch: fixed frames of the release with the digests of their
processed tensors. ``verify`` recomputes the golden batch; any difference fails.

This is what training hands to lerobot (``lerobot_stats``), so lerobot never reads the
all-episode ``meta/stats.json``.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import (
    Field,
    ValidationError,
    field_validator,
)

from ilgate.errors import ConfigError, IntegrityError
from ilgate.fsio import atomic_write_json, loads_json, loads_toml
from ilgate.hashing import canonical, digest_without, sha256_bytes, short_id
from ilgate.release import video
from ilgate.release.frames import read_frames
from ilgate.release.freeze import load_release, verify_release
from ilgate.release.manifest import FeatureStats
from ilgate.verdicts import Frozen, Grown
from ilgate.workspace import Workspace

KIND = "processors"
PREFIX = "proc"
NormMode = Literal["mean_std", "min_max", "identity"]
# Names lerobot's policies use for the roles (make_pre_post_processors(dataset_stats=...)).
LEROBOT_STATE, LEROBOT_ENV, LEROBOT_ACTION = "observation.state", "observation.environment_state", "action"
_LEROBOT_MODE = {"mean_std": "MEAN_STD", "min_max": "MIN_MAX", "identity": "IDENTITY"}
ACTION_IS_PAD = "action_is_pad"


class ProcessorConfig(Frozen):
    """`--config FILE` (TOML or JSON); every field has a default."""

    observation_keys: list[str] | None = Field(
        None, description="ordered observation features; default: state key, then env-state key")
    normalization: dict[str, NormMode] = Field(
        default_factory=dict, description="feature -> mode; unlisted features use mean_std")
    golden_episodes: int = Field(3, description="train episodes whose first frame enters the golden batch")
    golden_chunk_size: int = Field(4, description="K of the golden action chunk (exercises the padding rule)")
    image_stats_frames: int = Field(
        512, description="train frames sampled (uniformly, without replacement) for each camera's statistics")
    image_stats_seed: int = Field(0, description="seed of that sample")

    @field_validator("golden_episodes", "golden_chunk_size", "image_stats_frames")
    @classmethod
    def _positive(cls, v: int) -> int:
        if v < 1:
            raise ValueError(f"must be >= 1, got {v}")
        return v


class PaddingRules(Frozen):
    action_chunk: Literal["repeat_last"] = Field(
        "repeat_last", description="chunk positions past the episode end repeat its last action")
    action_mask: str = Field(
        ACTION_IS_PAD, description="bool (K,), True at padded positions; masked in the loss"
    )
    observation_history: Literal["repeat_first"] = Field(
        "repeat_first", description="history before the episode start repeats its first frame")
    observation_mask: str = Field("<key>_is_pad", description="bool (H_o,), True at padded history positions")


class GoldenFrame(Frozen):
    episode_index: int = Field(description="a train episode of the release")
    frame_index: int = Field(description="frame within it")
    digests: dict[str, str] = Field(description="tensor name -> digest of its processed float32/bool bytes")
    values: dict[str, list] = Field(description="the processed tensors, for a readable diff when one changes")


class GoldenBatch(Frozen):
    chunk_size: int = Field(description="K of the action chunk in each golden frame")
    frames: list[GoldenFrame] = Field(
        description="first frames of train episodes, then one episode's last frame"
    )


class ImageStats(Frozen):
    """Per-channel statistics of one camera over sampled train frames, pixels scaled to [0, 1]."""

    shape: list[int] = Field(description="(H, W, C) of a frame as stored")
    mean: list[float] = Field(description="per-channel mean (RGB)")
    std: list[float] = Field(description="per-channel population std, floored at IMAGE_STD_FLOOR")
    min: list[float] = Field(description="per-channel minimum")
    max: list[float] = Field(description="per-channel maximum")
    seed: int = Field(description="seed of the frame sample")
    sample: list[tuple[int, int]] = Field(description="(episode, frame) of every sampled train frame, sorted")
    backend: str = Field(description="the video decoder the frames were read with")


class ProcessorManifest(Grown):
    UNWRITTEN_AT_DEFAULT = ("image_stats",)  # processors frozen before cameras keep their ids

    processor_id: str = Field(description="proc-<16 hex> of the digest of everything below")
    format: Literal["ilgate.processor/1"] = Field("ilgate.processor/1", description="manifest layout version")
    release_id: str = Field(description="the release whose train-only statistics this uses")
    state_key: str = Field(description="proprioception feature (lerobot: observation.state)")
    env_state_key: str | None = Field(
        description="object-state feature (lerobot: observation.environment_state)"
    )
    action_key: str = Field(description="training target feature (lerobot: action)")
    observation_keys: list[str] = Field(description="observation features in the order the policy sees them")
    normalization: dict[str, NormMode] = Field(description="feature -> normalisation mode")
    stats: dict[str, FeatureStats] = Field(description="train-only statistics of each normalised feature")
    stats_digest: str = Field(description="digest of the release's train-only statistics these come from")
    range_floor: float = Field(description="min_max ranges narrower than this are widened about their centre")
    padding: PaddingRules = Field(description="what fills chunks past the episode end and history before it")
    golden: GoldenBatch = Field(description="fixed frames with the digests of their processed tensors")
    image_stats: dict[str, ImageStats] = Field(
        default_factory=dict, description="camera observation key -> its train-only statistics (none: none)")


    @property
    def features(self) -> list[str]:
        return [*self.observation_keys, self.action_key]

    @property
    def image_keys(self) -> list[str]:
        """The camera observation keys, in observation order."""
        return [k for k in self.observation_keys if k in self.image_stats]


# ---- normalisation ------------------------------------------------------------------------
def _range(st: FeatureStats, floor: float) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(st.min, np.float64), np.asarray(st.max, np.float64)
    centre, half = (lo + hi) / 2, np.maximum(hi - lo, floor) / 2
    return centre - half, centre + half


def _out_dtype(x: np.ndarray) -> np.dtype:
    return np.result_type(x.dtype, np.float32)


def normalize(proc: ProcessorManifest, feature: str, array: np.ndarray) -> np.ndarray:
    """Raw -> normalised, computed in float64 and returned in the input's float width."""
    x = np.asarray(array)
    mode, st = proc.normalization.get(feature, "identity"), proc.stats.get(feature)
    if mode == "identity" or st is None:
        return x.astype(_out_dtype(x), copy=True)
    v = x.astype(np.float64)
    if mode == "mean_std":
        out = (v - np.asarray(st.mean)) / np.asarray(st.std)
    else:
        lo, hi = _range(st, proc.range_floor)
        out = 2.0 * (v - lo) / (hi - lo) - 1.0
    return out.astype(_out_dtype(x))


def unnormalize(proc: ProcessorManifest, feature: str, array: np.ndarray) -> np.ndarray:
    """Normalised -> raw (the exact inverse of ``normalize`` up to float rounding)."""
    z = np.asarray(array)
    mode, st = proc.normalization.get(feature, "identity"), proc.stats.get(feature)
    if mode == "identity" or st is None:
        return z.astype(_out_dtype(z), copy=True)
    v = z.astype(np.float64)
    if mode == "mean_std":
        out = v * np.asarray(st.std) + np.asarray(st.mean)
    else:
        lo, hi = _range(st, proc.range_floor)
        out = (v + 1.0) / 2.0 * (hi - lo) + lo
    return out.astype(_out_dtype(z))


def normalize_image(proc: ProcessorManifest, key: str, frames: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 frames -> (..., 3, H, W) float32: pixels / 255, then the camera's
    per-channel train mean and std (lerobot's VISUAL MEAN_STD on its [0, 1] images)."""
    st = proc.image_stats[key]
    x = np.asarray(frames)
    if x.dtype != np.uint8 or x.shape[-3:] != tuple(st.shape):
        raise ConfigError(f"image {key!r} must be uint8 frames of shape {tuple(st.shape)}, got {x.dtype} "
                          f"{x.shape[-3:]}")
    chw = np.moveaxis(x, -1, -3).astype(np.float32) / np.float32(255.0)
    shape = (3, 1, 1)
    mean = np.asarray(st.mean, np.float32).reshape(shape)
    std = np.asarray(st.std, np.float32).reshape(shape)
    return (chw - mean) / std


IMAGE_STD_FLOOR = 1e-3  # a channel flatter than this over the sample is treated as constant


def image_statistics(root: Path, key: str, train: list[int], lengths: dict[int, int], count: int,
                     seed: int) -> ImageStats:
    """Per-channel statistics of camera ``key`` over ``count`` train frames drawn with ``seed``."""
    rows = [(ep, t) for ep in sorted(train) for t in range(lengths[ep])]
    rng = np.random.default_rng(seed)
    pick = sorted(rows[i] for i in rng.choice(len(rows), size=min(count, len(rows)), replace=False))
    return _image_stats_of(root, key, pick, seed)


def _image_stats_of(root: Path, key: str, pick: list[tuple[int, int]], seed: int) -> ImageStats:
    eps = sorted({ep for ep, _ in pick})
    data = read_frames(root, [key], eps)
    frames = np.stack([data.episode(ep)[key][t] for ep, t in pick])  # (S, H, W, 3) uint8
    x = frames.reshape(-1, frames.shape[-1]).astype(np.float64) / 255.0  # (S*H*W, 3)
    return ImageStats(shape=list(frames.shape[1:]), mean=x.mean(0).tolist(),
                      std=np.maximum(x.std(0), IMAGE_STD_FLOOR).tolist(), min=x.min(0).tolist(),
                      max=x.max(0).tolist(), seed=seed, sample=[(int(e), int(t)) for e, t in pick],
                      backend=video.BACKEND)


def _same_image_stats(a: ImageStats, b: ImageStats) -> bool:
    """Equal, the float fields to the 12 significant digits a manifest keeps (hashing.canonical)."""
    floats = ("mean", "std", "min", "max")
    close = all(np.allclose(getattr(a, f), getattr(b, f), rtol=1e-10, atol=1e-12) for f in floats)
    return close and a.model_dump(exclude=set(floats)) == b.model_dump(exclude=set(floats))


def lerobot_keys(proc: ProcessorManifest) -> dict[str, str]:
    """release feature -> the name lerobot's policies use for its role."""
    out = {proc.state_key: LEROBOT_STATE, proc.action_key: LEROBOT_ACTION}
    if proc.env_state_key:
        out[proc.env_state_key] = LEROBOT_ENV
    return out


def lerobot_stats(proc: ProcessorManifest) -> dict[str, dict[str, np.ndarray]]:
    """Stats for ``make_pre_post_processors(cfg, dataset_stats=...)``, keyed by lerobot names.

    min/max carry the widened range, so lerobot's MIN_MAX (which only guards max == min with
    1e-8) maps exactly as ``normalize`` does; std is already floored in the release.
    """
    out = {}
    for feature, name in lerobot_keys(proc).items():
        st = proc.stats[feature]
        lo, hi = _range(st, proc.range_floor)
        out[name] = {
            k: np.asarray(v, np.float32)
            for k, v in {
                "mean": st.mean,
                "std": st.std,
                "min": lo,
                "max": hi,
                "q01": st.q01,
                "q99": st.q99,
            }.items()
        }
    for key in proc.image_keys:  # lerobot keeps image statistics as (C, 1, 1)
        ist = proc.image_stats[key]
        out[key] = {k: np.asarray(getattr(ist, k), np.float32).reshape(3, 1, 1)
                    for k in ("mean", "std", "min", "max")}
    return out


def lerobot_normalization_mapping(proc: ProcessorManifest) -> dict[str, str]:
    """FeatureType name -> NormalizationMode name, for the policy config's normalization_mapping."""
    types = {proc.state_key: "STATE", proc.action_key: "ACTION"}
    if proc.env_state_key:
        types[proc.env_state_key] = "ENV"
    out = {t: _LEROBOT_MODE[proc.normalization[f]] for f, t in types.items()}
    if proc.image_keys:
        out["VISUAL"] = "MEAN_STD"  # per channel, over the sampled train frames
    return out


# ---- golden batch -------------------------------------------------------------------------
def _tensor_digest(x: np.ndarray) -> str:
    x = np.ascontiguousarray(x)
    return sha256_bytes(f"{x.dtype.str}{list(x.shape)}".encode() + x.tobytes())


def action_chunk(actions: np.ndarray, t: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, A) actions from frame t, past the end repeating the last one, and (K,) is_pad."""
    idx = np.arange(t, t + k)  # (K,)
    pad = idx >= len(actions)
    return actions[np.minimum(idx, len(actions) - 1)], pad


def golden_tensors(proc: ProcessorManifest, frames: dict[str, np.ndarray], t: int) -> dict[str, np.ndarray]:
    """Processed tensors of frame t of one episode (frames: feature -> (T, D) raw arrays, or
    (T, H, W, 3) uint8 frames of a camera)."""
    out = {key: normalize_image(proc, key, frames[key][t]) if key in proc.image_stats
           else normalize(proc, key, frames[key][t].astype(np.float32)) for key in proc.observation_keys}
    chunk, pad = action_chunk(frames[proc.action_key].astype(np.float32), t, proc.golden.chunk_size)
    out[proc.action_key] = normalize(proc, proc.action_key, chunk)  # (K, A)
    out[ACTION_IS_PAD] = pad  # (K,) bool
    return out


def _golden(proc: ProcessorManifest, root: Path, picks: list[tuple[int, int]], chunk: int) -> GoldenBatch:
    data = read_frames(root, [*proc.observation_keys, proc.action_key], [e for e, _ in picks])
    frames = []
    for ep, t in picks:
        tensors = golden_tensors(proc, data.episode(ep), t)
        # A camera's processed frame is thousands of numbers: the golden values keep its per-channel
        # means (the digest covers every pixel).
        values = {k: (v.reshape(v.shape[0], -1).mean(axis=1) if k in proc.image_stats else v).tolist()
                  for k, v in sorted(tensors.items())}
        frames.append(GoldenFrame(episode_index=ep, frame_index=t,
                                  digests={k: _tensor_digest(v) for k, v in sorted(tensors.items())},
                                  values=canonical(values)))
    return GoldenBatch(chunk_size=chunk, frames=frames)


# ---- freeze / load / verify ---------------------------------------------------------------
def read_config(path: Path | None) -> ProcessorConfig:
    if path is None:
        return ProcessorConfig()
    path = Path(path)
    try:
        data = path.read_bytes()
        raw = loads_toml(data) if path.suffix.lower() == ".toml" else loads_json(data)
        return ProcessorConfig.model_validate(raw)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read processor config: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not valid {path.suffix.lstrip('.') or 'JSON'}: {exc}") from exc
    except ValidationError as exc:
        e = exc.errors()[0]
        raise ConfigError(f"{path}: {'.'.join(map(str, e['loc']))}: {e['msg']}") from exc


def freeze_processor(
    ws: Workspace, release_id: str, config: ProcessorConfig | None = None
) -> ProcessorManifest:
    config = config or ProcessorConfig()
    release, root = load_release(ws, release_id)
    problems = verify_release(ws, release.release_id)
    if problems:
        raise IntegrityError(f"release {release.release_id} is damaged ({'; '.join(problems[:5])}); "
                             "re-freeze it before freezing a processor")
    card = release.task_card
    obs = config.observation_keys or [card.state_key, *([card.env_state_key] if card.env_state_key else [])]
    schema = release.schema_
    cameras = [k for k in obs if k in schema and schema[k].dtype in ("video", "image")]
    for key in cameras:
        if schema[key].dtype != "video":
            raise ConfigError(f"processor config names {key!r}, an image feature stored as "
                              f"{schema[key].dtype}; ilgate reads cameras stored as video")
        shape = tuple(schema[key].shape)
        if len(shape) != 3 or shape[-1] != 3:
            raise ConfigError(f"processor config names camera {key!r} of shape {shape}; ilgate takes RGB "
                              "frames (H, W, 3)")
        if key in config.normalization:
            raise ConfigError(f"processor config normalizes camera {key!r}; cameras are normalised per "
                              "channel with their train-frame statistics (mean_std), which cannot be changed")
    numeric = [k for k in obs if k not in cameras]
    features = [*numeric, card.action_key]
    for key in [*features, *config.normalization]:
        if key not in release.stats.features:
            raise ConfigError(f"processor config names {key!r}, which has no statistics in release "
                              f"{release.release_id} (features: {', '.join(release.stats.features)})")
    for key in config.normalization:
        if key not in features:
            raise ConfigError(f"processor config normalizes {key!r}, which is neither an observation key "
                              f"nor the action ({', '.join(features)})")
    if len(set(obs)) != len(obs) or card.action_key in obs:
        raise ConfigError(f"observation keys must be distinct and exclude the action key, got {obs}")
    if card.state_key not in obs:
        raise ConfigError(f"observation keys must include the state key {card.state_key!r}, got {obs}")
    train = release.split_episodes("train")
    lengths = {ep: release.episode(ep).length for ep in train}
    image_stats = {key: image_statistics(root, key, train, lengths, config.image_stats_frames,
                                         config.image_stats_seed) for key in cameras}
    first = [(ep, 0) for ep in train[: config.golden_episodes]]
    picks = [*first, (train[0], release.episode(train[0]).length - 1)]  # last frame: a chunk of padding
    draft = ProcessorManifest(
        processor_id="proc-pending", release_id=release.release_id, state_key=card.state_key,
        env_state_key=card.env_state_key if card.env_state_key in obs else None, action_key=card.action_key,
        observation_keys=obs, normalization={f: config.normalization.get(f, "mean_std") for f in features},
        stats={f: release.stats.features[f] for f in features}, stats_digest=release.stats.digest,
        range_floor=release.stats.std_floor, padding=PaddingRules(),
        golden=GoldenBatch(chunk_size=config.golden_chunk_size, frames=[]), image_stats=image_stats)
    draft = draft.model_copy(update={"golden": _golden(draft, root, picks, config.golden_chunk_size)})
    manifest = draft.model_copy(update={"processor_id": processor_id_for(draft)})
    manifest = ProcessorManifest.model_validate(manifest.model_dump(mode="json"))
    atomic_write_json(ws.manifest_path(KIND, manifest.processor_id), manifest.model_dump(mode="json"))
    return manifest


def processor_id_for(proc: ProcessorManifest) -> str:
    return short_id(PREFIX, digest_without(proc.model_dump(mode="json"), "processor_id"))


def load_processor(ws: Workspace, processor_id: str) -> ProcessorManifest:
    _, proc = ws.read_manifest(KIND, processor_id, ProcessorManifest, "processor_id")
    return proc


def verify_processor(ws: Workspace, processor_id: str) -> list[str]:
    """Problems with a processor: its id, its statistics against the release, the golden batch."""
    proc = load_processor(ws, processor_id)
    problems = []
    if processor_id_for(proc) != proc.processor_id:
        problems.append(f"manifest: content does not match its id (it hashes to {processor_id_for(proc)})")
    release, root = load_release(ws, proc.release_id)
    if release.stats.digest != proc.stats_digest:
        problems.append(f"statistics digest {proc.stats_digest[:12]}… is not release "
                        f"{release.release_id}'s {release.stats.digest[:12]}…")
    for f, st in proc.stats.items():
        if release.stats.features.get(f) != st:
            problems.append(f"statistics of {f!r} differ from release {release.release_id}'s")
    train = set(release.split_episodes("train"))
    for key, st in proc.image_stats.items():
        leaked = sorted({ep for ep, _ in st.sample} - train)
        if leaked:
            problems.append(f"image statistics of {key!r} sample episode(s) {leaked[:5]}, which are not "
                            "train episodes")
            continue
        try:
            again = _image_stats_of(root, key, [tuple(x) for x in st.sample], st.seed)
        except Exception as exc:  # a damaged video can fail in many ways; report, do not crash
            why = " ".join(str(exc).split())[:200]
            problems.append(f"image statistics of {key!r}: cannot recompute: {why}")
            continue
        if not _same_image_stats(again, st):
            delta = np.max(np.abs(np.asarray(again.mean) - np.asarray(st.mean)))
            problems.append(f"image statistics of {key!r} differ when re-derived from its sampled frames "
                            f"(max |delta mean| {delta:.3g})")
    picks = [(g.episode_index, g.frame_index) for g in proc.golden.frames]
    try:
        fresh = _golden(proc, root, picks, proc.golden.chunk_size)
    except Exception as exc:  # a damaged release can fail in many ways; report, do not crash
        return [*problems, f"golden batch: cannot recompute: {' '.join(str(exc).split())[:200]}"]
    for old, new in zip(proc.golden.frames, fresh.frames, strict=True):
        for name, d in old.digests.items():
            if new.digests.get(name) != d:
                delta = np.max(np.abs(np.asarray(new.values[name], np.float64)
                                      - np.asarray(old.values[name], np.float64)))
                problems.append(f"golden batch: episode {old.episode_index} frame {old.frame_index}: "
                                f"{name} differs (max |delta| {delta:.3g})")
    return problems
