"""latent_forecast (seed 000): shapes, each loss term, the detached target, no peeking at o_{t+1}."""

import numpy as np
import pytest
import torch

from ilgate.policies.latent_forecast import LatentForecast, LatentForecastConfig
from ilgate.policies.window_bc import WindowEncoder
from ilgate.policies.window_data import (
    NEXT_OBS_WINDOW,
    NEXT_VALID,
    OBS_WINDOW,
    PAD_MASK,
    WindowDataset,
)

from .windows import cell

D, A, W, Z = 5, 3, 4, 8
TINY = dict(d_model=16, n_layers=2, n_heads=2, latent_dim=Z, dropout=0.0)


def make(seed=0, **kw):
    torch.manual_seed(seed)
    cfg = LatentForecastConfig(obs_dim=D, action_dim=A, n_obs_steps=W, **{**TINY, **kw})
    return LatentForecast(cfg).eval()


def batch(n_eps=3, T=6, seed=0):
    rng = np.random.default_rng(seed)
    eps = [(rng.standard_normal((T, D)), rng.standard_normal((T, A))) for _ in range(n_eps)]
    ds = WindowDataset(eps, W)
    return ds.batch(torch.arange(len(ds)))


def test_shares_the_window_encoder_and_has_the_right_shapes():
    model = make()
    assert isinstance(model.encoder, WindowEncoder)
    b = batch()
    out = model(b[OBS_WINDOW], b[PAD_MASK])
    B = len(b[OBS_WINDOW])
    assert out["z"].shape == out["z_next"].shape == (B, Z)
    assert out["action"].shape == (B, A) and out["obs_recon"].shape == (B, D)
    assert model.predict(b[OBS_WINDOW], b[PAD_MASK]).shape == (B, A)


@pytest.mark.parametrize("pad_mode", ["first", "short"])
def test_every_loss_term_is_present_finite_and_weighted(pad_mode):
    model = make(pad_mode=pad_mode, lambda_obs=0.5, lambda_recon=2.0)
    total, terms = model.loss(batch())
    assert set(terms) == {"action", "latent", "recon"}
    assert all(torch.isfinite(v) and v > 0 and not v.requires_grad for v in terms.values())
    assert torch.allclose(total, terms["action"] + 0.5 * terms["latent"] + 2.0 * terms["recon"])
    total.backward()
    assert all(p.grad is not None for p in model.parameters())


def test_latent_term_skips_episode_ends():
    model, b = make(), batch()
    _, terms = model.loss(b)
    last = ~b[NEXT_VALID]
    assert last.sum() == 3  # one last frame per episode
    poisoned = dict(b)
    poisoned[NEXT_OBS_WINDOW] = b[NEXT_OBS_WINDOW].clone()
    poisoned[NEXT_OBS_WINDOW][last] = 1e3  # the target of a frame that has no next frame
    assert torch.equal(model.loss(poisoned)[1]["latent"], terms["latent"])
    none_valid = dict(b, **{NEXT_VALID: torch.zeros_like(b[NEXT_VALID])})
    assert model.loss(none_valid)[1]["latent"] == 0


@pytest.mark.parametrize("stop_grad", [True, False])
def test_target_is_detached_unless_asked(stop_grad):
    model = make(stop_grad_target=stop_grad, lambda_recon=0.0)
    b = dict(batch())
    b[NEXT_OBS_WINDOW] = b[NEXT_OBS_WINDOW].clone().requires_grad_(True)
    total, _ = model.loss(b)
    total.backward()
    assert (b[NEXT_OBS_WINDOW].grad is None) == stop_grad


def test_prediction_never_reads_the_next_frame():
    model, b = make(), batch()
    ref = model.predict(b[OBS_WINDOW], b[PAD_MASK])
    shifted = dict(b, **{NEXT_OBS_WINDOW: torch.randn_like(b[NEXT_OBS_WINDOW])})
    assert torch.equal(model(shifted[OBS_WINDOW], shifted[PAD_MASK])["action"], ref)
    # The causal mask holds inside latent_forecast too: earlier tokens never see the current frame.
    y = b[OBS_WINDOW].clone()
    y[:, -1] += 1.0
    assert torch.equal(model.encoder(y)[:, :-1], model.encoder(b[OBS_WINDOW])[:, :-1])


def test_history_helps_when_the_action_needs_it_and_runs_are_deterministic():
    rng = np.random.default_rng(0)

    def lagged(n, T=40):
        eps = []
        for _ in range(n):
            obs = rng.standard_normal((T, D)).astype(np.float32)
            eps.append((obs, obs[np.maximum(np.arange(T) - 2, 0), :A].copy()))
        return eps

    train, val, test = lagged(16), lagged(4), lagged(4)
    kw = dict(steps=250, seed=0, model=dict(d_model=32, n_layers=1, n_heads=2, latent_dim=16, dropout=0.0))
    w1 = cell("latent_forecast", train, val, test, window=1, **kw)
    w4 = cell("latent_forecast", train, val, test, window=4, **kw)
    assert w4["action_mse"] < 0.3 < 0.8 < w1["action_mse"], (w1, w4)
    assert all(np.isfinite(w4[k]) for k in ("latent_mse", "recon_mse"))
    assert cell("latent_forecast", train, val, test, window=4, **kw) == w4
