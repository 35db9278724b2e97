"""Ed25519 signatures on decisions and ledger entries.

Threat model in one paragraph: whoever can write the workspace can rewrite any file and
recompute any unkeyed digest, so a digest alone proves integrity against accidents, not
against people. A decision is evidence only when it is signed by a key the CI trusts. The
private key lives outside the workspace (``ILGATE_SIGNING_KEY`` = a path, or ``--signing-key``)
and never in a manifest or the repository; the repository commits only public keys
(``trusted_keys.json``; several keys allow rotation).

The signed statement (:data:`STATEMENT_FIELDS`, format ``ilgate.statement/2``) covers every
field CI or a reader acts on: the decision's format and digest, the verdict, first approval,
baseline, rollback target, the candidate's ladder, task, rung, run, checkpoint, release and
processor, the gate-file and report digests, the run options, and the ledger sequence and
previous head, so that a signed "promote" cannot be replayed for another checkpoint or at
another position, nor relabelled (a first approval as a comparison, one rung as another).

An attempt entry (ilgate.attempts: every recorded gate run, rejects included) is signed over
its own statement (:data:`ATTEMPT_STATEMENT_FIELDS`, ``ilgate.attempt-statement/1``): the run,
its checkpoint, verdict and digests, its seeds, its attempt number and the attempts allowed, its
position in the attempt log and the ledger head it was appended at.

Statements written before it (``ilgate.statement/1``: :data:`LEGACY_STATEMENT_FIELDS`, no first
approval, baseline, rollback, stage or run options) still verify, but only what they cover:
:func:`unauthenticated` names the rest. The format is the first line of the signed message, so
a signature of one format never verifies as the other.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from ilgate.errors import ConfigError, IntegrityError, UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, loads_json
from ilgate.hashing import canonical_json, digest

SIGNING_KEY_ENV = "ILGATE_SIGNING_KEY"
ALGORITHM = "ed25519"
STATEMENT_FORMAT = "ilgate.statement/2"
STATEMENT_FIELDS = ("decision_format", "decision_digest", "decision", "first_approval", "baseline_id",
                    "rollback_target", "ladder", "task", "stage", "run_id", "checkpoint_id", "release_id",
                    "processor_id", "gate_file_digest", "report_digest", "run_options", "ledger_sequence",
                    "ledger_previous")
LEGACY_STATEMENT_FORMAT = "ilgate.statement/1"
LEGACY_STATEMENT_FIELDS = ("checkpoint_id", "release_id", "processor_id", "gate_file_digest",
                           "report_digest", "decision", "ledger_sequence", "ledger_previous")
# What a statement/1 signature leaves unauthenticated, of what a reader acts on.
LEGACY_UNSIGNED = ("decision_format", "decision_digest", "first_approval", "baseline_id", "rollback_target",
                   "ladder", "task", "stage", "run_id", "run_options")
ATTEMPT_STATEMENT_FORMAT = "ilgate.attempt-statement/1"
ATTEMPT_STATEMENT_FIELDS = ("decision_format", "decision_digest", "decision", "ladder", "task", "stage",
                            "run_id", "checkpoint_id", "release_id", "report_digest", "gate_file_digest",
                            "run_options", "seeds", "attempt", "attempts_allowed", "attempt_sequence",
                            "attempt_previous", "ledger_head")
# Each format's fields (no two share a field set, so a statement's fields say its format).
_FIELDS = {STATEMENT_FORMAT: STATEMENT_FIELDS, LEGACY_STATEMENT_FORMAT: LEGACY_STATEMENT_FIELDS,
           ATTEMPT_STATEMENT_FORMAT: ATTEMPT_STATEMENT_FIELDS}
# The first line of the signed message. statement/1 signatures were made over this prefix.
_PREFIX = {STATEMENT_FORMAT: b"ilgate.statement/2\n", LEGACY_STATEMENT_FORMAT: b"ilgate.decision/1\n",
           ATTEMPT_STATEMENT_FORMAT: b"ilgate.attempt-statement/1\n"}


def key_id(public: Ed25519PublicKey) -> str:
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return "key-" + digest({"ed25519": base64.b64encode(raw).decode()})[:16]


def _public_b64(public: Ed25519PublicKey) -> str:
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return base64.b64encode(raw).decode()


@dataclass(frozen=True)
class SigningKey:
    key_id: str
    private: Ed25519PrivateKey

    def sign(self, statement: Mapping[str, Any]) -> dict[str, str]:
        message = _message(statement)
        sig = self.private.sign(message)
        return {"algorithm": ALGORITHM, "key_id": self.key_id, "signature": base64.b64encode(sig).decode()}


def generate_key(private_path: Path, workspace_root: Path | None = None,
                 trusted_keys: Path | None = None) -> dict[str, str]:
    """Write a new private key (mode 0600) and return its public record ``{key_id, public_key}``.

    ``trusted_keys``: also add the public key to this file (created if missing, its keys kept).
    All or nothing: the file is read and checked before the key is made, and a key whose public
    half cannot be recorded is removed again, so a failure leaves no orphan private key.
    """
    private_path = Path(private_path).absolute()
    if workspace_root is not None and private_path.resolve().is_relative_to(Path(workspace_root).resolve()):
        raise UsageError(f"the private key must live outside the workspace, got {private_path}")
    if private_path.exists():
        raise UsageError(f"{private_path} exists; refusing to overwrite a key")
    kept = []
    if trusted_keys is not None and Path(trusted_keys).exists():
        kept = [public_record(pub) for pub in load_trusted_keys(trusted_keys).values()]
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    try:
        atomic_write_bytes(private_path, pem)
        os.chmod(private_path, 0o600)
    except OSError as exc:
        raise ConfigError(f"cannot write the private key to {private_path}: {exc.strerror or exc}") from None
    record = public_record(key.public_key())
    if trusted_keys is not None:
        try:
            write_trusted_keys(trusted_keys, [*kept, record])
        except OSError as exc:
            private_path.unlink(missing_ok=True)
            raise ConfigError(f"cannot write trusted keys file {trusted_keys}: {exc.strerror or exc}; "
                              "the new private key was not kept") from None
    return record


def public_record(public: Ed25519PublicKey) -> dict[str, str]:
    return {"algorithm": ALGORITHM, "key_id": key_id(public), "public_key": _public_b64(public)}


def load_signing_key(path: Path | str | None = None) -> SigningKey | None:
    """The key at ``path`` or ``$ILGATE_SIGNING_KEY``; None when neither is set."""
    source = path if path is not None else os.environ.get(SIGNING_KEY_ENV)
    if not source:
        return None
    p = Path(source)
    try:
        key = serialization.load_pem_private_key(p.read_bytes(), password=None)
    except FileNotFoundError:
        raise ConfigError(f"signing key {p} does not exist") from None
    except (ValueError, TypeError, OSError) as exc:
        raise ConfigError(
            f"signing key {p} is not a PEM Ed25519 private key ({type(exc).__name__})"
        ) from None
    if not isinstance(key, Ed25519PrivateKey):
        raise ConfigError(f"signing key {p} is not an Ed25519 key")
    return SigningKey(key_id=key_id(key.public_key()), private=key)


def load_trusted_keys(path: Path) -> dict[str, Ed25519PublicKey]:
    """key id -> public key from a JSON file ``{"keys": [{key_id, public_key}, …]}``."""
    try:
        data = loads_json(Path(path).read_bytes())
    except FileNotFoundError:
        raise ConfigError(f"trusted keys file {path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError, OSError):
        raise ConfigError(f"trusted keys file {path} is not JSON") from None
    keys = data.get("keys") if isinstance(data, dict) else None
    if not isinstance(keys, list) or not keys:
        raise ConfigError(f'trusted keys file {path} must hold {{"keys": [{{"key_id", "public_key"}}, …]}}')
    out: dict[str, Ed25519PublicKey] = {}
    for i, rec in enumerate(keys):
        if not isinstance(rec, dict) or not isinstance(rec.get("public_key"), str):
            raise ConfigError(f"trusted keys file {path}: entry {i} has no public_key string")
        try:
            pub = Ed25519PublicKey.from_public_bytes(base64.b64decode(rec["public_key"], validate=True))
        except (ValueError, TypeError):
            raise ConfigError(f"trusted keys file {path}: entry {i} is not an Ed25519 public key") from None
        kid = key_id(pub)
        if rec.get("key_id") not in (None, kid):
            raise ConfigError(f"trusted keys file {path}: entry {i} says key id {rec.get('key_id')!r}, "
                              f"its key is {kid}")
        out[kid] = pub
    return out


def write_trusted_keys(path: Path, records: list[dict[str, str]]) -> None:
    atomic_write_json(Path(path), {"keys": sorted(records, key=lambda r: r["key_id"])})


def statement(**fields: Any) -> dict[str, Any]:
    """The signed statement: exactly :data:`STATEMENT_FIELDS`, nothing more or less."""
    return _exactly(STATEMENT_FIELDS, fields)


def legacy_statement(**fields: Any) -> dict[str, Any]:
    """A statement/1 (exactly :data:`LEGACY_STATEMENT_FIELDS`), to verify signatures made before /2."""
    return _exactly(LEGACY_STATEMENT_FIELDS, fields)


def attempt_statement(**fields: Any) -> dict[str, Any]:
    """An attempt entry's signed statement: exactly :data:`ATTEMPT_STATEMENT_FIELDS`."""
    return _exactly(ATTEMPT_STATEMENT_FIELDS, fields)


def _exactly(names: tuple[str, ...], fields: Mapping[str, Any]) -> dict[str, Any]:
    missing = [f for f in names if f not in fields]
    extra = [f for f in fields if f not in names]
    if missing or extra:
        raise ValueError(f"statement fields: missing {missing}, unexpected {extra}")
    return {f: fields[f] for f in names}


def statement_format(stmt: Mapping[str, Any]) -> str:
    """Which statement format ``stmt`` is (by its fields: no two formats share a field set)."""
    for fmt, names in _FIELDS.items():
        if set(stmt) == set(names):
            return fmt
    raise ValueError(f"not a signed statement: fields {sorted(stmt)}")


def unauthenticated(stmt: Mapping[str, Any]) -> tuple[str, ...]:
    """The fields a reader acts on that a signature of ``stmt`` does not cover."""
    return LEGACY_UNSIGNED if statement_format(stmt) == LEGACY_STATEMENT_FORMAT else ()


def verify(stmt: Mapping[str, Any], signature: Any, trusted: Mapping[str, Ed25519PublicKey]) -> str:
    """The signer's key id when ``signature`` is a valid signature of ``stmt`` by a trusted key."""
    if not isinstance(signature, dict):
        raise IntegrityError("the decision is unsigned")
    kid = signature.get("key_id")
    if signature.get("algorithm") != ALGORITHM or not isinstance(kid, str):
        raise IntegrityError(
            f"the decision's signature is malformed (algorithm {signature.get('algorithm')!r})"
        )
    if kid not in trusted:
        raise IntegrityError(f"the decision is signed by {kid}, which is not a trusted key")
    try:
        raw = base64.b64decode(str(signature.get("signature", "")), validate=True)
        trusted[kid].verify(raw, _message(stmt))
    except (InvalidSignature, ValueError):
        raise IntegrityError(f"the decision's signature by {kid} does not match its content") from None
    return kid


def _message(stmt: Mapping[str, Any]) -> bytes:
    fmt = statement_format(stmt)
    ordered = _exactly(_FIELDS[fmt], stmt)
    return _PREFIX[fmt] + canonical_json(ordered)
