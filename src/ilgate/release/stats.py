"""Normalisation statistics over the train split only, accumulated one slice of frames at a time.

lerobot's ``meta/stats.json`` covers every episode, so a policy normalised with it has seen its
own test set; these statistics are computed from the frame data of train episodes alone.

Numerics: sums are taken in float64 of values shifted by the first train frame (so variance
does not cancel catastrophically when |mean| >> std), block by block in dataset order; numpy
reduces along axis 0 row by row, so the result does not depend on SIMD width or thread count. q01/q99 are exact up to
``QUANTILE_ROWS`` train frames; above that they use every k-th train frame (k recorded).
"""

from __future__ import annotations

import math

import numpy as np

from ilgate.hashing import canonical
from ilgate.release.manifest import FeatureStats, NormStats

STD_FLOOR = 1e-3  # below this a dimension is treated as constant (1 mm / 1 mrad / 0.001 action units)
QUANTILE_ROWS = 1 << 16  # beyond this many train frames q01/q99 come from a strided sample
QUANTILES = (0.01, 0.99)
BLOCK = 2048  # rows per block: a (BLOCK, D) float64 block stays in L2 for D up to ~64


def quantile_stride(n_train_frames: int) -> int:
    return max(1, math.ceil(n_train_frames / QUANTILE_ROWS))


class FeatureAccumulator:
    """Running count / shifted sums / min / max / strided sample of one (N, D) feature."""

    def __init__(self, dim: int, stride: int):
        self.dim, self.stride = dim, stride
        self.count = 0
        self.shift: np.ndarray | None = None  # (D,) float64, the first train frame
        self.s1 = np.zeros(dim, np.float64)
        self.s2 = np.zeros(dim, np.float64)
        self.lo = np.full(dim, np.inf, np.float64)
        self.hi = np.full(dim, -np.inf, np.float64)
        self.samples: list[np.ndarray] = []

    def add(self, x: np.ndarray, rows: np.ndarray | None = None) -> None:
        """x: (n, D) frames in dataset order; rows: (n,) bool, the train ones (None = all).

        Works through cache-sized blocks so that each value is read from memory once.
        """
        buf = np.empty((BLOCK, self.dim), np.float64)
        for a in range(0, len(x), BLOCK):
            blk = x[a:a + BLOCK] if rows is None else x[a:a + BLOCK][rows[a:a + BLOCK]]  # (b, D)
            if not len(blk):
                continue
            if self.shift is None:
                self.shift = blk[0].astype(np.float64)
            d = np.subtract(blk, self.shift, out=buf[:len(blk)])  # (b, D) float64
            self.s1 += np.add.reduce(d, axis=0)
            np.multiply(d, d, out=d)
            self.s2 += np.add.reduce(d, axis=0)
            np.minimum(self.lo, np.minimum.reduce(blk, axis=0), out=self.lo)
            np.maximum(self.hi, np.maximum.reduce(blk, axis=0), out=self.hi)
            first = (-self.count) % self.stride  # every stride-th frame of the whole train split
            self.samples.append(np.array(blk[first::self.stride], np.float64))
            self.count += len(blk)

    def result(self, std_floor: float) -> dict:
        n = self.count
        m1 = self.s1 / n
        var = np.maximum(self.s2 / n - m1 * m1, 0.0)
        sample = np.concatenate(self.samples)  # (n / stride, D)
        q = np.quantile(sample, QUANTILES, axis=0)  # (2, D)
        return {"mean": (self.shift + m1).tolist(),
                "std": np.maximum(np.sqrt(var), std_floor).tolist(),
                "min": self.lo.tolist(), "max": self.hi.tolist(),
                "q01": q[0].tolist(), "q99": q[1].tolist(), "count": n}


def finish(accumulators: dict[str, FeatureAccumulator], stride: int, std_floor: float = STD_FLOOR) -> NormStats:
    """Frozen statistics; values pass through the canonical float form first so that the
    manifest in memory, the manifest on disk and its digest all hold the same numbers."""
    features = canonical({name: acc.result(std_floor) for name, acc in sorted(accumulators.items())})
    return NormStats(std_floor=std_floor, quantile_stride=stride,
                     features={k: FeatureStats(**v) for k, v in features.items()},
                     digest=NormStats.compute_digest(features, std_floor, stride))
