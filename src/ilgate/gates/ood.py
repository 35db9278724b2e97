"""How far out of the training distribution an observed state is (the shadow gate's OOD score).

The score of a state is its RMS distance, in train-std units, to the nearest train-split frame,
divided by the 95th percentile of the same distance for held-out frames (the val split; train
frames against the other train episodes when there is no val split). 1.0 is as far as a typical
held-out frame's tail.
"""

from __future__ import annotations

import numpy as np


class OodScorer:
    """Nearest-train-frame distance of observed states, in units of a held-out reference tail."""

    def __init__(self, train: np.ndarray, train_episode: np.ndarray, mean: np.ndarray, std: np.ndarray,
                 held: np.ndarray | None, limit: int):
        self.mean, self.std = mean, std
        pick = np.linspace(0, len(train) - 1, min(limit, len(train))).round().astype(int)
        self.train = self._z(train[pick])  # (N, D)
        self.episode = train_episode[pick]  # (N,)
        if held is not None and len(held):
            ref = self._nn(self._z(held))
            self.reference_source = "val split"
        else:
            ref = self._nn(self.train, exclude_episode=self.episode)
            self.reference_source = "train frames against the other train episodes (no val split)"
        finite = ref[np.isfinite(ref)]
        self.reference = float(np.percentile(finite, 95)) if len(finite) else 1.0
        self.reference = self.reference if self.reference > 0 else 1.0

    def _z(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def _nn(self, z: np.ndarray, exclude_episode: np.ndarray | None = None) -> np.ndarray:
        out = np.empty(len(z))
        for i in range(0, len(z), 256):  # (b, N) distance blocks keep memory flat
            block = z[i:i + 256]
            d2 = ((block[:, None, :] - self.train[None, :, :]) ** 2).mean(-1)  # (b, N) mean square
            if exclude_episode is not None:
                d2[exclude_episode[i:i + 256, None] == self.episode[None, :]] = np.inf
            out[i:i + 256] = np.sqrt(d2.min(1))
        return out

    def score(self, states: np.ndarray) -> np.ndarray:
        return self._nn(self._z(states)) / self.reference  # (T,)
