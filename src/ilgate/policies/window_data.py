"""Observation windows for the window rungs (`window_bc`, `latent_forecast`).

Everything here works on arrays that are *already normalised* (the processor's job). For each
frame t of an episode a sample holds

- the window o_{t-W+1..t}, oldest first, the current frame last. Positions before the episode
  start repeat the episode's first observation and are flagged in `pad_mask` (True = padding),
  so one array serves both pad modes: "first" reads the repeated frames, "short" masks them;
- the next window o_{t-W+2..t+1}, the target of the latent forecast. At an episode's last frame
  there is no o_{t+1}: the next window repeats the current one and `next_valid` is False;
- the action a_t.

A window never crosses an episode boundary: indices are clipped to the episode's own start and
the next window is never taken past its own end.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ilgate.errors import ConfigError, DatasetError

# Batch keys, shared by the dataset (which writes them) and the models (which read them).
OBS_WINDOW = "obs_window"  # (B, W, D) float32
PAD_MASK = "pad_mask"  # (B, W) bool, True where the position precedes the episode start
NEXT_OBS_WINDOW = "next_obs_window"  # (B, W, D) the window shifted by one frame
NEXT_PAD_MASK = "next_pad_mask"  # (B, W) bool
NEXT_VALID = "next_valid"  # (B,) bool, False at an episode's last frame (no o_{t+1})
ACTION = "action"  # (B, A) float32, a_t
EPISODE = "episode"  # (B,) int64, index into the episode list (for checks and analysis)
FRAME = "frame"  # (B,) int64, t within the episode

# (obs (T, D), actions (T, A)) per episode, normalised.
Episode = tuple[np.ndarray, np.ndarray]


def window_indices(starts: np.ndarray, lengths: np.ndarray, n_obs_steps: int) -> dict[str, np.ndarray]:
    """Row indices into the concatenated episodes for every frame's window and next window.

    starts, lengths: (E,) first row and length of each episode in the concatenation.
    """
    n = int(lengths.sum())
    episode = np.repeat(np.arange(len(lengths)), lengths)  # (N,)
    row = np.arange(n)  # (N,)
    start = starts[episode]  # (N,)
    end = start + lengths[episode]  # (N,) one past the episode's last row
    offsets = np.arange(n_obs_steps) - (n_obs_steps - 1)  # (W,) e.g. [-3, -2, -1, 0]
    wanted = row[:, None] + offsets[None, :]  # (N, W)
    has_next = row + 1 < end  # (N,)
    next_row = np.where(has_next, row + 1, row)  # (N,) the last frame re-uses its own window
    next_wanted = next_row[:, None] + offsets[None, :]  # (N, W)
    return {
        "index": np.maximum(wanted, start[:, None]),
        "pad_mask": wanted < start[:, None],
        "next_index": np.maximum(next_wanted, start[:, None]),
        "next_pad_mask": next_wanted < start[:, None],
        "next_valid": has_next,
        "episode": episode,
        "frame": row - start,
    }


def window_from_history(history: np.ndarray, n_obs_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The window for the newest frame of an episode's observations so far (inference side).

    history: (t+1, D), oldest first. Returns window (W, D) and pad_mask (W,), padded exactly as
    the training windows are, so a closed-loop policy sees what it was trained on.
    """
    history = np.asarray(history, dtype=np.float32)
    if history.ndim != 2 or len(history) == 0:
        raise DatasetError(f"history must be a non-empty (T, D) array, got shape {history.shape}")
    got = min(len(history), n_obs_steps)
    window = np.concatenate([np.repeat(history[:1], n_obs_steps - got, axis=0), history[-got:]])  # (W, D)
    pad_mask = np.arange(n_obs_steps) < n_obs_steps - got  # (W,)
    return window, pad_mask


class WindowDataset(Dataset):
    """One sample per frame of every episode; deterministic, no randomness inside.

    `batch(idx)` gathers many samples with one indexing op (what the training loop uses);
    `__getitem__` serves a torch DataLoader with the same keys, unbatched.
    """

    def __init__(self, episodes: Sequence[Episode], n_obs_steps: int):
        if n_obs_steps < 1:
            raise ConfigError(f"n_obs_steps must be >= 1, got {n_obs_steps}")
        if len(episodes) == 0:
            raise DatasetError("no episodes to build windows from")
        obs, actions = [], []
        for i, (o, a) in enumerate(episodes):
            o, a = np.asarray(o, dtype=np.float32), np.asarray(a, dtype=np.float32)
            if o.ndim != 2 or a.ndim != 2 or len(o) != len(a) or len(o) == 0:
                raise DatasetError(
                    f"episode {i}: obs (T, D) and actions (T, A) must share T >= 1, got {o.shape} and "
                    f"{a.shape}"
                )
            if obs and (o.shape[1] != obs[0].shape[1] or a.shape[1] != actions[0].shape[1]):
                raise DatasetError(
                    f"episode {i}: obs/action dims {o.shape[1]}/{a.shape[1]} differ from episode 0's "
                    f"{obs[0].shape[1]}/{actions[0].shape[1]}"
                )
            if not (np.isfinite(o).all() and np.isfinite(a).all()):
                raise DatasetError(f"episode {i}: obs or actions hold NaN/Inf")
            obs.append(o)
            actions.append(a)
        lengths = np.array([len(o) for o in obs])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.n_obs_steps = n_obs_steps
        self.obs = torch.from_numpy(np.concatenate(obs))  # (N, D)
        self.actions = torch.from_numpy(np.concatenate(actions))  # (N, A)
        self._idx = {k: torch.from_numpy(v) for k, v in window_indices(starts, lengths, n_obs_steps).items()}

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    def __len__(self) -> int:
        return len(self.obs)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        ix = self._idx
        return {
            OBS_WINDOW: self.obs[ix["index"][idx]],  # (B, W, D)
            PAD_MASK: ix["pad_mask"][idx],  # (B, W)
            NEXT_OBS_WINDOW: self.obs[ix["next_index"][idx]],  # (B, W, D)
            NEXT_PAD_MASK: ix["next_pad_mask"][idx],  # (B, W)
            NEXT_VALID: ix["next_valid"][idx],  # (B,)
            ACTION: self.actions[idx],  # (B, A)
            EPISODE: ix["episode"][idx],  # (B,)
            FRAME: ix["frame"][idx],  # (B,)
        }

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.batch(torch.tensor([i])).items()}

