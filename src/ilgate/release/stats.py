"""Normalisation statistics over the train split only, accumulated one slice of frames at a time.

lerobot's ``meta/stats.json`` covers every episode, so a policy normalised with it has seen its
own test set; these statistics are computed from the frame data of train episodes alone.

Numerics: sums are taken in float64 of values shifted by the first train frame (so variance
does not cancel catastrophically when |mean| >> std); numpy reduces along axis 0 row by row,
so the result does not depend on SIMD width or thread count. q01/q99 are exact up to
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


def quantile_stride(n_train_frames: int) -> int:
    return max(1, math.ceil(n_train_frames / QUANTILE_ROWS))


class FeatureAccumulator:
    """Running count / shifted sums / min / max / strided sample of one (N, D) feature."""

    def __init__(self, dim: int, stride: int):
        self.dim, self.stride = dim, stride
        self.count = 0
        self.shift: np.ndarray | None = None  # (D,) the first train frame, in the data dtype
        self.s1 = np.zeros(dim, np.float64)
        self.s2 = np.zeros(dim, np.float64)
        self.lo = np.full(dim, np.inf, np.float64)
        self.hi = np.full(dim, -np.inf, np.float64)
        self.samples: list[np.ndarray] = []

    def add(self, x: np.ndarray) -> None:
        """x: (n, D) train frames, in dataset order."""
        if len(x) == 0:
            return
        if self.shift is None:
            self.shift = x[0].copy()
        d = x - self.shift  # (n, D) float32; exact for values near the shift
        self.s1 += np.add.reduce(d, axis=0, dtype=np.float64)
        d *= d
        self.s2 += np.add.reduce(d, axis=0, dtype=np.float64)
        np.minimum(self.lo, x.min(axis=0), out=self.lo)
        np.maximum(self.hi, x.max(axis=0), out=self.hi)
        first = (-self.count) % self.stride  # keep every stride-th frame of the whole train split
        self.samples.append(x[first::self.stride])
        self.count += len(x)

    def result(self, std_floor: float) -> dict:
        n = self.count
        m1 = self.s1 / n
        var = np.maximum(self.s2 / n - m1 * m1, 0.0)
        sample = np.concatenate(self.samples).astype(np.float64)  # (n / stride, D)
        q = np.quantile(sample, QUANTILES, axis=0)  # (2, D)
        return {"mean": (self.shift.astype(np.float64) + m1).tolist(),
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


def stats_of(arrays: dict[str, np.ndarray], std_floor: float = STD_FLOOR) -> NormStats:
    """Statistics of whole (N, D) arrays at once (tests and small callers)."""
    stride = quantile_stride(len(next(iter(arrays.values()))))
    accs = {}
    for name, x in arrays.items():
        x = np.asarray(x, np.float32).reshape(len(x), -1)
        accs[name] = FeatureAccumulator(x.shape[1], stride)
        accs[name].add(x)
    return finish(accs, stride, std_floor)
