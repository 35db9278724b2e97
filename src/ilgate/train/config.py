"""The training config, and the `--config FILE` format.

A config file (TOML or JSON) has at most two tables, each overriding the stage's defaults:

    [policy]              # fields of the stage's policy config (e.g. ActPolicyConfig)
    chunk_size = 20
    [train]               # fields of TrainConfig
    steps = 5000

Every field either side is checked; an unknown one is an error naming it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError

from ilgate.errors import ConfigError
from ilgate.fsio import loads_json, loads_toml
from ilgate.train.devices import resolve_device
from ilgate.verdicts import Frozen

SECTIONS = ("policy", "train")


class TrainConfig(Frozen):
    """How a rung is optimised. Hashed into the checkpoint id: any change makes a new checkpoint."""

    steps: int = Field(2000, ge=1, description="optimizer steps: the budget every rung gets alike")
    batch_size: int = Field(64, ge=1, description="frames per step (the same for every rung)")
    lr: float = Field(
        3e-4,
        gt=0.0,
        description="AdamW learning rate; lerobot's 1e-5 suits its 40 M-parameter "
        "ACT, not a 1 M one trained for minutes (3e-4 fit Lift best of 1e-4/3e-4/1e-3)",
    )
    weight_decay: float = Field(1e-4, ge=0.0, description="AdamW weight decay (lerobot's ACT preset)")
    betas: tuple[float, float] = Field((0.9, 0.999), description="AdamW betas (torch's default)")
    grad_clip_norm: float = Field(10.0, gt=0.0, description="global gradient-norm clip (lerobot's default)")
    val_every: int = Field(100, ge=1, description="steps between validation losses on the val split")
    val_max_frames: int = Field(
        2048, ge=1, description="cap on val frames scored (a fixed, evenly spread subset)"
    )
    device: Literal["cpu", "cuda"] = Field(
        description="the device it trains on: train_config resolves the requested 'auto' (the default: cuda "
        "when torch sees one) and refuses 'cuda' without a GPU; bit-for-bit determinism is claimed on cpu "
        "only"
    )
    num_threads: int = Field(
        1,
        ge=1,
        description="torch CPU threads while training. Fixed, not 'all cores': results can depend on "
        "the thread count, and these small networks gain little from a second thread while a busy "
        "2-core machine slows ~10x when OpenMP threads contend",
    )


def load_config_file(path: Path) -> dict[str, dict[str, Any]]:
    """{"policy": {...}, "train": {...}} overrides from a TOML or JSON file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        if path.suffix.lower() == ".json":
            data = loads_json(path.read_bytes())
        else:
            data = loads_toml(path.read_bytes())
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror or exc}") from None
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(
            f"{path} is not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {exc}"
        ) from exc
    return check_overrides(data, source=str(path))


def check_overrides(data: Any, source: str = "config") -> dict[str, dict[str, Any]]:
    if data is None:
        return {"policy": {}, "train": {}}
    if not isinstance(data, dict):
        raise ConfigError(f"{source} must be a table with [policy] and/or [train], got {type(data).__name__}")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"{source} has unknown section(s) {', '.join(unknown)}; allowed: policy, train")
    out = {}
    for section in SECTIONS:
        value = data.get(section, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: [{section}] must be a table, got {type(value).__name__}")
        out[section] = dict(value)
    return out


def train_config(overrides: dict[str, Any], stage_defaults: dict[str, Any]) -> TrainConfig:
    """The TrainConfig of a stage's defaults and a config's [train] overrides, device resolved."""
    unknown = sorted(set(overrides) - set(TrainConfig.model_fields))
    if unknown:
        raise ConfigError(f"unknown train field(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(TrainConfig.model_fields))}")
    fields = {**stage_defaults, **overrides}
    fields["device"] = resolve_device(fields.get("device", "auto"))
    try:
        return TrainConfig(**fields)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        raise ConfigError(f"train.{field}: {first['msg']} (got {first.get('input')!r})") from exc
