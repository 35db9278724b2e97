"""The intent rung's network (seed 001, GROOT-1.5 §3): three view encoders onto one intention
space z, the intention-conditioned chunk head, and the objective over pairs of views.

Pure torch on normalised tensors; :mod:`ilgate.policies.intent` gives it data, processors,
instructions and the registry entry (as ``window_family`` does for the window networks).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from pydantic import Field, model_validator
from torch import nn

from ilgate.policies.base import ACTION, ACTION_IS_PAD
from ilgate.verdicts import Frozen

_LOGVAR = (-8.0, 4.0)  # clamp of every encoder's log-variance (exp(4) = a wide prior; exp(-8) = a sharp one)

# Batch keys of IntentSource.
OBS = "obs"  # (B, H_o·D) the stacked normalised observations, the current one last
TRAJ = "traj"  # (B, F, D) the sample's episode, F frames evenly spaced
INIT = "init"  # (B, D) the episode's first observation
LABEL = "label"  # (B,) int64 index into cfg.labels; -1: the learner was not given this episode's label


class IntentConfig(Frozen):
    obs_dim: int = Field(ge=1, description="D: width of the concatenated, normalised observation vector")
    action_dim: int = Field(ge=1, description="A: width of the normalised action")
    n_obs_steps: int = Field(
        1, ge=1, description="H_o: observations stacked as the policy's input, newest last"
    )
    chunk_size: int = Field(10, ge=1, description="K: future actions per chunk (chunked's and act's 10)")
    n_action_steps: int = Field(5, ge=1, description="H_e: actions executed before a new chunk is requested")
    latent_dim: int = Field(16, ge=1, description="width of the intention space z")
    d_model: int = Field(256, ge=1, description="width of the encoders and the policy head")
    n_layers: int = Field(3, ge=1, description="hidden layers of the policy head")
    dropout: float = Field(0.1, ge=0.0, lt=1.0, description="in the policy head")
    beta: float = Field(0.01, ge=0.0, description="β of Eq. 1, the weight of the views' KL term")
    label_group: str = Field("operator", description="the episode group whose value is the label view")
    label_fraction: float = Field(
        0.1, gt=0.0, le=1.0, description="fraction of train episodes whose label the learner is given (0, 1]"
    )
    label_seed: int = Field(0, ge=0, description="seeds which train episodes are the labelled ones")
    traj_frames: int = Field(32, ge=2, description="F: frames of the trajectory view, evenly spaced")
    labels: tuple[str, ...] = Field((), description="derived: the label vocabulary (the labelled episodes')")
    labelled: tuple[tuple[int, str], ...] = Field(
        (),
        description="derived: (train episode, its label) for every episode the learner was given a label of",
    )

    @model_validator(mode="after")
    def _execute_within_chunk(self):
        if self.n_action_steps > self.chunk_size:
            raise ValueError(
                f"n_action_steps must be <= chunk_size, got {self.n_action_steps} and {self.chunk_size}"
            )
        return self


def labelled_episodes(
    train_groups: Mapping[int, Mapping[str, str]], group: str, fraction: float, seed: int
) -> tuple[int, ...]:
    """The train episodes whose ``group`` label the learner gets: ``fraction`` of all train episodes
    (at least one), drawn with ``seed`` among those that have the label; sorted."""
    has = sorted(e for e, g in train_groups.items() if g.get(group))
    if not has:
        return ()
    n = min(len(has), max(1, round(fraction * len(train_groups))))
    chosen = np.random.default_rng(seed).permutation(len(has))[:n]
    return tuple(sorted(has[i] for i in chosen))


def trajectory_rows(length: int, frames: int) -> np.ndarray:
    """(F,) rows of an episode of ``length`` frames that make its trajectory view (first and last kept)."""
    return np.round(np.linspace(0, length - 1, frames)).astype(np.int64)


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(d_in, d_hidden), nn.LayerNorm(d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out)
    )


def gaussian_kl(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """KL(N_a ‖ N_b) summed over z, for (…, 2L) [mean | log-variance] pairs -> (…,)."""
    mu_a, lv_a = a.chunk(2, dim=-1)
    mu_b, lv_b = b.chunk(2, dim=-1)
    return 0.5 * (lv_b - lv_a + (lv_a.exp() + (mu_a - mu_b) ** 2) / lv_b.exp() - 1.0).sum(-1)


class IntentNet(nn.Module):
    def __init__(self, cfg: IntentConfig):
        super().__init__()
        self.cfg = cfg
        D, L, C = cfg.obs_dim, cfg.latent_dim, cfg.d_model
        # The trajectory encoder: frames with a learned embedding of their place, pooled. A GRU over
        # the same 32 frames cost 99 ms of a 64-sample step on one core here, this about 5 ms.
        self.traj_frame = nn.Linear(D, C)
        self.traj_pos = nn.Parameter(torch.randn(cfg.traj_frames, C) * 0.02)  # (F, C)
        self.traj_mix = nn.Sequential(nn.GELU(), nn.Linear(C, C), nn.GELU())
        self.traj_out = nn.Linear(2 * C, 2 * L)
        self.init = _mlp(D, C, 2 * L)
        self.label = nn.Embedding(max(1, len(cfg.labels)), 2 * L)  # one unused row when there are none
        layers: list[nn.Module] = []
        width = cfg.n_obs_steps * D + L
        for _ in range(cfg.n_layers):
            layers += [nn.Linear(width, C), nn.LayerNorm(C), nn.GELU(), nn.Dropout(cfg.dropout)]
            width = C
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(C, cfg.chunk_size * cfg.action_dim)

    @staticmethod
    def _clamped(stats: torch.Tensor) -> torch.Tensor:
        mu, lv = stats.chunk(2, dim=-1)
        return torch.cat([mu, lv.clamp(*_LOGVAR)], dim=-1)

    def encode_trajectory(self, traj: torch.Tensor) -> torch.Tensor:
        """(B, F, D) -> (B, 2L) e(z | s_{1:T})."""
        h = self.traj_mix(self.traj_frame(traj) + self.traj_pos)  # (B, F, C)
        return self._clamped(self.traj_out(torch.cat([h.mean(1), h.amax(1)], dim=-1)))

    def encode_initial(self, init: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, 2L) e(z | s_1)."""
        return self._clamped(self.init(init))

    def encode_label(self, label: torch.Tensor) -> torch.Tensor:
        """(B,) label index -> (B, 2L) e(z | c)."""
        return self._clamped(self.label(label))

    def act(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(B, H_o·D), (B, L) -> (B, K, A) normalised action chunk."""
        out = self.head(self.body(torch.cat([obs, z], dim=-1)))  # (B, K·A)
        return out.view(-1, self.cfg.chunk_size, self.cfg.action_dim)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        traj = self.encode_trajectory(batch[TRAJ])  # (B, 2L)
        init = self.encode_initial(batch[INIT])  # (B, 2L)
        label = batch[LABEL]
        given = label >= 0  # (B,)
        if self.training:  # a labelled sample draws one of its two pairs; validation always takes the label's
            given = given & (torch.rand(label.shape, device=label.device) < 0.5)
        by_label = self.encode_label(label.clamp(min=0))  # (B, 2L)
        pick = given[:, None]
        view_a = torch.where(pick, by_label, traj)  # c_a: the more determined view
        view_b = torch.where(pick, traj, init)  # c_b: the one it constrains
        mu, lv = view_a.chunk(2, dim=-1)
        z = mu + (0.5 * lv).exp() * torch.randn_like(mu) if self.training else mu  # (B, L)
        pred = self.act(batch[OBS], z)  # (B, K, A)
        valid = (~batch[ACTION_IS_PAD]).unsqueeze(-1).to(pred.dtype)  # (B, K, 1)
        l1 = ((pred - batch[ACTION]).abs() * valid).sum() / (valid.sum() * pred.shape[-1]).clamp(min=1.0)
        kl = gaussian_kl(view_a, view_b).mean()
        return l1 + self.cfg.beta * kl, {"l1": l1.detach(), "kl": kl.detach()}
