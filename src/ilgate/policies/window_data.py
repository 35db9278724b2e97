"""Observation windows for the window rungs (`window_bc`, `latent_forecast`), and the window study.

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

import copy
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

    `batch(idx)` gathers many samples with one indexing op (what the training loops use);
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
                    f"episode {i}: obs (T, D) and actions (T, A) must share T >= 1, got {o.shape} and {a.shape}"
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


# --- The window study's core (seed 000, Table 2) -------------------------------------------

STUDY_STAGES = ("window_bc", "latent_forecast")


def _build(stage: str, n_obs_steps: int, obs_dim: int, action_dim: int, overrides: dict) -> torch.nn.Module:
    # Imported here, not at the top: both models import this module's batch keys.
    from ilgate.policies.latent_forecast import LatentForecast, LatentForecastConfig
    from ilgate.policies.window_bc import WindowBC, WindowBCConfig

    if stage not in STUDY_STAGES:
        raise ConfigError(f"the window study trains {', '.join(STUDY_STAGES)}; got stage {stage!r}")
    config_cls, model_cls = {
        "window_bc": (WindowBCConfig, WindowBC),
        "latent_forecast": (LatentForecastConfig, LatentForecast),
    }[stage]
    known = set(config_cls.model_fields)
    # window_bc ignores the latent-only knobs, so one override dict can serve both stages.
    fields = {k: v for k, v in overrides.items() if k in known}
    unknown = set(overrides) - known - set(LatentForecastConfig.model_fields)
    if unknown:
        raise ConfigError(f"unknown model fields for the window study: {sorted(unknown)}")
    cfg = config_cls(obs_dim=obs_dim, action_dim=action_dim, n_obs_steps=n_obs_steps, **fields)
    return model_cls(cfg)


@torch.no_grad()
def evaluate(model: torch.nn.Module, data: WindowDataset, batch_size: int = 1024) -> dict[str, float | None]:
    """Mean per-element MSE of each loss term over every frame of `data` (eval mode).

    The latent term is averaged over frames that have a next frame; terms a model does not have
    come back as None.
    """
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    counts: dict[str, float] = {}
    for lo in range(0, len(data), batch_size):
        batch = data.batch(torch.arange(lo, min(lo + batch_size, len(data))))
        _, terms = model.loss(batch)
        n_valid = float(batch[NEXT_VALID].sum())
        for name, value in terms.items():
            n = n_valid if name == "latent" else float(len(batch[ACTION]))
            sums[name] = sums.get(name, 0.0) + float(value) * n
            counts[name] = counts.get(name, 0.0) + n
    model.train(was_training)
    mean = {k: sums[k] / counts[k] if counts[k] > 0 else None for k in sums}
    return {f"{k}_mse": mean.get(k) for k in ("action", "latent", "recon")}


def train_and_score(
    stage: str,
    train_eps: Sequence[Episode],
    val_eps: Sequence[Episode],
    test_eps: Sequence[Episode],
    window: int,
    steps: int,
    seed: int,
    *,
    batch_size: int = 64,
    lr: float = 1e-3,
    eval_every: int | None = None,
    model: dict | None = None,
) -> dict:
    """Train one tiny model for a fixed number of Adam steps and score it on the test split.

    The reported model is the one with the lowest *val* action MSE among evaluations every
    `eval_every` steps (the seed's early stopping, without letting test choose anything).
    Returns test-set action/latent/recon MSE in normalised units (latent/recon are None for
    window_bc), the val score that selected it and the step it came from.
    """
    if steps < 1 or batch_size < 1:
        raise ConfigError(f"steps and batch_size must be >= 1, got {steps} and {batch_size}")
    train, val, test = (WindowDataset(eps, window) for eps in (train_eps, val_eps, test_eps))
    eval_every = eval_every or max(steps // 10, 1)
    # fork_rng: the study's seed decides init, dropout and sampling without touching the caller's RNG.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = _build(stage, window, train.obs_dim, train.action_dim, model or {})
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        gen = torch.Generator().manual_seed(seed)
        best = {"val_action_mse": float("inf"), "best_step": 0, "state": copy.deepcopy(net.state_dict())}
        net.train()
        for step in range(1, steps + 1):
            idx = torch.randint(len(train), (batch_size,), generator=gen)  # (B,)
            total, _ = net.loss(train.batch(idx))
            opt.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)  # seed 000 §4.1 clips at 1.0
            opt.step()
            if step % eval_every == 0 or step == steps:
                score = evaluate(net, val)["action_mse"]
                if score < best["val_action_mse"]:
                    best = {"val_action_mse": score, "best_step": step, "state": copy.deepcopy(net.state_dict())}
        net.load_state_dict(best["state"])
        scores = evaluate(net, test)
    return {
        "stage": stage,
        "n_obs_steps": window,
        "seed": seed,
        "steps": steps,
        "best_step": best["best_step"],
        "val_action_mse": best["val_action_mse"],
        **scores,
    }
