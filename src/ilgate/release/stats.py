"""Normalisation statistics over the train split only, accumulated one slice of frames at a time.

lerobot's ``meta/stats.json`` covers every episode, so a policy normalised with it has seen its
own test set; these statistics are computed from the frame data of train episodes alone.

Numerics: sums are taken in float64 of values shifted by the first train frame (so variance
does not cancel catastrophically when |mean| >> std), block by block in dataset order (each
data file's rows in blocks of ``BLOCK``); numpy reduces a (b, D >= 2) block along axis 0 row by
row, so the result does not depend on SIMD width or thread count. q01/q99 are exact up to
``QUANTILE_ROWS`` train frames; above that they use every k-th train frame (k recorded).

Two ways to feed one accumulator, with bit-identical results (the release id hashes them; a
test compares them on random and adversarial data): :meth:`FeatureAccumulator.add` (numpy, a
whole file's rows at once: the reference, also used for D = 1 features, whose blocks numpy sums
pairwise) and :meth:`FeatureAccumulator.add_rows` + :meth:`end_file` (the compiled kernel in
:mod:`ilgate.release.kernels`, any slice of a file's rows at a time, for the page reader).
"""

from __future__ import annotations

import math

import numpy as np

from ilgate.hashing import canonical
from ilgate.release import kernels
from ilgate.release.kernels import BLOCK, BLOCK_END, COUNT, HAS_SHIFT, N_SAMPLES
from ilgate.release.manifest import FeatureStats, NormStats

STD_FLOOR = 1e-3  # below this a dimension is treated as constant (1 mm / 1 mrad / 0.001 action units)
QUANTILE_ROWS = 1 << 16  # beyond this many train frames q01/q99 come from a strided sample
QUANTILES = (0.01, 0.99)


def quantile_stride(n_train_frames: int) -> int:
    return max(1, math.ceil(n_train_frames / QUANTILE_ROWS))


class FeatureAccumulator:
    """Running count / shifted sums / min / max / strided sample of one (N, D) feature."""

    def __init__(self, dim: int, stride: int):
        self.dim, self.stride = dim, stride
        self.counters = np.zeros(5, np.int64)  # count, block end, block has train, samples, has shift
        self.counters[BLOCK_END] = BLOCK
        self.shift = np.zeros(dim, np.float64)  # the first train frame (once HAS_SHIFT)
        self.s1 = np.zeros(dim, np.float64)
        self.s2 = np.zeros(dim, np.float64)
        self.bs1 = np.zeros(dim, np.float64)  # the current block's sums (add_rows only)
        self.bs2 = np.zeros(dim, np.float64)
        self.lo = np.full(dim, np.inf, np.float64)
        self.hi = np.full(dim, -np.inf, np.float64)
        self.samples: list[np.ndarray] = []
        self._sample_buf = np.empty((0, dim), np.float64)  # add_rows' samples, counters[N_SAMPLES] of them

    @property
    def count(self) -> int:
        return int(self.counters[COUNT])

    # ---- the reference: numpy, one file's rows at a time ------------------------------------
    def add(self, x: np.ndarray, rows: np.ndarray | None = None) -> None:
        """x: (n, D) the rows of one data file in order; rows: (n,) bool, the train ones (None = all).

        Works through cache-sized blocks so that each value is read from memory once.
        """
        self._keep_samples()
        c = self.counters
        buf = np.empty((BLOCK, self.dim), np.float64)
        for a in range(0, len(x), BLOCK):
            blk = x[a:a + BLOCK] if rows is None else x[a:a + BLOCK][rows[a:a + BLOCK]]  # (b, D)
            if not len(blk):
                continue
            if not c[HAS_SHIFT]:
                self.shift[:] = blk[0]
                c[HAS_SHIFT] = 1
            d = np.subtract(blk, self.shift, out=buf[:len(blk)])  # (b, D) float64
            self.s1 += np.add.reduce(d, axis=0)
            np.multiply(d, d, out=d)
            self.s2 += np.add.reduce(d, axis=0)
            np.minimum(self.lo, np.minimum.reduce(blk, axis=0), out=self.lo)
            np.maximum(self.hi, np.maximum.reduce(blk, axis=0), out=self.hi)
            first = (-int(c[COUNT])) % self.stride  # every stride-th frame of the whole train split
            self.samples.append(np.array(blk[first::self.stride], np.float64))
            c[COUNT] += len(blk)

    # ---- the kernel: any slice of a file's rows ---------------------------------------------
    def add_rows(self, x: np.ndarray, bits: np.ndarray, exponent, train: np.ndarray, row0: int) -> bool:
        """Rows row0.. of the current file (x: (n, D) float32/64, bits: x as uint, train: (n,) bool).

        False when a value is not finite: the caller restores a snapshot and takes the reference
        path for the file. Call :meth:`end_file` after a file's last rows.
        """
        kernels.load()
        need = int(self.counters[N_SAMPLES]) + len(x) // self.stride + 2
        if need > len(self._sample_buf):
            self._keep_samples()
            self._sample_buf = np.empty((max(need, 4096), self.dim), np.float64)
        return kernels.accumulate(x, bits, exponent, train, row0, self.stride, self.counters, self.shift,
                                  self.s1, self.s2, self.bs1, self.bs2, self.lo, self.hi, self._sample_buf)

    def end_file(self) -> bool:
        kernels.load()
        return kernels.end_file(self.counters, self.s1, self.s2, self.bs1, self.bs2)

    def _keep_samples(self) -> None:
        n = int(self.counters[N_SAMPLES])
        if n:
            self.samples.append(self._sample_buf[:n].copy())
            self.counters[N_SAMPLES] = 0

    # ---- undo a file -------------------------------------------------------------------------
    def snapshot(self) -> tuple:
        self._keep_samples()
        return (self.counters.copy(), self.shift.copy(), self.s1.copy(), self.s2.copy(), self.lo.copy(),
                self.hi.copy(), len(self.samples))

    def restore(self, snap: tuple) -> None:
        counters, shift, s1, s2, lo, hi, n_samples = snap
        for mine, saved in ((self.counters, counters), (self.shift, shift), (self.s1, s1), (self.s2, s2),
                            (self.lo, lo), (self.hi, hi)):
            mine[:] = saved
        self.bs1[:] = 0.0
        self.bs2[:] = 0.0
        del self.samples[n_samples:]

    def result(self, std_floor: float) -> dict:
        self._keep_samples()
        n = self.count
        m1 = self.s1 / n
        var = np.maximum(self.s2 / n - m1 * m1, 0.0)
        sample = np.concatenate(self.samples)  # (n / stride, D)
        q = np.quantile(sample, QUANTILES, axis=0)  # (2, D)
        return {"mean": (self.shift + m1).tolist(),
                "std": np.maximum(np.sqrt(var), std_floor).tolist(),
                "min": self.lo.tolist(), "max": self.hi.tolist(),
                "q01": q[0].tolist(), "q99": q[1].tolist(), "count": n}


def finish(
    accumulators: dict[str, FeatureAccumulator], stride: int, std_floor: float = STD_FLOOR
) -> NormStats:
    """Frozen statistics; values pass through the canonical float form first so that the
    manifest in memory, the manifest on disk and its digest all hold the same numbers."""
    features = canonical({name: acc.result(std_floor) for name, acc in sorted(accumulators.items())})
    return NormStats(std_floor=std_floor, quantile_stride=stride,
                     features={k: FeatureStats(**v) for k, v in features.items()},
                     digest=NormStats.compute_digest(features, std_floor, stride))
