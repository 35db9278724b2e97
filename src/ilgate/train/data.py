"""How the training loop walks a split's frames: a seeded, stateless sampler and the val subset.

The frames themselves come from :func:`ilgate.release.frames.read_frames` (the one reader);
each policy turns them into its samples (`TrainablePolicy.batches`).
"""

from __future__ import annotations

import numpy as np
import torch

from ilgate.errors import DatasetError


class EpochSampler:
    """Seeded, stateless sampler: the batch of step s depends only on (seed, s).

    Each epoch is a fresh permutation of the split's frames drawn from numpy's SeedSequence
    [seed, epoch]; the last incomplete batch of an epoch is dropped. Being a function of the step,
    it needs no state to resume.
    """

    def __init__(self, n: int, batch_size: int, seed: int):
        if n < 1:
            raise DatasetError("the train split has no frames")
        self.n, self.seed = n, seed
        self.batch_size = min(batch_size, n)
        self.per_epoch = n // self.batch_size
        self._epoch, self._perm = -1, np.empty(0, dtype=np.int64)

    def indices(self, step: int) -> torch.Tensor:
        epoch, pos = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self._perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
            self._epoch = epoch
        return torch.from_numpy(self._perm[pos * self.batch_size:(pos + 1) * self.batch_size])  # (B,)


def evenly_spaced(n: int, at_most: int) -> torch.Tensor:
    """A fixed, spread-out subset of range(n) (the validation frames)."""
    if n <= at_most:
        return torch.arange(n)
    return torch.from_numpy(np.linspace(0, n - 1, at_most).round().astype(np.int64))
