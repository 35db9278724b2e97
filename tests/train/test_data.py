"""The training loop's sampler and val subset (frames and chunks: tests/release/test_frames.py)."""

import torch

from ilgate.train.data import EpochSampler, evenly_spaced


def test_sampler_is_a_function_of_seed_and_step():
    a, b = EpochSampler(50, 8, seed=3), EpochSampler(50, 8, seed=3)
    steps = [0, 1, 5, 6, 7, 20, 3]  # out of order, across epochs: no hidden state
    assert all(torch.equal(a.indices(s), b.indices(s)) for s in steps)
    epoch0 = torch.cat([a.indices(s) for s in range(a.per_epoch)])
    assert len(set(epoch0.tolist())) == len(epoch0) == 48  # a permutation, last partial batch dropped
    assert not torch.equal(EpochSampler(50, 8, seed=4).indices(0), a.indices(0))


def test_evenly_spaced():
    assert evenly_spaced(5, 10).tolist() == [0, 1, 2, 3, 4]
    assert evenly_spaced(101, 3).tolist() == [0, 50, 100]
