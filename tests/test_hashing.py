"""ilgate.hashing: the canonical form every id and digest is computed from.

A change here changes every release, processor, checkpoint and run id, so the known values
below are fixed by hand; if one of them fails, the change is a format change, not a fix.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from ilgate.errors import IlgateError
from ilgate.hashing import (
    canonical,
    canonical_json,
    digest,
    digest_without,
    file_sha256,
    pretty_json,
    short_id,
)
from ilgate.verdicts import Frozen

RECORD = {"release": "rel-x", "values": [0.1, 0.2, 0.1 + 0.2], "n": 3}
RECORD_JSON = b'{"n":3,"release":"rel-x","values":[0.1,0.2,0.3]}'
RECORD_DIGEST = "bb238fc7f598732c5fc895011e49f946132d06765ff308dff313d789bd7961a7"


def test_canonical_json_sorts_keys_without_whitespace():
    assert canonical_json({"b": 1, "a": {"d": None, "c": True}}) == b'{"a":{"c":true,"d":null},"b":1}'


def test_floats_are_written_with_12_significant_digits():
    assert canonical_json([0.1 + 0.2, 1 / 3, 1.0, 1e-20, -2.5]) == b"[0.3,0.333333333333,1.0,1e-20,-2.5]"
    assert canonical(np.float32(0.1)) == 0.10000000149  # float32's own value, rounded
    assert canonical(2**60) == 2**60  # integers are never rounded


def test_non_ascii_is_written_as_utf8():
    assert canonical_json({"é": "ü"}) == '{"é":"ü"}'.encode("utf-8")


def test_numpy_and_pydantic_values_take_their_json_form():
    class Card(Frozen):
        name: str
        gains: list[float]

    assert canonical({"a": np.arange(3), "card": Card(name="x", gains=[0.5])}) == \
        {"a": [0, 1, 2], "card": {"name": "x", "gains": [0.5]}}


@pytest.mark.parametrize("value", [float("nan"), float("inf"), [1.0, -float("inf")]])
def test_non_finite_floats_are_refused(value):
    with pytest.raises(IlgateError, match="non-finite"):
        digest(value)


def test_unhashable_types_are_refused():
    with pytest.raises(IlgateError, match="type set"):
        digest({"a": {1, 2}})


def test_digest_has_a_known_value():
    assert canonical_json(RECORD) == RECORD_JSON
    assert digest(RECORD) == hashlib.sha256(RECORD_JSON).hexdigest() == RECORD_DIGEST


def test_digest_ignores_key_order_and_float_noise():
    assert digest({"n": 3, "values": [0.1, 0.2, 0.3], "release": "rel-x"}) == RECORD_DIGEST
    assert digest({**RECORD, "n": 4}) != RECORD_DIGEST


def test_pretty_json_is_canonical_and_indented():
    assert pretty_json({"b": 1.0, "a": 0.1 + 0.2}) == b'{\n  "a": 0.3,\n  "b": 1.0\n}\n'


def test_digest_without_leaves_out_the_digest_field():
    record = {**RECORD, "digest": "anything"}
    assert digest_without(record) == RECORD_DIGEST
    assert digest_without(RECORD) == RECORD_DIGEST  # absent field: the plain digest


def test_digest_without_named_fields():
    record = {**RECORD, "release_id": "rel-0", "unhashed": {"wall_s": 1.5}}
    assert digest_without(record, "release_id", "unhashed") == RECORD_DIGEST
    assert digest_without(record, "release_id") != RECORD_DIGEST


def test_a_self_digested_record_verifies_and_detects_an_edit():
    record = {**RECORD, "digest": digest(RECORD)}
    assert digest_without(record) == record["digest"]
    assert digest_without({**record, "n": 5}) != record["digest"]


def test_digest_without_refuses_a_non_object():
    with pytest.raises(IlgateError, match="must be a JSON object, got list"):
        digest_without([1, 2])


def test_file_sha256_matches_hashlib(tmp_path):
    path = tmp_path / "blob"
    path.write_bytes(b"abc")
    assert file_sha256(path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    big = bytes(range(256)) * 10_000  # > one 1 MiB read
    path.write_bytes(big)
    assert file_sha256(path) == hashlib.sha256(big).hexdigest()


def test_short_id():
    assert short_id("rel", RECORD_DIGEST) == "rel-bb238fc7f598732c"
    assert short_id("run", RECORD_DIGEST, length=8) == "run-bb238fc7"


def test_a_non_finite_float_is_refused_with_where_it_is():
    import pytest as _pytest

    from ilgate.errors import IlgateError
    from ilgate.hashing import canonical

    with _pytest.raises(IlgateError, match=r"cannot hash a non-finite float: nan at gates\[1\]\.bound"):
        canonical({"gates": [{"bound": 1.0}, {"bound": float("nan")}]})
