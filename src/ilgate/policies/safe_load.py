"""A checkpoint folder is untrusted input: check what it names before lerobot reads it.

lerobot's ``PolicyProcessorPipeline.from_pretrained`` imports and instantiates whatever
``"class"`` a step of ``policy_preprocessor.json`` names, and ``PreTrainedConfig`` picks a
config class by its ``"type"``. A re-sealed folder (every sha256 and the id recomputed) could
therefore run code during ``gate run``. Before any lerobot loader sees a folder, ilgate checks
every processor step against the registry names it writes itself, and the policy config's type
against the types it trains; anything else is refused and nothing is imported.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.errors import IlgateError, IntegrityError
from ilgate.fsio import loads_json

PROCESSOR_FILES = ("policy_preprocessor.json", "policy_postprocessor.json")
# The lerobot processor steps ilgate's own checkpoints contain (act_family / window_family).
ALLOWED_STEPS = frozenset({"rename_observations_processor", "to_batch_processor", "device_processor",
                           "normalizer_processor", "unnormalizer_processor"})
ALLOWED_STEP_KEYS = frozenset({"registry_name", "config", "state_file"})
_STATE_FILE = re.compile(r"policy_(pre|post)processor_step_\d+_[a-z_]+\.safetensors")


def _read_json(folder: Path, name: str, what: str) -> Any:
    try:
        return loads_json((folder / name).read_bytes())
    except FileNotFoundError:
        raise IntegrityError(f"{what}: {name} is missing") from None
    except json.JSONDecodeError:  # RefusedJSON too: too deep, not finite, not UTF-8
        raise IntegrityError(f"{what}: {name} is not valid JSON") from None


def check_processor_files(folder: Path, what: str) -> None:
    """Refuse any processor step ilgate does not write (``what`` names the checkpoint in errors)."""
    for name in PROCESSOR_FILES:
        doc = _read_json(Path(folder), name, what)
        steps = doc.get("steps") if isinstance(doc, dict) else None
        if not isinstance(steps, list):
            raise IntegrityError(f"{what}: {name} has no list of steps")
        for i, step in enumerate(steps):
            if not isinstance(step, dict):
                raise IntegrityError(f"{what}: {name} step {i} is not an object")
            label = step.get("registry_name", step.get("class", "?"))
            if set(step) - ALLOWED_STEP_KEYS or step.get("registry_name") not in ALLOWED_STEPS:
                raise IntegrityError(
                    f"{what} names processor step {str(label)[:80]!r} which ilgate does not load "
                    f"({name}, step {i})"
                )
            state = step.get("state_file")
            if state is not None and (not isinstance(state, str) or not _STATE_FILE.fullmatch(state)):
                raise IntegrityError(f"{what}: {name} step {i} names state file {str(state)[:80]!r}, "
                                     f"not one ilgate writes")
            if not isinstance(step.get("config", {}), dict):
                raise IntegrityError(f"{what}: {name} step {i} config is not an object")


def check_policy_config(folder: Path, what: str, allowed_types: frozenset[str]) -> dict:
    """The folder's ``config.json`` as a dict, refused unless its ``type`` is one ilgate trains."""
    cfg = _read_json(Path(folder), "config.json", what)
    if not isinstance(cfg, dict):
        raise IntegrityError(f"{what}: config.json is not an object")
    kind = cfg.get("type")
    if kind not in allowed_types:
        raise IntegrityError(
            f"{what}: config.json names policy type {str(kind)[:80]!r} which ilgate does not load"
        )
    return cfg


@contextlib.contextmanager
def loading(what: str, part: str) -> Iterator[None]:
    """Any failure while a loader reads ``part`` of a checked folder, as one IntegrityError.

    Past the checks above, a damaged folder (a truncated model.safetensors, a config field of the
    wrong type, a tensor of the wrong shape) makes lerobot, draccus, safetensors or torch raise
    one of a dozen exception types; to the user each means the same thing, so each becomes one
    line naming the checkpoint and the part that failed.
    """
    try:
        yield
    except IlgateError:
        raise
    except Exception as exc:  # noqa: BLE001 - the loaders' exception types are not a documented set
        detail = " ".join(str(exc).split())[:300]
        raise IntegrityError(f"{what}: {part} cannot be loaded ({type(exc).__name__}: {detail})") from exc


# safetensors' dtypes and their sizes in bytes; anything else in a header is refused.
_DTYPE_BYTES = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1,
                "BOOL": 1}
_MAX_HEADER = 100 * 1024 * 1024  # the safetensors format's own limit


def check_safetensors(path: Path, what: str) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name -> (dtype, shape) of a safetensors file whose header tells the truth, before any loader
    maps it: a known dtype per tensor, each tensor's byte range exactly its dtype x shape, the ranges
    back to back from 0 and ending where the file ends (no hidden bytes, no overlap)."""
    name = Path(path).name
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            size = int.from_bytes(head, "little") if len(head) == 8 else -1
            if not 0 < size <= _MAX_HEADER:
                raise IntegrityError(f"{what}: {name} is not a safetensors file (header length {size})")
            header = loads_json(f.read(size))
        total = Path(path).stat().st_size - 8 - size
    except OSError as exc:
        raise IntegrityError(f"{what}: {name} cannot be read ({exc.strerror})") from None
    except json.JSONDecodeError:
        raise IntegrityError(f"{what}: {name} has a header that is not valid JSON") from None
    if not isinstance(header, dict):
        raise IntegrityError(f"{what}: {name} has a header that is not an object")
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    spans = []
    for key, entry in header.items():
        if key == "__metadata__":
            if not isinstance(entry, dict) or not all(isinstance(v, str) for v in entry.values()):
                raise IntegrityError(f"{what}: {name} has metadata that is not text")
            continue
        dtype = entry.get("dtype") if isinstance(entry, dict) else None
        shape = entry.get("shape") if isinstance(entry, dict) else None
        offsets = entry.get("data_offsets") if isinstance(entry, dict) else None
        if dtype not in _DTYPE_BYTES:
            raise IntegrityError(f"{what}: {name} tensor {key[:80]!r} has dtype {str(dtype)[:20]!r}, "
                                 f"not one of {', '.join(_DTYPE_BYTES)}")
        if (not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape)
                or not isinstance(offsets, list) or len(offsets) != 2
                or not all(isinstance(o, int) and o >= 0 for o in offsets)):
            raise IntegrityError(f"{what}: {name} tensor {key[:80]!r} has a malformed shape or offsets")
        want = _DTYPE_BYTES[dtype] * int(np.prod(shape, dtype=np.float64))
        if offsets[1] - offsets[0] != want:
            raise IntegrityError(f"{what}: {name} tensor {key[:80]!r} claims {offsets[1] - offsets[0]} bytes "
                                 f"for a {dtype} tensor of shape {shape} ({want} bytes)")
        out[key] = (dtype, tuple(shape))
        spans.append((offsets[0], offsets[1], key))
    end = 0
    for lo, hi, key in sorted(spans):
        if lo != end:
            raise IntegrityError(f"{what}: {name} tensor {key[:80]!r} starts at byte {lo}, not {end} "
                                 "(overlapping or hidden bytes)")
        end = hi
    if end != total:
        raise IntegrityError(f"{what}: {name} holds {total} bytes of tensor data, its header accounts "
                             f"for {end}")
    return out
