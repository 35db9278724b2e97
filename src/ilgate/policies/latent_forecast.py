"""`latent_forecast`: seed 000's latent observation forecasting with an inverse-dynamics action head.

    z_t       = enc(o_{t-W+1..t})            the window encoder of `window_bc`, last token -> latent
    ẑ_{t+1}   = fwd(z_t)                     forecast of the next window's latent
    â_t       = inv(z_t, ẑ_{t+1})            the action that takes z_t to ẑ_{t+1}
    ô_t       = dec(z_t)                     reconstruction of the current observation
    z_{t+1}   = sg(enc(o_{t-W+2..t+1}))      target: the same encoder on the window shifted by one

    L = MSE(a_t, â_t) + λ_obs·MSE(z_{t+1}, ẑ_{t+1}) + λ_recon·MSE(o_t, ô_t)

Why the target is stop-gradient (sg): seed 000 found there is no canonical z_t, so the target is
the model's own encoding. If gradients also flowed into the target, the cheapest way to shrink
the latent term would be to move z_t and z_{t+1} towards each other - ultimately to a constant
that carries no information about the window. Detaching the target (as SimSiam/BYOL-style
predictors do) removes that shortcut; the reconstruction term then anchors the latent to the
observation and the action term to control. The latent is LayerNorm-ed without affine, so its
scale is fixed and the latent MSE cannot fall just by shrinking z; it also keeps latent MSE
comparable across windows in the study. `stop_grad_target=False` exists for that ablation.

At inference only o_{t-W+1..t} is used: ẑ_{t+1} is forecast, never encoded from o_{t+1}.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from ilgate.policies.window_bc import WindowBCConfig, WindowEncoder, mlp
from ilgate.policies.window_data import (
    ACTION,
    NEXT_OBS_WINDOW,
    NEXT_PAD_MASK,
    NEXT_VALID,
    OBS_WINDOW,
    PAD_MASK,
)


class LatentForecastConfig(WindowBCConfig):
    latent_dim: int = Field(128, ge=1, description="width of z_t; seed 000 used 256")
    lambda_obs: float = Field(1.0, ge=0.0, description="λ_obs: weight of the latent forecast MSE")
    lambda_recon: float = Field(1.0, ge=0.0, description="λ_recon: weight of the o_t reconstruction MSE")
    stop_grad_target: bool = Field(
        True, description="detach z_{t+1} (see module doc: avoids collapse); False only for the ablation"
    )


class LatentForecast(nn.Module):
    def __init__(self, cfg: LatentForecastConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = WindowEncoder(cfg)
        self.to_latent = nn.Linear(cfg.d_model, cfg.latent_dim)
        self.forward_model = mlp(cfg.latent_dim, cfg.d_model, cfg.latent_dim)
        self.inverse = mlp(2 * cfg.latent_dim, cfg.d_model, cfg.action_dim)
        self.decoder = mlp(cfg.latent_dim, cfg.d_model, cfg.obs_dim)

    def encode(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, L, D) -> z (B, Z): the current frame's token, which has attended to the whole window."""
        tokens = self.encoder(obs_window, pad_mask)  # (B, L, C)
        z = self.to_latent(tokens[:, -1])  # (B, Z)
        return F.layer_norm(z, (self.cfg.latent_dim,))  # fixed scale, see module doc

    def forward(
        self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        z = self.encode(obs_window, pad_mask)  # (B, Z)
        # Residual: consecutive windows overlap in W-1 frames, so the forecast is a small step from z_t.
        z_next = z + self.forward_model(z)  # (B, Z)
        action = self.inverse(torch.cat([z, z_next], dim=-1))  # (B, A)
        return {"z": z, "z_next": z_next, "action": action, "obs_recon": self.decoder(z)}  # recon (B, D)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = self(batch[OBS_WINDOW], batch.get(PAD_MASK))
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cfg.stop_grad_target):
            target = self.encode(batch[NEXT_OBS_WINDOW], batch.get(NEXT_PAD_MASK))  # (B, Z)
        action = F.mse_loss(out["action"], batch[ACTION])
        # The last frame of an episode has no o_{t+1}: its latent term is masked out.
        valid = batch[NEXT_VALID].to(target.dtype)  # (B,)
        per_frame = (out["z_next"] - target).pow(2).mean(dim=-1)  # (B,)
        latent = (per_frame * valid).sum() / valid.sum().clamp(min=1.0)
        recon = F.mse_loss(out["obs_recon"], batch[OBS_WINDOW][:, -1])  # o_t is the window's last frame
        total = action + self.cfg.lambda_obs * latent + self.cfg.lambda_recon * recon
        return total, {"action": action.detach(), "latent": latent.detach(), "recon": recon.detach()}

    @torch.no_grad()
    def predict(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, L, D) normalised window (current frame last) -> (B, A) normalised a_t. Call .eval() first."""
        return self(obs_window, pad_mask)["action"]
