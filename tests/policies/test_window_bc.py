"""window_bc and the windowing it shares with latent_forecast (tiny sizes, CPU)."""

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from torch.utils.data import DataLoader

from ilgate.errors import ConfigError, DatasetError, UsageError
from ilgate.policies.window_bc import WindowBC, WindowBCConfig
from ilgate.policies.window_data import (
    ACTION,
    EPISODE,
    FRAME,
    NEXT_OBS_WINDOW,
    NEXT_PAD_MASK,
    NEXT_VALID,
    OBS_WINDOW,
    PAD_MASK,
    WindowDataset,
    window_from_history,
)

from .windows import cell

D, A, W = 5, 3, 4
TINY = dict(d_model=16, n_layers=2, n_heads=2, dropout=0.0)


def make(pad_mode="first", n_obs_steps=W, seed=0):
    torch.manual_seed(seed)
    cfg = WindowBCConfig(obs_dim=D, action_dim=A, n_obs_steps=n_obs_steps, pad_mode=pad_mode, **TINY)
    return WindowBC(cfg).eval()


def tagged_episodes(lengths=(3, 7, 1, 5)):
    """obs[:, 0] = episode id, obs[:, 1] = frame: every window says where its rows came from."""
    eps = []
    for e, T in enumerate(lengths):
        obs = np.zeros((T, D), np.float32)
        obs[:, 0], obs[:, 1] = e, np.arange(T)
        obs[:, 2:] = np.random.default_rng(e).standard_normal((T, D - 2))
        eps.append((obs, np.stack([np.full(T, e), np.arange(T), np.arange(T) * 2.0], 1).astype(np.float32)))
    return eps


def lagged_task(n, rng, T=40, lag=2):
    """a_t = o_{t-lag}[:A] on iid observations: only a window longer than `lag` can predict it."""
    eps = []
    for _ in range(n):
        obs = rng.standard_normal((T, D)).astype(np.float32)
        eps.append((obs, obs[np.maximum(np.arange(T) - lag, 0), :A].copy()))
    return eps


# --- config ---------------------------------------------------------------------------------


def test_config_names_the_bad_value_and_is_frozen():
    with pytest.raises(ValidationError, match="d_model=10 and n_heads=4"):
        WindowBCConfig(obs_dim=D, action_dim=A, d_model=10, n_heads=4)
    with pytest.raises(ValidationError):
        WindowBCConfig(obs_dim=D, action_dim=A, chunk_size=3)
    with pytest.raises(ValidationError):
        WindowBCConfig(obs_dim=D, action_dim=A, pad_mode="zeros")
    cfg = WindowBCConfig(obs_dim=D, action_dim=A)
    with pytest.raises(ValidationError):
        cfg.n_obs_steps = 2


# --- windows --------------------------------------------------------------------------------


@pytest.mark.parametrize("n_obs_steps", [1, 3, 8])
def test_windows_never_cross_episode_boundaries(n_obs_steps):
    eps = tagged_episodes()
    ds = WindowDataset(eps, n_obs_steps)
    b = ds.batch(torch.arange(len(ds)))
    assert len(ds) == sum(len(o) for o, _ in eps)
    for i in range(len(ds)):
        e, t, T = int(b[EPISODE][i]), int(b[FRAME][i]), len(eps[int(b[EPISODE][i])][0])
        wanted = np.arange(t - n_obs_steps + 1, t + 1)  # frames o_{t-W+1..t}, some maybe before the start
        want = np.maximum(wanted, 0)
        assert (b[OBS_WINDOW][i, :, 0] == e).all()
        assert np.array_equal(b[OBS_WINDOW][i, :, 1].numpy(), want)
        assert np.array_equal(b[PAD_MASK][i].numpy(), wanted < 0)
        assert torch.equal(b[ACTION][i], torch.tensor([e, t, 2.0 * t]))
        assert (b[NEXT_OBS_WINDOW][i, :, 0] == e).all()
        assert bool(b[NEXT_VALID][i]) == (t + 1 < T)
        if t + 1 < T:
            assert np.array_equal(b[NEXT_OBS_WINDOW][i, :, 1].numpy(), np.maximum(wanted + 1, 0))
            assert np.array_equal(b[NEXT_PAD_MASK][i].numpy(), wanted + 1 < 0)


def test_history_window_matches_training_window_and_dataloader_agrees():
    eps = tagged_episodes()
    ds = WindowDataset(eps, W)
    b = ds.batch(torch.arange(len(ds)))
    obs1 = eps[1][0]
    for t in range(len(obs1)):
        window, pad = window_from_history(obs1[: t + 1], W)
        i = len(eps[0][0]) + t
        assert np.array_equal(window, b[OBS_WINDOW][i].numpy()) and np.array_equal(
            pad, b[PAD_MASK][i].numpy()
        )
    loaded = next(iter(DataLoader(ds, batch_size=len(ds), shuffle=False)))
    assert all(torch.equal(loaded[k], b[k]) for k in b)


def test_bad_episodes_are_refused():
    with pytest.raises(DatasetError, match=r"\(4, 5\) and \(3, 3\)"):
        WindowDataset([(np.zeros((4, D)), np.zeros((3, A)))], W)
    with pytest.raises(DatasetError, match="NaN"):
        WindowDataset([(np.full((4, D), np.nan), np.zeros((4, A)))], W)
    with pytest.raises(ConfigError, match="got 0"):
        WindowDataset([(np.zeros((4, D)), np.zeros((4, A)))], 0)


# --- model ----------------------------------------------------------------------------------


@pytest.mark.parametrize("pad_mode", ["first", "short"])
def test_shapes_and_loss(pad_mode):
    model = make(pad_mode)
    batch = WindowDataset(tagged_episodes(), W).batch(torch.arange(8))
    assert model.predict(batch[OBS_WINDOW], batch[PAD_MASK]).shape == (8, A)
    total, terms = model.loss(batch)
    assert set(terms) == {"action"} and torch.isfinite(total) and total.requires_grad
    with pytest.raises(ValueError, match=r"got \(8, 5, 5\)"):
        model.predict(torch.zeros(8, W + 1, D))


@pytest.mark.parametrize("pad_mode", ["first", "short"])
def test_causal_mask_is_causal(pad_mode):
    model = make(pad_mode)
    x = torch.randn(2, W, D)
    pad = torch.tensor([[False] * W, [True, False, False, False]])
    for k in range(W):
        y = x.clone()
        y[:, k] += 3.0
        a, b = model.encoder(x, pad), model.encoder(y, pad)  # (B, W, C)
        assert torch.allclose(a[:, :k], b[:, :k], atol=1e-6), f"token before {k} saw frame {k}"
        assert not torch.allclose(a[0, k:], b[0, k:])


def test_frames_before_the_window_do_not_matter():
    model = make()
    h1 = np.random.default_rng(0).standard_normal((10, D)).astype(np.float32)
    h2 = h1.copy()
    h2[: 10 - W] = 99.0
    outs = [model.predict(torch.from_numpy(window_from_history(h, W)[0])[None]) for h in (h1, h2)]
    assert torch.equal(*outs)


def test_pad_modes():
    first, short = make("first"), make("short")
    short.load_state_dict(first.state_dict())
    x = torch.randn(3, W, D)
    no_pad = torch.zeros(3, W, dtype=torch.bool)
    # Away from an episode start the two modes are the same model.
    assert torch.equal(first.predict(x, no_pad), short.predict(x, no_pad))
    # At a start, "short" ignores what fills the padded positions and equals feeding the shorter sequence.
    pad = torch.tensor([True, True, False, False]).expand(3, W)
    garbage = x.clone()
    garbage[:, :2] = 1e3
    ref = short.predict(x[:, 2:])
    assert torch.allclose(short.predict(x, pad), ref, atol=1e-5)
    assert torch.allclose(short.predict(garbage, pad), ref, atol=1e-5)
    all_pad_but_last = torch.tensor([True] * (W - 1) + [False]).expand(3, W)
    assert torch.isfinite(short.predict(x, all_pad_but_last)).all()
    # "first" reads the repeated first frame: it ignores the mask and sees W real frames.
    x_first = x.clone()
    x_first[:, :2] = x[:, 2:3]
    assert torch.equal(first.predict(x_first, pad), first.predict(x_first))
    # With W = 1 there is never padding: the modes agree on everything.
    one_f, one_s = make("first", 1), make("short", 1)
    one_s.load_state_dict(one_f.state_dict())
    assert torch.equal(one_f.predict(x[:, -1:]), one_s.predict(x[:, -1:]))


# --- a window-study cell: REGISTRY's window_bc through the training loop -------------------


def test_history_helps_when_the_action_needs_it_and_runs_are_deterministic():
    rng = np.random.default_rng(0)
    train, val, test = lagged_task(16, rng), lagged_task(4, rng), lagged_task(4, rng)
    kw = dict(steps=250, seed=0, model=dict(d_model=32, n_layers=1, n_heads=2, dropout=0.0))
    rng_before, threads_before = torch.get_rng_state(), torch.get_num_threads()
    w1 = cell("window_bc", train, val, test, window=1, **kw)
    # A cell leaves the caller's torch RNG and thread count as it found them.
    assert torch.equal(torch.get_rng_state(), rng_before) and torch.get_num_threads() == threads_before
    w4 = cell("window_bc", train, val, test, window=4, **kw)
    assert w4["action_mse"] < 0.3 < 0.8 < w1["action_mse"], (w1, w4)
    assert w4["latent_mse"] is None and w4["recon_mse"] is None
    assert 0 < w4["best_step"] <= 250 and w4["val_action_mse"] > 0
    assert cell("window_bc", train, val, test, window=4, **kw) == w4
    kw["seed"] = 1
    assert cell("window_bc", train, val, test, window=4, **kw)["action_mse"] != w4["action_mse"]


def test_study_refuses_unknown_stage_and_fields():
    eps = tagged_episodes()
    with pytest.raises(UsageError, match="stage 'act' is not a window stage"):
        cell("act", eps, eps, eps, window=2, steps=1, seed=0, model={})
    with pytest.raises(ConfigError, match="n_layer"):
        cell("window_bc", eps, eps, eps, window=2, steps=1, seed=0, model=dict(n_layer=1))
    with pytest.raises(ConfigError, match="sets n_obs_steps from --windows"):
        cell("window_bc", eps, eps, eps, window=2, steps=1, seed=0, model=dict(n_obs_steps=3))
    # window_bc ignores latent_forecast's own fields, so one model dict serves both stages.
    assert cell("window_bc", eps, eps, eps, window=2, steps=1, seed=0, model=dict(latent_dim=4, **TINY))
