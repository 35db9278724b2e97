"""`intent`: seed 001's intention-conditioned rung (GROOT-1.5, §3), under the chunk executor.

Three views of a demonstration are encoded to a Gaussian over a shared intention space z
(``latent_dim`` wide): the **trajectory** (its observation sequence, ``traj_frames`` frames
evenly spaced over the episode: each frame and its place in the episode through an MLP, then
mean- and max-pooled), its **initial state** (an MLP), and its
**label** (an embedding of the episode's ``label_group`` value, e.g. the operator style). The
policy π(a_{t:t+K} | s_t, z) is a chunked MLP head with K = ``chunk_size`` and H_e =
``n_action_steps`` like the other chunked rungs, so it runs under the same executor.

Training is the seed's Eq. 1–3 over the pairs of views it builds, c_a ≺ c_b (c_a determines the
intention at least as well as c_b):

- every episode gives (trajectory ≺ initial state);
- an episode whose label the learner is given gives (label ≺ trajectory) too (each sample of a
  labelled episode draws one of its two pairs, evenly).

    L = L_BC(z ~ e(z | c_a)) + β · KL(e(z | c_a) ‖ e(z | c_b))

with L_BC the masked L1 of the chunk (−log π under a fixed-scale Laplace, the other chunked
rungs' loss) and both encoders receiving the KL's gradient, as the seed asks. Only
``label_fraction`` of the train episodes (chosen with ``label_seed``, recorded in the config as
``labelled``) carry their label; the rest are the seed's unlabelled demonstrations.

At deployment the gate file names the instruction (:class:`ilgate.policies.base.Instruction`):
a label (z = the label encoder's mean), a reference demonstration of the same release (z = the
trajectory encoder's mean over it), or the episode's own initial state (z = the initial-state
encoder's mean: the seed's least informative view, i.e. no instruction). z is the mean, not a
sample, so a rollout is a deterministic function of its seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import Field, model_validator
from safetensors.torch import load_model, save_model
from torch import nn

from ilgate.errors import ConfigError, IntegrityError
from ilgate.fsio import atomic_write_json
from ilgate.policies.base import (
    ACTION,
    ACTION_IS_PAD,
    FeatureLayout,
    InferencePolicy,
    Instruction,
    InstructionKind,
    Stage,
    Stats,
    Timing,
    TrainablePolicy,
    as_numpy,
    pipeline_stats,
    refuse_cameras,
    require_fields,
)
from ilgate.policies.safe_load import check_policy_config, check_processor_files, loading
from ilgate.policies.vector_io import load_processors, make_processors, normalised_obs
from ilgate.release.frames import EpisodeArrays, chunk_indices
from ilgate.verdicts import Frozen

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
NAME = "intent"
# Fixed by the data and the label draw, never by a config file.
_DERIVED = ("obs_dim", "action_dim", "labels", "labelled")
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


class IntentSource:
    """Every frame of the split's episodes, with its episode's trajectory, initial state and label."""

    def __init__(self, cfg: IntentConfig, obs: np.ndarray, actions: np.ndarray, data: EpisodeArrays):
        starts, lengths = data.starts, data.lengths
        hist, _ = chunk_indices(starts, lengths, cfg.n_obs_steps, first=1 - cfg.n_obs_steps)  # (N, H_o)
        index, pad = chunk_indices(starts, lengths, cfg.chunk_size)  # (N, K)
        vocab = {name: i for i, name in enumerate(cfg.labels)}
        given = {e: vocab[name] for e, name in cfg.labelled}
        label = np.array([given.get(int(e), -1) for e in data.episode_index], dtype=np.int64)  # (E,)
        traj = np.stack(
            [obs[s + trajectory_rows(n, cfg.traj_frames)] for s, n in zip(starts, lengths, strict=True)]
        )
        self.obs = torch.from_numpy(obs)  # (N, D)
        self.actions = torch.from_numpy(actions)  # (N, A)
        self.hist, self.index, self.pad = (torch.from_numpy(x) for x in (hist, index, pad))
        self.episode = torch.from_numpy(np.repeat(np.arange(len(lengths)), lengths))  # (N,)
        self.traj = torch.from_numpy(traj)  # (E, F, D)
        self.init = torch.from_numpy(obs[starts])  # (E, D)
        self.label = torch.from_numpy(label)  # (E,)

    def __len__(self) -> int:
        return len(self.obs)

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        ep = self.episode[idx]
        return {
            OBS: self.obs[self.hist[idx]].flatten(1),  # (B, H_o·D)
            ACTION: self.actions[self.index[idx]],  # (B, K, A)
            ACTION_IS_PAD: self.pad[idx],  # (B, K)
            TRAJ: self.traj[ep],  # (B, F, D)
            INIT: self.init[ep],  # (B, D)
            LABEL: self.label[ep],  # (B,)
        }


class IntentTrainable(TrainablePolicy):
    def __init__(self, cfg: IntentConfig, layout: FeatureLayout, stats: Stats, device: str):
        self.cfg, self.layout = cfg, layout
        self.module = IntentNet(cfg).to(device)
        self.pre, self.post = make_processors(layout, stats)

    def batches(self, data: EpisodeArrays) -> IntentSource:
        lay = self.layout
        with torch.no_grad():
            cols = {k: torch.from_numpy(data.columns[k]) for k in lay.observation_keys}
            obs = normalised_obs(self.pre, cols, lay).numpy()  # (N, D)
            act = self.pre({ACTION: torch.from_numpy(data.columns[lay.action_key])})[ACTION].numpy()  # (N, A)
        return IntentSource(self.cfg, obs, act, data)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        total, terms = self.module.loss(batch)
        return total, {"loss": float(total.detach()), **{f"{k}_loss": float(v) for k, v in terms.items()}}

    def inference(self) -> IntentInference:
        return IntentInference(self.cfg, self.module, self.pre, self.post, self.layout)

    def save(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_json(folder / CONFIG_FILE, {"type": NAME, "model": self.cfg.model_dump(mode="json")})
        save_model(self.module, str(folder / WEIGHTS_FILE))
        self.pre.save_pretrained(folder)
        self.post.save_pretrained(folder)


class IntentInference(InferencePolicy):
    conditioned = True

    def __init__(
        self,
        cfg: IntentConfig,
        module: IntentNet,
        pre,
        post,
        layout: FeatureLayout,
        instruction: Instruction | None = None,
    ):
        self.cfg, self.module, self.pre, self.post, self.layout = cfg, module, pre, post, layout
        self.module.eval()
        self.instruction = instruction
        self._z = None if instruction is None else self._fixed_z(instruction)  # (L,) or None
        self.reset()

    @classmethod
    def from_folder(cls, folder: Path, layout: FeatureLayout) -> IntentInference:
        what = f"checkpoint {folder.name}"
        saved = check_policy_config(folder, what, frozenset({NAME}))
        check_processor_files(folder, what)
        if not isinstance(saved.get("model"), dict):
            raise IntegrityError(f"{what}: {CONFIG_FILE} has no 'model' object")
        with loading(what, CONFIG_FILE):
            cfg = IntentConfig(**saved["model"])
            module = IntentNet(cfg)
        with loading(what, WEIGHTS_FILE):
            load_model(module, str(folder / WEIGHTS_FILE), strict=True)
        with loading(what, "its processor files"):
            pre, post = load_processors(folder)
        return cls(cfg, module, pre, post, layout)

    def labels(self) -> tuple[str, ...]:
        return self.cfg.labels

    def label_group(self) -> str:
        return self.cfg.label_group

    def instructed(self, instruction: Instruction) -> IntentInference:
        # The weights are shared (read-only in eval mode); the copy holds its own z and queue.
        return IntentInference(self.cfg, self.module, self.pre, self.post, self.layout, instruction)

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        return pipeline_stats((self.pre, self.post), self.layout)

    def _normalised(self, frames: list[dict[str, np.ndarray]]) -> torch.Tensor:
        lay = self.layout
        cols = {
            k: torch.from_numpy(np.stack([as_numpy(o, k, lay.dims[k]) for o in frames]))
            for k in lay.observation_keys
        }
        with torch.no_grad():
            return normalised_obs(self.pre, cols, lay)  # (T, D)

    @torch.no_grad()
    def _fixed_z(self, ins: Instruction) -> torch.Tensor | None:
        cfg = self.cfg
        if ins.kind is InstructionKind.LABEL:
            if ins.label not in cfg.labels:
                known = ", ".join(cfg.labels) or "none"
                raise ConfigError(
                    f"instruction label {ins.label!r} is not one this checkpoint learned "
                    f"({cfg.label_group} labels of its {len(cfg.labelled)} labelled train "
                    f"episodes: {known})"
                )
            stats = self.module.encode_label(torch.tensor([cfg.labels.index(ins.label)]))
        elif ins.kind is InstructionKind.REFERENCE:
            if not ins.reference:
                raise ConfigError("a reference instruction needs the reference episode's observations")
            n = {len(v) for v in ins.reference.values()}
            if len(n) != 1 or 0 in n:
                raise ConfigError(
                    f"the reference episode's observation columns disagree in length: {sorted(n)}"
                )
            length = n.pop()
            frames = [{k: v[t] for k, v in ins.reference.items()} for t in range(length)]
            obs = self._normalised(frames)  # (T, D)
            rows = torch.from_numpy(trajectory_rows(length, cfg.traj_frames))
            stats = self.module.encode_trajectory(obs[rows][None])
        else:
            return None  # from each episode's own first state
        return stats[0, : cfg.latent_dim]  # the mean

    def reset(self) -> None:
        self._first: dict[str, np.ndarray] | None = None
        self._recent: list[dict[str, np.ndarray]] = []
        self._queue: list[np.ndarray] = []

    @torch.no_grad()
    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        if self.instruction is None:
            raise ConfigError(
                "an intent checkpoint acts on an instruction: name one in the gate file's "
                "[instruction] table (label = ..., reference_episode = ..., or initial_state = true)"
            )
        if not history:
            raise ConfigError("predict_chunk needs at least one observation in history")
        H = self.cfg.n_obs_steps
        frames = [history[0]] * max(0, H - len(history)) + list(
            history[-H:]
        )  # the first repeats before the start
        obs = self._normalised(frames).reshape(1, -1)  # (1, H_o·D)
        z = self._z
        if z is None:
            z = self.module.encode_initial(self._normalised([history[0]]))[0, : self.cfg.latent_dim]
        chunk = self.module.act(obs, z[None])[0]  # (K, A) normalised
        return self.post(chunk).numpy().astype(np.float32)  # (K, A) raw units

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self._first is None:
            self._first = obs
        self._recent = [*self._recent, obs][-self.cfg.n_obs_steps :]
        if not self._queue:
            history = self._recent if self._recent[0] is self._first else [self._first, *self._recent]
            self._queue = list(self.predict_chunk(history)[: self.cfg.n_action_steps])
        return self._queue.pop(0)


class IntentStage(Stage):
    name = NAME
    family = "ilgate.intent"
    learns_from_labels = True
    # lr 1e-3: an MLP head and a GRU train well at it over ilgate's fixed CPU budgets (the window
    # rungs' choice); the clip at 1.0 keeps the KL term's early gradients in check.
    train_defaults = {"lr": 1e-3, "grad_clip_norm": 1.0}

    def config(self, overrides: dict[str, Any], layout: FeatureLayout) -> IntentConfig:
        refuse_cameras(self.name, layout)
        derived = sorted(set(overrides) & set(_DERIVED))
        if derived:
            raise ConfigError(
                f"stage {self.name!r}: {', '.join(derived)} come from the release, not the config"
            )
        require_fields(IntentConfig, overrides, self.name)
        obs_dim = sum(layout.dims[k] for k in layout.observation_keys)
        try:
            cfg = IntentConfig(obs_dim=obs_dim, action_dim=layout.action_dim, **overrides)
        except ValueError as exc:
            raise ConfigError(f"stage {self.name!r}: {exc}") from exc
        chosen = labelled_episodes(layout.train_groups, cfg.label_group, cfg.label_fraction, cfg.label_seed)
        labelled = tuple((e, layout.train_groups[e][cfg.label_group]) for e in chosen)
        return cfg.model_copy(
            update={"labels": tuple(sorted({name for _, name in labelled})), "labelled": labelled}
        )

    def timing(self, cfg: IntentConfig) -> Timing:  # type: ignore[override]
        return Timing(
            n_obs_steps=cfg.n_obs_steps,
            chunk_size=cfg.chunk_size,
            n_action_steps=cfg.n_action_steps,
            aggregation="none",
            temporal_ensemble_coeff=None,
        )

    def limitations(self, cfg: IntentConfig) -> list[str]:  # type: ignore[override]
        given = (
            f"{len(cfg.labelled)} train episode(s) carried their {cfg.label_group} label "
            f"(label_fraction {cfg.label_fraction:g}): {', '.join(cfg.labels) or 'no labels'}"
        )
        return [
            "acts on an instruction the gate file names (a label, a reference demonstration of its "
            "release, or the episode's initial state)",
            given,
            "the head regresses the chunk given z (L1): modes are carried by z, not by the head",
        ]

    def build(
        self,
        cfg: IntentConfig,
        layout: FeatureLayout,
        stats: Stats,  # type: ignore[override]
        device: str,
    ) -> IntentTrainable:
        return IntentTrainable(cfg, layout, stats, device)

    def load(self, folder: Path, layout: FeatureLayout) -> IntentInference:
        return IntentInference.from_folder(folder, layout)


INTENT = IntentStage()
