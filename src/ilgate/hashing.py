"""The one place digests are computed. Nothing else in ilgate hashes.

Canonical form: JSON with sorted keys, no whitespace, UTF-8, NaN/Inf refused, and every
float written with 12 significant digits so that the same value computed on the same
machine kind always serialises to the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ilgate.errors import IlgateError

FLOAT_DIGITS = 12
_CHUNK = 1 << 20  # 1 MiB reads: at the bare-hashlib limit on these machines


def _canon(value: Any, path: str = "") -> Any:
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            # Where it is, so the producer can be found (a metric, a threshold's bound, ...).
            raise IlgateError(f"cannot hash a non-finite float: {value!r}" + (f" at {path}" if path else ""))
        return float(f"{value:.{FLOAT_DIGITS}g}")
    if isinstance(value, dict):
        return {str(k): _canon(v, f"{path}.{k}" if path else str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canon(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if hasattr(value, "model_dump"):  # pydantic models
        return _canon(value.model_dump(mode="json"), path)
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _canon(value.tolist(), path)
    raise IlgateError(f"cannot hash a value of type {type(value).__name__}" + (f" at {path}" if path else ""))


def canonical(value: Any) -> Any:
    """The canonical JSON-ready form of ``value`` (floats rounded as they will be hashed)."""
    return _canon(value)


def canonical_json(value: Any) -> bytes:
    return json.dumps(_canon(value), sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=False).encode("utf-8")


def pretty_json(value: Any) -> bytes:
    """Human-readable JSON with the same canonical values (sorted keys, fixed floats)."""
    return (json.dumps(_canon(value), sort_keys=True, indent=2, allow_nan=False,
                       ensure_ascii=False) + "\n").encode("utf-8")


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_hasher():
    """An incremental sha256 (``update`` pieces, ``hexdigest``): sha256_bytes of bytes that arrive
    in pieces, e.g. a file hashed as it streams into the store."""
    return hashlib.sha256()


def digest(value: Any) -> str:
    """sha256 hex of the canonical JSON of ``value``."""
    return sha256_bytes(canonical_json(value))


def digest_without(record: Mapping[str, Any], *fields: str) -> str:
    """The digest of a self-describing record: every key but its own digest (or id) fields.

    ``fields`` defaults to ``("digest",)``. A record written as ``{**body, "digest": d}`` is
    intact when ``digest_without(record) == record["digest"]``.
    """
    if not isinstance(record, Mapping):
        raise IlgateError(f"a digested record must be a JSON object, got {type(record).__name__}")
    left_out = fields or ("digest",)
    return digest({k: v for k, v in record.items() if k not in left_out})


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def short_id(prefix: str, hex_digest: str, length: int = 16) -> str:
    """A readable id such as ``rel-0123456789abcdef`` from a full digest."""
    return f"{prefix}-{hex_digest[:length]}"
