"""What the rungs built on lerobot's own networks (ACT, Diffusion Policy) share.

Both are lerobot policy classes between lerobot's pre/post processors, fed the frozen processor's
train-only statistics, and both refuse a config with neither an image nor an environment-state
input. So both get the same inputs, built here: ``observation.state`` and
``observation.environment_state`` from the release's columns, each normalised by the processor's
rule for it. **A state-only release** (no environment state, no camera: the commonest
LeRobotDataset) feeds its state vector as both inputs, both normalised with the same train-split
statistics of that one column; the checkpoint's config says so (both features have the state's
shape), and loading checks the two copies' statistics are identical, so the normaliser the
offline gate verifies is the one that runs.

A checkpoint folder is untrusted input: :func:`load_folder` checks what it names
(:mod:`ilgate.policies.safe_load`, plus :func:`check_config` here) before any lerobot loader
reads it, and turns any loader failure into one IntegrityError naming the part.
"""

from __future__ import annotations

import contextlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ilgate.errors import ConfigError, IntegrityError
from ilgate.policies.base import ACTION, OBS_ENV_STATE, OBS_STATE, FeatureLayout, Stats, as_image, as_numpy
from ilgate.policies.safe_load import check_policy_config, check_processor_files, loading
from ilgate.release.frames import EpisodeArrays

NORM_MODES = {"mean_std": "MEAN_STD", "min_max": "MIN_MAX", "identity": "IDENTITY"}
# What ilgate's lerobot checkpoints contain: state, environment state and camera inputs. A camera
# makes lerobot build its vision backbone from scratch (``pretrained_backbone_weights`` must stay
# None: a name there makes torchvision download ImageNet weights).
_FEATURE_TYPES = {"input_features": {"STATE", "ENV", "VISUAL"}, "output_features": {"ACTION"}}
# lerobot's normaliser divides by std + eps (processor/normalize_processor.py); training gathers
# camera batches itself and must divide exactly as the checkpoint's preprocessor will.
LEROBOT_EPS = 1e-8


def state_only(layout: FeatureLayout) -> bool:
    """Neither an environment state nor a camera: the state is fed twice (see the module doc)."""
    return layout.env_state_key is None and not layout.image_keys


def env_source(layout: FeatureLayout) -> str | None:
    """The release column fed as the environment state: its own, the state (state-only), or none
    (a camera is the other input lerobot needs)."""
    if layout.env_state_key is not None:
        return layout.env_state_key
    return layout.state_key if state_only(layout) else None


def vector_inputs(layout: FeatureLayout) -> tuple[str, ...]:
    """The lerobot names of the vector inputs: the state, and the environment state if fed."""
    return (OBS_STATE,) if env_source(layout) is None else (OBS_STATE, OBS_ENV_STATE)


def with_env_stats(stats: Stats, layout: FeatureLayout) -> Stats:
    """``stats`` with the environment-state entry, the state's own when the layout is state-only."""
    if not state_only(layout) or OBS_ENV_STATE in stats or OBS_STATE not in stats:
        return stats
    return {**stats, OBS_ENV_STATE: stats[OBS_STATE]}


def inputs(columns: dict[str, Any], layout: FeatureLayout, to_tensor) -> dict[str, torch.Tensor]:
    """The vector observation inputs from release columns (the state twice, state-only)."""
    state = to_tensor(columns, layout.state_key)
    env = env_source(layout)
    if env is None:
        return {OBS_STATE: state}
    return {OBS_STATE: state, OBS_ENV_STATE: state if env == layout.state_key else to_tensor(columns, env)}


def as_lerobot_images(frames: torch.Tensor) -> torch.Tensor:
    """(..., H, W, 3) uint8 -> (..., 3, H, W) float32 in [0, 1]: lerobot's image convention."""
    return frames.movedim(-1, -3).to(torch.float32) / 255.0


def observation_inputs(frames: list[dict[str, Any]], layout: FeatureLayout) -> dict[str, torch.Tensor]:
    """(L, D) of each vector input and (L, 3, H, W) of each camera from raw observation dicts,
    checked and stacked oldest first."""
    out = inputs(frames, layout, lambda fs, k: torch.from_numpy(
        np.stack([as_numpy(o, k, layout.dims[k]) for o in fs])))
    for key in layout.image_keys:
        raw = np.stack([as_image(o, key, layout.image_shapes[key]) for o in frames])  # (L, H, W, 3)
        out[key] = as_lerobot_images(torch.from_numpy(raw))
    return out


class CameraFrames:
    """A split's camera frames kept as uint8 and normalised per gathered batch.

    Normalising every frame up front (as the vector columns are) would hold 12 bytes a pixel in
    float32: ~1 GB for 12,000 frames of one 84x84 camera. Each batch is normalised with the
    checkpoint's own statistics and lerobot's formula, (x / 255 - mean) / (std + eps), so a
    gathered batch is what the saved preprocessor makes of the same frames."""

    def __init__(self, data: EpisodeArrays, layout: FeatureLayout, stats: Stats, device: str = "cpu"):
        self.frames = {k: torch.from_numpy(np.ascontiguousarray(data.images[k])).to(device)
                       for k in layout.image_keys}  # (N, H, W, 3) uint8 each
        def channel(k: str, name: str) -> torch.Tensor:
            return torch.as_tensor(np.asarray(stats[k][name], np.float32).reshape(3, 1, 1), device=device)

        self.mean = {k: channel(k, "mean") for k in layout.image_keys}
        self.std = {k: channel(k, "std") for k in layout.image_keys}

    def gather(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """rows: (B,) or (B, W) -> (B, 3, H, W) or (B, W, 3, H, W) normalised images per camera."""
        return {k: (as_lerobot_images(f[rows]) - self.mean[k]) / (self.std[k] + LEROBOT_EPS)
                for k, f in self.frames.items()}


def normalised_columns(pre, data: EpisodeArrays, layout: FeatureLayout) -> dict[str, torch.Tensor]:
    """Every frame of ``data`` through the preprocessor once: (N, D) per lerobot input and the action.

    The processor normalises element-wise, so normalising every frame once equals normalising
    each gathered batch (bit for bit) and saves the per-step pipeline cost.
    """
    raw = {**inputs(data.columns, layout, lambda c, k: torch.from_numpy(c[k])),
           ACTION: torch.from_numpy(data.columns[layout.action_key])}
    with torch.no_grad():
        norm = pre(raw)
    return {k: norm[k].contiguous() for k in (*vector_inputs(layout), ACTION)}


def config_fields(layout: FeatureLayout, device: str) -> dict[str, Any]:
    """The fields every ilgate lerobot config sets alike: features, normalisation, device, no hub."""
    from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature

    env_key = env_source(layout)
    extra = sorted(set(layout.observation_keys) - {layout.state_key, env_key, *layout.image_keys})
    if extra:
        raise ConfigError(f"lerobot's policies take one state and one environment-state vector (and "
                          f"cameras); the processor also lists {extra}")

    def mode(key: str) -> NormalizationMode:
        rule = layout.normalization.get(key, "mean_std")
        if rule not in NORM_MODES:
            raise ConfigError(f"normalization of {key!r} must be one of {sorted(NORM_MODES)}, got {rule!r}")
        return NormalizationMode(NORM_MODES[rule])

    features = {OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(layout.dims[layout.state_key],))}
    mapping = {"STATE": mode(layout.state_key), "ACTION": mode(layout.action_key)}
    if env_key is not None:
        features[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(layout.dims[env_key],))
        mapping["ENV"] = mode(env_key)
    for key in layout.image_keys:  # (C, H, W), lerobot's order
        h, w, c = layout.image_shapes[key]
        features[layout.lerobot_name(key)] = PolicyFeature(type=FeatureType.VISUAL, shape=(c, h, w))
    if layout.image_keys:
        mapping["VISUAL"] = NormalizationMode.MEAN_STD  # per channel, the processor's train frames
    return {
        "input_features": features,
        "output_features": {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(layout.action_dim,))},
        "normalization_mapping": mapping,
        "device": device,
        "push_to_hub": False,
        # A camera's backbone is trained from scratch: a weights name makes torchvision download.
        "pretrained_backbone_weights": None,
    }


@contextlib.contextmanager
def quiet_stdout():
    """lerobot prints "Loading weights from local directory" on stdout; keep stdout for --json."""
    with contextlib.redirect_stdout(sys.stderr):
        yield


def save_folder(folder: Path, policy, pre, post) -> None:
    """lerobot's own layout: config.json, model.safetensors, the processors' JSON + safetensors."""
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)


def load_folder(folder: Path, policy_cls, layout: FeatureLayout, device: str = "cpu"):
    """(policy, pre, post) of the lerobot ``policy_cls`` saved in ``folder``, checked before it is read.

    The config's ``type`` must be ``policy_cls.name``; the folder may be ilgate's checkpoint or one
    lerobot wrote, as long as it holds only what ilgate itself writes (see :func:`check_config`).
    """
    what = f"checkpoint {folder.name}"
    raw = check_policy_config(folder, what, frozenset({policy_cls.name}))
    check_config(raw, what)
    check_cameras(raw, layout, what)
    check_processor_files(folder, what)
    policy, pre, post = load_checked(folder, policy_cls, raw, what, device)
    if state_only(layout):
        check_state_copies(pre, what)
    return policy, pre, post


def load_checked(folder: Path, policy_cls, raw: dict[str, Any], what: str, device: str = "cpu"):
    """(policy, pre, post) from a folder whose files were checked, ``raw`` its config as checked: every
    loader failure one IntegrityError naming ``what`` and the part that failed."""
    from lerobot.policies.factory import make_pre_post_processors

    with quiet_stdout():
        with loading(what, "config.json"):
            cfg = parse_config(policy_cls.config_class, raw)
        cfg.device = device
        with loading(what, "model.safetensors"):
            policy = policy_cls.from_pretrained(folder, config=cfg, strict=True, local_files_only=True)
        with loading(what, "its processor files"):
            pre, post = make_pre_post_processors(cfg, pretrained_path=str(folder), preprocessor_overrides={
                "device_processor": {"device": device}})
    return policy, pre, post


def check_state_copies(pre, what: str) -> None:
    """A state-only checkpoint feeds the state as both inputs: one normaliser for both."""
    found: dict[str, dict[str, np.ndarray]] = {}
    for step in getattr(pre, "steps", ()):
        for key, stats in (getattr(step, "stats", None) or {}).items():
            if key in (OBS_STATE, OBS_ENV_STATE) and isinstance(stats, dict):
                found[key] = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in stats.items()}
    a, b = found.get(OBS_STATE), found.get(OBS_ENV_STATE)
    if a is None or b is None or a.keys() != b.keys() or not all(np.array_equal(a[k], b[k]) for k in a):
        raise IntegrityError(f"{what}: a state-only checkpoint must normalise its two copies of the state "
                             "(robot state, environment state) with the same statistics")


def parse_config(config_cls, raw: dict[str, Any]):
    """lerobot's ``config_cls`` from a checked config.json, parsed as `PreTrainedConfig.from_pretrained` does.

    lerobot's loader writes the config less its "type" to a NamedTemporaryFile(delete=False) for
    draccus and never removes it: one file left in the temp folder per checkpoint load (thousands
    over a test suite or a long gate run). The same parse, from a folder that is removed after.
    """
    import draccus

    body = {k: v for k, v in raw.items() if k != "type"}
    with tempfile.TemporaryDirectory(prefix="ilgate-config-") as tmp:
        path = Path(tmp) / "config.json"
        path.write_text(json.dumps(body))
        with draccus.config_type("json"):
            return draccus.parse(config_cls, str(path), args=[])


def check_cameras(cfg: dict[str, Any], layout: FeatureLayout, what: str) -> None:
    """The camera inputs config.json declares are the ones the checkpoint's manifest records, at its
    shapes: a camera added to the folder alone would make lerobot build a backbone nothing trained."""
    declared = {k: list(f.get("shape") or []) for k, f in (cfg.get("input_features") or {}).items()
                if isinstance(f, dict) and f.get("type") == "VISUAL"}
    recorded = {layout.lerobot_name(k): [layout.image_shapes[k][2], *layout.image_shapes[k][:2]]
                for k in layout.image_keys}
    if declared != recorded:
        raise IntegrityError(f"{what}: config.json's camera inputs {sorted(declared) or 'none'} are not the "
                             f"checkpoint's ({sorted(recorded) or 'none'}, shapes as recorded)")


def check_config(cfg: dict[str, Any], what: str) -> None:
    """Refuse a config.json that would make lerobot build or fetch more than ilgate trains."""
    for key, allowed in _FEATURE_TYPES.items():
        features = cfg.get(key)
        if not isinstance(features, dict) or not all(
                isinstance(f, dict) and f.get("type") in allowed for f in features.values()):
            raise IntegrityError(f"{what}: config.json {key} must be {'/'.join(sorted(allowed))} features, "
                                 f"got {str(features)[:120]}")
    if cfg.get("pretrained_backbone_weights") is not None or cfg.get("use_peft"):
        raise IntegrityError(f"{what}: config.json asks for pretrained backbone weights or PEFT adapters, "
                             "which ilgate does not load")
