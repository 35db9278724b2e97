"""`window_bc`: behaviour cloning over a window of W observations (seed 000's BC baseline, seed 003's
transformer-encoder BC).

Each frame is embedded by a two-layer MLP with LayerNorm; a causal transformer with a learned
positional embedding runs over the W frames; the last token (the current frame, which has seen
the whole window) feeds the action head. `WindowEncoder` is shared with `latent_forecast`, so the
two rungs differ only in what sits on top of the encoder.

Inputs are already normalised. Windows are right-aligned: the current frame always sits at
position W-1, so a shorter sequence (L < W frames) takes the last L positional embeddings.
"""

from __future__ import annotations

from enum import StrEnum

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from ilgate.policies.window_data import ACTION, OBS_WINDOW, PAD_MASK
from ilgate.verdicts import Frozen


class PadMode(StrEnum):
    FIRST = "first"  # positions before the episode start repeat the first observation
    SHORT = "short"  # they are masked out of attention: the model sees a shorter sequence


class WindowBCConfig(Frozen):
    obs_dim: int = Field(ge=1, description="D: width of the concatenated, normalised observation vector")
    action_dim: int = Field(ge=1, description="A: width of the normalised action")
    n_obs_steps: int = Field(8, ge=1, description="W (H_o): frames in the window, the current one last")
    d_model: int = Field(128, ge=1, description="width of the frame MLP and of the transformer")
    n_layers: int = Field(2, ge=1, description="transformer blocks; seed 000 used 4")
    n_heads: int = Field(4, ge=1, description="attention heads; must divide d_model")
    dropout: float = Field(
        0.1, ge=0.0, lt=1.0, description="in attention and MLPs; 0.1 = torch's transformer default"
    )
    pad_mode: PadMode = Field(PadMode.FIRST, description="how the window is filled before an episode's start")

    @model_validator(mode="after")
    def _heads_divide_width(self):
        if self.d_model % self.n_heads:
            raise ValueError(
                f"n_heads must divide d_model, got d_model={self.d_model} and n_heads={self.n_heads}"
            )
        return self


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


class CausalSelfAttention(nn.Module):
    def __init__(self, cfg: WindowBCConfig):
        super().__init__()
        self.n_heads = cfg.n_heads
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.proj = nn.Linear(cfg.d_model, cfg.d_model)
        self.dropout = cfg.dropout

    def forward(self, x: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
        B, W, C = x.shape
        q, k, v = self.qkv(x).split(C, dim=2)  # 3 x (B, W, C)
        hs = C // self.n_heads
        q, k, v = (t.view(B, W, self.n_heads, hs).transpose(1, 2) for t in (q, k, v))  # (B, H, W, hs)
        p = self.dropout if self.training else 0.0
        if allowed is None:
            y = F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=p)  # (B, H, W, hs)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed, dropout_p=p)  # (B, H, W, hs)
        y = y.transpose(1, 2).reshape(B, W, C)  # (B, W, C)
        return self.proj(y)


class Block(nn.Module):
    """Pre-norm transformer block (nanoGPT's)."""

    def __init__(self, cfg: WindowBCConfig):
        super().__init__()
        self.ln1 = nn.LayerNorm(cfg.d_model)
        self.attn = CausalSelfAttention(cfg)
        self.ln2 = nn.LayerNorm(cfg.d_model)
        self.mlp = mlp(cfg.d_model, 4 * cfg.d_model, cfg.d_model)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
        x = x + self.drop(self.attn(self.ln1(x), allowed))
        return x + self.drop(self.mlp(self.ln2(x)))


class WindowEncoder(nn.Module):
    """(B, L, D) observations, L <= W, oldest first -> (B, L, d_model) causal tokens."""

    def __init__(self, cfg: WindowBCConfig):
        super().__init__()
        self.cfg = cfg
        # The seed's observation encoder: two linear layers with LayerNorm, applied per frame.
        self.frame = nn.Sequential(
            nn.Linear(cfg.obs_dim, cfg.d_model),
            nn.LayerNorm(cfg.d_model),
            nn.GELU(),
            nn.Linear(cfg.d_model, cfg.d_model),
            nn.LayerNorm(cfg.d_model),
        )
        self.pos = nn.Parameter(torch.randn(cfg.n_obs_steps, cfg.d_model) * 0.02)  # (W, C)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(cfg.d_model)

    def attention_mask(self, pad_mask: torch.Tensor | None, L: int) -> torch.Tensor | None:
        """(B, 1, L, L) bool, True = may attend; None = plain causal (the fast path)."""
        if self.cfg.pad_mode is PadMode.FIRST or pad_mask is None or not bool(pad_mask.any()):
            return None
        causal = torch.ones(L, L, dtype=torch.bool, device=pad_mask.device).tril()  # (L, L)
        allowed = causal[None] & ~pad_mask[:, None, :]  # (B, L, L): no query sees a padded key
        # A padded query would then see no key at all (softmax over nothing = NaN); let it see
        # itself. Its output is never read by a real position, which cannot attend to it.
        allowed = allowed | torch.eye(L, dtype=torch.bool, device=pad_mask.device)[None]  # (B, L, L)
        return allowed[:, None]  # (B, 1, L, L), broadcast over heads

    def forward(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        B, L, D = obs_window.shape
        if L > self.cfg.n_obs_steps or D != self.cfg.obs_dim:
            raise ValueError(
                f"obs_window must be (B, L<={self.cfg.n_obs_steps}, {self.cfg.obs_dim}), "
                f"got {tuple(obs_window.shape)}"
            )
        x = self.frame(obs_window) + self.pos[-L:]  # (B, L, C): right-aligned, current frame at W-1
        allowed = self.attention_mask(pad_mask, L)
        for block in self.blocks:
            x = block(x, allowed)
        return self.ln_f(x)  # (B, L, C)


class WindowBC(nn.Module):
    def __init__(self, cfg: WindowBCConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = WindowEncoder(cfg)
        self.action_head = mlp(cfg.d_model, cfg.d_model, cfg.action_dim)

    def forward(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        tokens = self.encoder(obs_window, pad_mask)  # (B, L, C)
        return self.action_head(tokens[:, -1])  # (B, A)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        action = F.mse_loss(self(batch[OBS_WINDOW], batch.get(PAD_MASK)), batch[ACTION])
        return action, {"action": action.detach()}

    @torch.no_grad()
    def predict(self, obs_window: torch.Tensor, pad_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(B, L, D) normalised window (current frame last) -> (B, A) normalised a_t. Call .eval() first."""
        return self(obs_window, pad_mask)
