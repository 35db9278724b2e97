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

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ilgate.errors import ConfigError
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
    pipeline_stats,
    vector_config,
)
from ilgate.policies.intent_net import (
    INIT,
    LABEL,
    OBS,
    TRAJ,
    IntentConfig,
    IntentNet,
    labelled_episodes,
    trajectory_rows,
)
from ilgate.policies.vector_io import (
    load_native,
    make_processors,
    normalised_obs,
    observation_rows,
    save_native,
)
from ilgate.release.frames import EpisodeArrays, chunk_indices

NAME = "intent"
# Fixed by the data and the label draw, never by a config file.
_DERIVED = ("obs_dim", "action_dim", "labels", "labelled")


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
        save_native(folder, NAME, self.cfg, self.module, self.pre, self.post)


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
        return cls(*load_native(folder, NAME, IntentConfig, IntentNet), layout)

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
        return observation_rows(self.pre, frames, self.layout)  # (T, D)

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
        cfg = vector_config(self.name, IntentConfig, overrides, layout, _DERIVED)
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
