"""The freeze's two scan paths agree: the page reader + kernel (fast) and pyarrow + numpy (reference).

The release id hashes the statistics, so "agree" means bit for bit: the same release id from
either path, over the parquet layouts writers produce (codecs, dictionary or plain, data pages
v1 and v2, several row groups, variable-length lists, float64), and the fast path really taken
where it should be. A file the fast path cannot prove clean falls back, with the same result.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from release_helpers import DATA

from ilgate.release import kernels, scan
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.stats import FeatureAccumulator
from ilgate.workspace import init_workspace

EXPONENT = {np.float32: np.uint32(0x7F800000), np.float64: np.uint64(0x7FF0000000000000)}
UNSIGNED = {np.float32: np.uint32, np.float64: np.uint64}


@pytest.fixture
def paths(monkeypatch):
    """Counts the files each path read; ``force_reference()`` turns the fast path off."""
    taken = {"reference": 0}
    reference = scan._scan_reference

    def counted(*args, **kwargs):
        taken["reference"] += 1
        return reference(*args, **kwargs)

    monkeypatch.setattr(scan, "_scan_reference", counted)

    def force_reference():
        def refuse(*args, **kwargs):
            raise scan.NotFast("forced by the test")

        monkeypatch.setattr(scan, "_scan_fast", refuse)

    taken["force_reference"] = force_reference
    return taken


def _freeze(tmp_path, name, source, jobs=1):
    return freeze_dataset(init_workspace(tmp_path / name), source, FreezeOptions(jobs=jobs))


def _rewrite(path, **write_options):
    table = pq.read_table(path)
    pq.write_table(table, path, **write_options)


def _with_types(path, **types):
    table = pq.read_table(path)
    for key, typ in types.items():
        i = table.column_names.index(key)
        table = table.set_column(i, pa.field(key, typ), table.column(key).cast(typ))
    pq.write_table(table.replace_schema_metadata(pq.read_schema(path).metadata), path)


LAYOUTS = {
    "lerobot's own": {},
    "zstd, no dictionary": {"compression": "zstd", "use_dictionary": False},
    "uncompressed": {"compression": "none"},
    "gzip": {"compression": "gzip"},
    "data pages v2": {"data_page_version": "2.0"},
    "v2, uncompressed": {"data_page_version": "2.0", "compression": "none"},
    "many small pages and row groups": {"row_group_size": 7, "data_page_size": 64},
}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_both_paths_give_the_same_release(tmp_path, dataset, paths, layout):
    if LAYOUTS[layout]:
        _rewrite(dataset / DATA, **LAYOUTS[layout])
    fast = _freeze(tmp_path, "fast", dataset)
    assert paths["reference"] == 0, "the fast path fell back"
    paths["force_reference"]()
    reference = _freeze(tmp_path, "reference", dataset)
    assert paths["reference"] == 1
    assert fast.release_id == reference.release_id
    assert fast.stats == reference.stats


def test_variable_length_lists_and_float64(tmp_path, dataset, paths):
    _with_types(dataset / DATA, **{"observation.state": pa.list_(pa.float32()),
                                   "action": pa.list_(pa.float64()), "projection_active": pa.float64()})
    fast = _freeze(tmp_path, "fast", dataset)
    assert paths["reference"] == 0
    paths["force_reference"]()
    assert _freeze(tmp_path, "reference", dataset).release_id == fast.release_id


def test_threads_do_not_change_the_release(tmp_path, dataset):
    one, three = _freeze(tmp_path, "one", dataset, jobs=1), _freeze(tmp_path, "three", dataset, jobs=3)
    assert one.release_id == three.release_id


def test_a_file_the_fast_path_refuses_falls_back_to_the_same_release(tmp_path, dataset, paths, monkeypatch):
    """A null-free file whose levels are unusual (here: pretend they are not) gets the same id."""
    expected = _freeze(tmp_path, "fast", dataset).release_id
    real = kernels.levels_match

    def picky(buf, pos, stop, width, n, level, period, offset):
        return False if period == 7 else real(buf, pos, stop, width, n, level, period, offset)

    monkeypatch.setattr(kernels, "levels_match", picky)
    assert _freeze(tmp_path, "fallback", dataset).release_id == expected
    assert paths["reference"] == 1


def test_bytes_that_change_between_read_ahead_and_stream_fall_back(tmp_path, dataset, paths, monkeypatch):
    """The frame columns are read ahead; if the streamed bytes differ, the staged copy decides."""
    expected = _freeze(tmp_path, "fast", dataset).release_id
    real_pread = scan.os.pread

    def stale(fd, n, offset):
        data = bytearray(real_pread(fd, n, offset))
        if n > 64:  # a column chunk read ahead, not the footer's length
            data[-1] ^= 0xFF
        return bytes(data)

    monkeypatch.setattr(scan.os, "pread", stale)
    assert _freeze(tmp_path, "changed", dataset).release_id == expected
    assert paths["reference"] == 1


# ---- the kernel against numpy, bit for bit -----------------------------------------------------
def _accumulate_both(files, masks, dim, stride, dtype, rng):
    ref, ker = FeatureAccumulator(dim, stride), FeatureAccumulator(dim, stride)
    for x, m in zip(files, masks, strict=True):
        ref.add(x, None if m.all() else m)
        cuts = sorted(rng.choice(np.arange(1, len(x)), size=min(4, len(x) - 1), replace=False).tolist())
        for a, b in zip(
            [0, *cuts], [*cuts, len(x)], strict=True
        ):  # the kernel sees a file in page-sized slices
            part = x[a:b]
            assert ker.add_rows(part, part.view(UNSIGNED[dtype]), EXPONENT[dtype], m[a:b], a)
        assert ker.end_file()
    return ref.result(1e-3), ker.result(1e-3)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("signed_zeros", [False, True])
def test_kernel_statistics_equal_numpys_bit_for_bit(dtype, signed_zeros):
    rng = np.random.default_rng(7)
    for _ in range(12):
        dim = int(rng.choice([2, 3, 7, 14, 50]))
        files, masks = [], []
        for _ in range(int(rng.integers(1, 4))):
            n = int(rng.integers(2, 6000))
            # |mean| >> std in some dimensions (the shift matters), tiny and huge scales in others
            x = rng.standard_normal((n, dim)) * 10.0 ** rng.uniform(-3, 3, dim) + rng.uniform(-1e4, 1e4, dim)
            x = x.astype(dtype)
            if signed_zeros:  # min/max ties between -0.0 and +0.0: numpy keeps the later one
                x[rng.random((n, dim)) < 0.3] = 0.0
                x[rng.random((n, dim)) < 0.3] = -0.0
            files.append(x)
            masks.append(np.repeat(rng.random(n // 40 + 1) < 0.6, 40)[:n])  # episodes of 40 frames
        if not any(m.any() for m in masks):
            continue
        ref, ker = _accumulate_both(files, masks, dim, int(rng.choice([1, 3, 25])), dtype, rng)
        for key in ref:
            a, b = np.asarray(ref[key]), np.asarray(ker[key])
            assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b)), key


def test_kernel_reports_inf_and_nan_in_train_and_other_rows():
    x = np.ones((10, 3), np.float32)
    for row, train in ((2, True), (7, False)):
        for bad in (np.nan, np.inf):
            y = x.copy()
            y[row, 1] = bad
            mask = np.zeros(10, bool)
            mask[row] = train
            acc = FeatureAccumulator(3, 1)
            ok = acc.add_rows(y, y.view(np.uint32), EXPONENT[np.float32], mask, 0)
            assert not (ok and acc.end_file())
