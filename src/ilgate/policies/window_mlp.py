"""`window_mlp`: seed 000's BC baseline — the stacked window through an MLP, no sequence model.

Seed 000 (§4, "Baselines") compares latent forecasting against BC baselines that "lack latent
observation prediction and do not incorporate sequential modeling", fed the same windows
(1, 8, 32, 64). This is that baseline: the W normalised frames, oldest first, are flattened
into one (W·D) vector and mapped to a_t by an MLP. Nothing shares weights across time, so the
input layer grows with W — which is the seed's explanation of why its BC degrades with W.
(`window_bc`, the causal transformer over the same window, is the stronger BC that the study
keeps as a third column.)

Comparable size: the hidden width is 4·d_model, the width of the transformer's own MLPs, and
there are ``n_layers`` hidden layers. A transformer block holds ≈ 12·d_model² weights and an
(H × H) layer with H = 4·d_model holds 16·d_model², so at seed 000's 4 layers / 256 wide both
models have ≈ 3.2 M parameters at W = 1 (at ilgate's 2 / 128, 0.3 M here against 0.43 M); the
MLP then adds W·D·4·d_model for the stacked input. The study lists every cell's count.

Padding: windows are right-aligned like the other window models. "first" feeds the repeated
first frame as it is; "short" zeroes the padded frames (0 is the train mean in normalised
units) and appends the pad flags, so the network can tell "before the start" from "at the mean".
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from ilgate.policies.window_bc import PadMode
from ilgate.policies.window_data import ACTION, OBS_WINDOW, PAD_MASK
from ilgate.verdicts import Frozen


class WindowMLPConfig(Frozen):
    obs_dim: int = Field(ge=1, description="D: width of the concatenated, normalised observation vector")
    action_dim: int = Field(ge=1, description="A: width of the normalised action")
    n_obs_steps: int = Field(8, ge=1, description="W (H_o): frames in the window, the current one last")
    d_model: int = Field(
        128, ge=1, description="the hidden width is 4·d_model (the transformer BC's MLP width)"
    )
    n_layers: int = Field(2, ge=1, description="hidden layers (as many as the transformer BC's blocks)")
    dropout: float = Field(
        0.1, ge=0.0, lt=1.0, description="after every hidden layer; the window models' 0.1"
    )
    pad_mode: PadMode = Field(PadMode.FIRST, description="how the window is filled before an episode's start")

    @property
    def input_dim(self) -> int:
        """Width of the stacked window (and, in "short" mode, its W pad flags)."""
        flags = self.n_obs_steps if self.pad_mode is PadMode.SHORT else 0
        return self.n_obs_steps * self.obs_dim + flags


class WindowMLP(nn.Module):
    def __init__(self, cfg: WindowMLPConfig):
        super().__init__()
        self.cfg = cfg
        hidden = 4 * cfg.d_model
        layers: list[nn.Module] = []
        width = cfg.input_dim
        for _ in range(cfg.n_layers):
            layers += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.GELU(), nn.Dropout(cfg.dropout)]
            width = hidden
        self.body = nn.Sequential(*layers)
        self.action_head = nn.Linear(hidden, cfg.action_dim)

    def forward(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, L, D = obs_window.shape
        if L != self.cfg.n_obs_steps or D != self.cfg.obs_dim:
            # No positions to right-align into: the stacked input has a fixed width.
            raise ValueError(f"obs_window must be (B, {self.cfg.n_obs_steps}, {self.cfg.obs_dim}), "
                             f"got {tuple(obs_window.shape)}")
        x = obs_window
        if self.cfg.pad_mode is PadMode.SHORT:
            # (B, W)
            pad = torch.zeros(B, L, dtype=torch.bool, device=x.device) if pad_mask is None else pad_mask
            x = torch.cat([(x * ~pad[..., None]).reshape(B, L * D), pad.to(x.dtype)], dim=1)  # (B, W·D + W)
        else:
            x = x.reshape(B, L * D)  # (B, W·D), oldest frame first
        return self.action_head(self.body(x))  # (B, A)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        action = F.mse_loss(self(batch[OBS_WINDOW], batch.get(PAD_MASK)), batch[ACTION])
        return action, {"action": action.detach()}

    @torch.no_grad()
    def predict(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, W, D) normalised window (current frame last) -> (B, A) normalised a_t. Call .eval() first."""
        return self(obs_window, pad_mask)
