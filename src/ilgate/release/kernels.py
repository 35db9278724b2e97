"""Compiled loops of the freeze's fast path (numba, ``nogil``: they run beside hashing threads).

Two kinds:

- Parquet's RLE / bit-packed hybrid streams (definition and repetition levels, dictionary
  indices), which numpy cannot walk without expanding every value to a byte first.
- The train-only statistics of a (rows, D) slice, fused into one pass. They must equal
  :meth:`ilgate.release.stats.FeatureAccumulator.add_reference` bit for bit (the release id
  hashes them), so they repeat its order of operations exactly: ``float64(x) - shift``, sums
  of the shifted values and of their squares taken row by row from +0.0 within each
  ``BLOCK`` of file rows and then added to the running totals, ``min``/``max`` keeping the
  later of two equal values (numpy's ``minimum``/``maximum`` return their second argument on a
  tie, which decides -0.0 against +0.0), and every ``stride``-th train frame of the release
  sampled for the quantiles. numpy sums a (b, D) block row by row only for D >= 2 (a (b, 1)
  block is summed pairwise), so the D = 1 features stay on the reference path.

No fastmath anywhere: that would let LLVM reorder the sums.

numba is imported, and the kernels compiled (or loaded from numba's on-disk cache), by
:func:`load`, on a freeze's first use: nothing else that imports the release package pays for it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

BLOCK = 2048  # rows per block of the statistics: a (BLOCK, D) float64 block stays in L2 for D up to ~64
_KERNELS: dict[str, Callable] = {}  # name -> Python function, in definition order (callees first)
_loaded = False


def _kernel(fn: Callable) -> Callable:
    _KERNELS[fn.__name__] = fn
    return fn


def load() -> None:
    """Replace every kernel by its compiled form (idempotent; the first call imports numba)."""
    global _loaded
    if _loaded:
        return
    import numba  # heavy, and only the fast path needs it

    for name, fn in _KERNELS.items():
        globals()[name] = numba.njit(nogil=True, cache=True)(fn)
    _loaded = True


@_kernel
def _varint(buf, pos, stop):
    """(value, next position); position -1 when the stream ends inside the varint."""
    out = 0
    shift = 0
    while pos < stop and shift < 64:
        b = buf[pos]
        pos += 1
        out |= (b & 0x7F) << shift
        if b < 0x80:
            return out, pos
        shift += 7
    return 0, -1


@_kernel
def _bits(buf, byte0, k, width, stop):
    """The k-th ``width``-bit value (width <= 32) of a bit-packed run at ``byte0`` (LSB first)."""
    bit = k * width
    at = byte0 + (bit >> 3)
    if at + 5 <= stop:  # the usual case: one fixed 5-byte window covers 7 + 32 bits
        v = (np.int64(buf[at]) | (np.int64(buf[at + 1]) << 8) | (np.int64(buf[at + 2]) << 16)
             | (np.int64(buf[at + 3]) << 24) | (np.int64(buf[at + 4]) << 32))
    else:
        v = 0
        for t in range(min(5, stop - at)):
            v |= np.int64(buf[at + t]) << (8 * t)
    return (v >> (bit & 7)) & ((1 << width) - 1)


@_kernel
def _expected(level, period, g):
    return level if period == 0 else (0 if g % period == 0 else 1)


@_kernel
def levels_match(buf, pos, stop, width, n, level, period, offset):
    """True when the hybrid stream ``buf[pos:stop]`` holds ``n`` levels and each is as expected.

    period == 0: every level equals ``level`` (definition levels at their maximum: no nulls).
    period > 0: repetition levels of rows of ``period`` values: 0 where (offset + i) % period == 0,
    else 1 (every row holds exactly ``period`` values; ``offset`` = values before this page).
    Whole groups of 8 bit-packed levels are compared a byte at a time with the bytes they must be.
    """
    if width < 1 or width > 8:
        return False
    nbytes = (width + 7) >> 3
    packed = np.zeros(max(period, width), np.uint8)  # the expected bytes of 8 packed levels
    if period == 0:
        word = 0
        for t in range(8):
            word |= level << (t * width)
        for k in range(width):
            packed[k] = (word >> (8 * k)) & 0xFF
    elif width == 1:
        for r in range(period):  # 8 levels starting at a value whose row position is r
            byte = 0
            for t in range(8):
                if (r + t) % period != 0:
                    byte |= 1 << t
            packed[r] = byte
    i = 0
    while i < n:
        header, pos = _varint(buf, pos, stop)
        if pos < 0:
            return False
        if header & 1:  # bit-packed: (header >> 1) groups of 8 values
            count = (header >> 1) * 8
            size = (header >> 1) * width
            if pos + size > stop:
                return False
            m = min(count, n - i)
            done = 0
            if period == 0:
                done = (m // 8) * 8
                for k in range(done // 8 * width):
                    if buf[pos + k] != packed[k % width]:
                        return False
            elif width == 1:
                done = (m // 8) * 8
                r = (offset + i) % period
                for k in range(done // 8):
                    if buf[pos + k] != packed[r]:
                        return False
                    r += 8  # (r + 8) % period, without a division per byte
                    while r >= period:
                        r -= period
            for k in range(done, m):
                if _bits(buf, pos, k, width, stop) != _expected(level, period, offset + i + k):
                    return False
            pos += size
        else:  # run: (header >> 1) copies of one value
            count = header >> 1
            if count == 0 or pos + nbytes > stop:
                return False
            v = 0
            for t in range(nbytes):
                v |= np.int64(buf[pos + t]) << (8 * t)
            pos += nbytes
            m = min(count, n - i)
            if period == 0:
                if v != level:
                    return False
            else:
                g = offset + i  # values [g, g + m): zeros exactly at multiples of period
                first = (-g) % period  # distance to the first row start at or after g
                if v == 0:
                    if period != 1 and not (m == 1 and first == 0):
                        return False
                elif v == 1:
                    if period == 1 or first < m:
                        return False
                else:
                    return False
        i += count
    return True


@_kernel
def dictionary_values(buf, pos, stop, width, n, dictionary, out):
    """Decode ``n`` dictionary indices of bit width ``width`` and look them up into ``out``.

    False if the stream is malformed or an index is outside the dictionary.
    """
    if width > 32:
        return False
    i = 0
    size_of_value = (width + 7) >> 3
    limit = dictionary.size
    while i < n:
        header, pos = _varint(buf, pos, stop)
        if pos < 0:
            return False
        if header & 1:
            count = (header >> 1) * 8
            size = (header >> 1) * width
            if pos + size > stop:
                return False
            m = min(count, n - i)
            acc = np.int64(0)  # a little-endian bit reader over the run's bytes
            nbits = 0
            p = pos
            mask = (np.int64(1) << width) - 1
            for k in range(m):
                while nbits < width:
                    acc |= np.int64(buf[p]) << nbits
                    p += 1
                    nbits += 8
                v = acc & mask
                acc >>= width
                nbits -= width
                if v >= limit:
                    return False
                out[i + k] = dictionary[v]
            pos += size
        else:
            count = header >> 1
            if count == 0 or pos + size_of_value > stop:
                return False
            v = 0
            for t in range(size_of_value):
                v |= np.int64(buf[pos + t]) << (8 * t)
            pos += size_of_value
            if v >= limit:
                return False
            m = min(count, n - i)
            for k in range(m):
                out[i + k] = dictionary[v]
        i += count
    return True


# Slots of FeatureAccumulator.counters, the int64 array the accumulation kernel reads and updates.
COUNT, BLOCK_END, BLOCK_HAS_TRAIN, N_SAMPLES, HAS_SHIFT = range(5)


@_kernel
def _flush(s1, s2, bs1, bs2):
    """Add a finished block's sums to the totals; False when they are not finite (Inf/NaN in x)."""
    ok = True
    for j in range(s1.size):
        if not (np.isfinite(bs1[j]) and np.isfinite(bs2[j])):
            ok = False
        s1[j] += bs1[j]
        s2[j] += bs2[j]
        bs1[j] = 0.0
        bs2[j] = 0.0
    return ok


@_kernel
def accumulate(x, bits, exponent, train, row0, stride, counters, shift, s1, s2, bs1, bs2, lo, hi, samples):
    """Add rows ``row0 .. row0 + len(x) - 1`` of a file to one feature's statistics.

    x: (n, D) float32/float64; bits: x viewed as uint32/uint64; train: (n,) bool. Train rows feed
    the statistics (block sums bs1/bs2, totals s1/s2, lo/hi, samples); the other rows are only
    checked to be finite. Returns False when a value is Inf or NaN (the caller then re-reads the
    file on the reference path for the exact error), or when ``samples`` is full.
    """
    n, d = x.shape
    flat = bits.reshape(-1)  # (n * D,) for the finiteness check of runs of other rows
    count = counters[COUNT]
    block_end = counters[BLOCK_END]
    has_train = counters[BLOCK_HAS_TRAIN]
    n_samples = counters[N_SAMPLES]
    has_shift = counters[HAS_SHIFT]
    ok = True
    top = exponent ^ exponent  # 0 of the unsigned type (an int literal would widen it to int64)
    r = 0
    while r < n:
        if not train[r]:  # a run of val/test/excluded rows: only finite, checked flat (vectorised)
            r2 = r + 1
            while r2 < n and not train[r2]:
                r2 += 1
            for t in range(r * d, r2 * d):
                top = max(top, flat[t] & exponent)
            r = r2
            continue
        row = row0 + r
        if row >= block_end:
            if has_train:
                ok &= _flush(s1, s2, bs1, bs2)
                has_train = 0
            block_end = (row // BLOCK + 1) * BLOCK
        if not has_shift:
            for j in range(d):
                shift[j] = np.float64(x[r, j])
            has_shift = 1
        if count % stride == 0:
            if n_samples >= samples.shape[0]:
                return False
            for j in range(d):
                samples[n_samples, j] = np.float64(x[r, j])
            n_samples += 1
        count += 1
        has_train = 1
        for j in range(d):
            v = np.float64(x[r, j])
            dv = v - shift[j]
            bs1[j] += dv
            bs2[j] += dv * dv
            m = lo[j]
            lo[j] = m if m < v else v
            m = hi[j]
            hi[j] = m if m > v else v
        r += 1
    counters[COUNT] = count
    counters[BLOCK_END] = block_end
    counters[BLOCK_HAS_TRAIN] = has_train
    counters[N_SAMPLES] = n_samples
    counters[HAS_SHIFT] = has_shift
    return ok and top != exponent


@_kernel
def end_file(counters, s1, s2, bs1, bs2):
    """Close a file's last block; the next file starts a block at its row 0."""
    ok = True
    if counters[BLOCK_HAS_TRAIN]:
        ok = _flush(s1, s2, bs1, bs2)
    counters[BLOCK_HAS_TRAIN] = 0
    counters[BLOCK_END] = BLOCK
    return ok
