"""collect on two workers writes the same dataset bytes as on one (episodes written in order)."""

from __future__ import annotations

import hashlib

import pytest

from ilgate.parallel import Parallel
from ilgate.sim.collect import collect

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def _digests(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_dataset_is_the_same_bytes_on_one_worker_and_on_two(tmp_path):
    one = collect("lift", 3, 11, tmp_path / "one", progress=False, noise=0.05)
    two = collect("lift", 3, 11, tmp_path / "two", progress=False, noise=0.05, parallel=Parallel(workers=2))
    assert {k: v for k, v in one.items() if k not in ("out", "wall_s", "frames_per_s")} == \
        {k: v for k, v in two.items() if k not in ("out", "wall_s", "frames_per_s")}
    a, b = _digests(tmp_path / "one"), _digests(tmp_path / "two")
    assert a and a == b
