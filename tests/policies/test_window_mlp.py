"""window_mlp (seed 000's BC baseline): the stacked window through an MLP, no sequence model."""

import numpy as np
import pytest
import torch

from ilgate.policies.window_bc import WindowBC, WindowBCConfig
from ilgate.policies.window_data import ACTION, OBS_WINDOW, PAD_MASK
from ilgate.policies.window_mlp import WindowMLP, WindowMLPConfig

from .test_window_bc import lagged_task
from .windows import cell

D, A, W = 5, 3, 4


def make(pad_mode="first", n_obs_steps=W, **kw):
    torch.manual_seed(0)
    cfg = WindowMLPConfig(obs_dim=D, action_dim=A, n_obs_steps=n_obs_steps, pad_mode=pad_mode, dropout=0.0,
                          **{"d_model": 16, "n_layers": 2, **kw})
    return WindowMLP(cfg).eval()


def test_every_frame_of_the_window_reaches_the_action_and_order_matters():
    m = make()
    x = torch.randn(2, W, D)
    base = m.predict(x)
    assert base.shape == (2, A)
    for t in range(W):
        y = x.clone()
        y[:, t] += 1.0
        assert not torch.allclose(m.predict(y), base), f"frame {t} does not reach the action"
    # No sequence model, no weight sharing: swapping two frames changes the input, so the action.
    assert not torch.allclose(m.predict(x.flip(1)), base)


def test_short_mode_masks_padded_frames_and_first_mode_reads_them():
    short, first = make("short"), make("first")
    x = torch.randn(2, W, D)
    pad = torch.tensor([[True, True, False, False]] * 2)
    y = x.clone()
    y[:, :2] = 7.0  # what sits in padded positions
    assert torch.equal(short.predict(x, pad), short.predict(y, pad))
    assert not torch.allclose(first.predict(x, pad), first.predict(y, pad))
    assert short.cfg.input_dim == W * D + W and first.cfg.input_dim == W * D


def test_refuses_a_window_of_the_wrong_length():
    with pytest.raises(ValueError, match=r"\(B, 4, 5\)"):
        make()(torch.randn(1, 3, D))


def test_loss_is_the_action_mse_only():
    m = make().train()
    batch = {OBS_WINDOW: torch.randn(8, W, D), PAD_MASK: torch.zeros(8, W, dtype=torch.bool),
             ACTION: torch.randn(8, A)}
    total, terms = m.loss(batch)
    assert set(terms) == {"action"} and torch.equal(total.detach(), terms["action"])


def test_size_is_comparable_to_the_transformer_bc_at_w1_and_grows_with_w():
    def params(m):
        return sum(p.numel() for p in m.parameters())

    for d, layers in ((128, 2), (256, 4)):
        tf = params(
            WindowBC(WindowBCConfig(obs_dim=30, action_dim=7, n_obs_steps=1, d_model=d, n_layers=layers))
        )
        mlp = [
            params(
                WindowMLP(
                    WindowMLPConfig(obs_dim=30, action_dim=7, n_obs_steps=w, d_model=d, n_layers=layers)
                )
            )
            for w in (1, 8, 64)
        ]
        assert 0.6 < mlp[0] / tf < 1.1, (d, mlp[0], tf)
        assert mlp[0] < mlp[1] < mlp[2]  # the stacked input: W·D·4·d_model more


def test_a_study_cell_uses_the_window_when_the_action_needs_it():
    rng = np.random.default_rng(0)
    train, val, test = lagged_task(16, rng), lagged_task(4, rng), lagged_task(4, rng)
    kw = dict(steps=250, seed=0, model=dict(d_model=16, n_layers=2, dropout=0.0))
    w1 = cell("window_mlp", train, val, test, window=1, **kw)
    w4 = cell("window_mlp", train, val, test, window=4, **kw)
    assert w4["action_mse"] < 0.3 < 0.8 < w1["action_mse"], (w1, w4)
    assert w4["latent_mse"] is None and w4["recon_mse"] is None
    assert cell("window_mlp", train, val, test, window=4, **kw) == w4
