"""A steered policy: seed 002's deploy-time steering (DreamSteer, Eq. 1, Algorithm 1) around a base rung.

At every chunk request::

    A_t  = {K_policy chunks of the base} ∪ {the primitives}     (C candidates, each (K, A))
    ô^c  = W(o_t, a^c_{t:t+T})                       (the world model, T steps)
    S^c  = Σ_{j=1..T} (V(ô^c_{t+j}) − V(o_t))       (the value model: summed progress deltas, §VIII)
    a*   = a^{argmax_c S^c}                          (ties: the earliest; the base's own chunk is first)

The base's chunks come from its own sampler when it has one (the diffusion rung: ``sample_chunks``);
a deterministic rung (chunked, act at inference, intent, window rungs) gets its chunk plus
``K_policy − 1`` copies offset by Gaussian noise of ``noise_scale`` train std per motion dimension
(constant over the chunk), which the checkpoint's limitations state. Every draw is seeded by
(``seed``, the decision's index in the episode), so a rollout is a function of its seed.

Primitives (seed 002 §IX) are fixed: end-effector translations ±x/±y/±z (a constant per-step
displacement over the whole chunk, rotations held, the grippers as the base's chunk commands them)
and gripper open/close (no motion), in raw action units fixed at ``ilgate steer`` from the robot
card and the train statistics (:class:`Primitive`).

The policy keeps a log per episode (:meth:`episode_log`): how often each source was chosen, and
for each decision whose next request came within T ticks, whether the progress the world model
predicted for the chosen candidate was realised (the value model on the real observation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field

from ilgate.errors import ConfigError
from ilgate.policies.base import InferencePolicy, Instruction
from ilgate.policies.steer_models import ValueModel, WorldModel
from ilgate.verdicts import Frozen

SOURCE_POLICY = "policy"
# A realised progress change within this of zero counts as none (the value model's output is in [0, 1]).
FLAT = 1e-3


class PartRef(Frozen):
    checkpoint_id: str
    content_digest: str
    stage: str


class Primitive(Frozen):
    """One fixed candidate chunk: ``motion`` per step on the named dimensions (others 0: hold),
    ``grippers`` the gripper command (None: as the base's chunk commands it)."""

    name: str = Field(description="e.g. +x, -z, gripper_open")
    motion: dict[int, float] = Field(description="action dimension -> per-step value (raw units)")
    grippers: dict[int, float] | None = Field(description="gripper dimension -> command; None: the base's")


class SteeringConfig(Frozen):
    base: PartRef
    world_model: PartRef
    value: PartRef
    candidates: int = Field(ge=1, description="K_policy: chunks drawn from the base per decision")
    sampler: Literal["sampler", "perturbed", "single"] = Field(
        description="sampler: the base's own; perturbed: noise-offset copies of its chunk; "
        "single: K_policy = 1"
    )
    noise_scale: float | None = Field(description="perturbed: offset std in train std units per motion dim")
    horizon: int = Field(ge=1, description="T: steps imagined per candidate (<= the world model's, <= K)")
    primitives: Literal["default", "none"]
    primitive_set: tuple[Primitive, ...] = Field(description="the fixed primitives, in raw action units")
    motion_dims: tuple[int, ...] = Field(description="action dimensions that move (every non-gripper one)")
    gripper_dims: tuple[int, ...] = Field(description="the robot card's gripper dimensions")
    action_std: tuple[float, ...] = Field(description="train std of every action dimension (raw units)")
    seed: int = Field(0, ge=0, description="seeds the base's draws and the perturbations")


@dataclass
class _Decision:
    length: int  # len(history) at the decision
    source: str
    value_now: float
    predicted: np.ndarray  # (T,) V(ô_{t+j}) of the chosen candidate


@dataclass
class EpisodeLog:
    chosen: dict[str, int] = field(default_factory=dict)  # source -> decisions
    checked: int = 0  # decisions whose realised progress could be compared
    agreed: int = 0  # ... whose predicted and realised progress changes had the same sign
    predicted_gain: float = 0.0  # sum of predicted progress changes over the checked decisions
    realised_gain: float = 0.0  # sum of realised ones
    # source -> [checked, agreed, predicted_gain, realised_gain]: which candidates the world model
    # is wrong about (the seed's "magic grasp" shows as a primitive's optimism)
    by_source: dict[str, list[float]] = field(default_factory=dict)

    def add(self, source: str, agreed: bool, predicted: float, realised: float) -> None:
        self.checked += 1
        self.agreed += int(agreed)
        self.predicted_gain += predicted
        self.realised_gain += realised
        row = self.by_source.setdefault(source, [0, 0, 0.0, 0.0])
        row[0] += 1
        row[1] += int(agreed)
        row[2] += predicted
        row[3] += realised

    def record(self) -> dict[str, Any]:
        return {
            "chosen": dict(sorted(self.chosen.items())),
            "checked": self.checked,
            "agreed": self.agreed,
            "predicted_gain": self.predicted_gain,
            "realised_gain": self.realised_gain,
            "by_source": {k: list(v) for k, v in sorted(self.by_source.items())},
        }


class SteeredPolicy(InferencePolicy):
    def __init__(
        self,
        cfg: SteeringConfig,
        base: InferencePolicy,
        world: WorldModel,
        value: ValueModel,
        chunk_size: int,
        n_action_steps: int,
    ):
        self.cfg, self.base, self.world, self.value = cfg, base, world, value
        self.chunk_size, self.n_action_steps = chunk_size, n_action_steps
        self.conditioned = base.conditioned
        self.instruction = base.instruction
        self.reset()

    # -- what the base is told ----------------------------------------------------------------
    def labels(self) -> tuple[str, ...]:
        return self.base.labels()

    def label_group(self) -> str | None:
        return self.base.label_group()

    def instructed(self, instruction: Instruction) -> SteeredPolicy:
        return self.with_parts(base=self.base.instructed(instruction))

    def with_parts(
        self, *, base: InferencePolicy | None = None, world: Any = None, value: Any = None
    ) -> SteeredPolicy:
        """A copy with a part replaced (an instructed base; efficacy's corrupted world or value model)."""
        return SteeredPolicy(
            self.cfg,
            base or self.base,
            world or self.world,
            value or self.value,
            self.chunk_size,
            self.n_action_steps,
        )

    def normalization(self):
        return self.base.normalization()

    # -- the loop ------------------------------------------------------------------------------
    def reset(self) -> None:
        self.base.reset()
        self._decisions = 0
        self._last: _Decision | None = None
        self._log = EpisodeLog()
        self._queue: list[np.ndarray] = []
        self._history: list[dict[str, np.ndarray]] = []

    def episode_log(self) -> dict[str, Any] | None:
        return self._log.record()

    def _rng(self) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence([self.cfg.seed, self._decisions]))

    def candidates(self, history: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, list[str]]:
        """(C, K, A) raw candidate chunks and each one's source (``policy`` or a primitive's name)."""
        cfg = self.cfg
        chunk = np.asarray(self.base.predict_chunk(history), dtype=np.float64)  # (K, A)
        if chunk.shape[0] != self.chunk_size:
            raise ConfigError(
                f"the base policy returned {chunk.shape[0]} actions, its manifest says K = {self.chunk_size}"
            )
        rng = self._rng()
        if cfg.sampler == "sampler" and cfg.candidates > 1:
            seed = int(rng.integers(2**31))
            drawn = np.asarray(self.base.sample_chunks(history, cfg.candidates - 1, seed), dtype=np.float64)
            policy = np.concatenate([chunk[None], drawn])
        elif cfg.sampler == "perturbed" and cfg.candidates > 1:
            std = np.asarray(cfg.action_std)
            offsets = np.zeros((cfg.candidates - 1, chunk.shape[1]))
            dims = list(cfg.motion_dims)
            offsets[:, dims] = rng.normal(size=(cfg.candidates - 1, len(dims))) * std[dims] * cfg.noise_scale
            policy = np.concatenate([chunk[None], chunk[None] + offsets[:, None, :]])
        else:
            policy = chunk[None]
        prims = [self._primitive(p, chunk) for p in cfg.primitive_set]
        sources = [SOURCE_POLICY] * len(policy) + [p.name for p in cfg.primitive_set]
        return (np.concatenate([policy, np.stack(prims)]) if prims else policy), sources

    def _primitive(self, p: Primitive, chunk: np.ndarray) -> np.ndarray:
        """(K, A) the primitive's chunk: every motion dimension held (0) but its own, the grippers
        as the base's chunk commands them unless it is a gripper primitive."""
        out = np.zeros_like(chunk)
        for i in self.cfg.gripper_dims:
            out[:, i] = chunk[:, i] if p.grippers is None else p.grippers.get(i, chunk[0, i])
        for i, v in p.motion.items():
            out[:, i] = v
        return out

    @torch.no_grad()
    def scores(self, history: list[dict[str, np.ndarray]], cands: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                         float]:
        """Per candidate: S (C,), the predicted progress V(ô_{t+j}) (C, T), and V(o_t)."""
        T = self.cfg.horizon
        # One normalisation of o_t serves both parts: they were trained with one processor (checked
        # at `ilgate steer` and on load), so their statistics are the same.
        now = self.world.observations(history[-1:])  # (1, D)
        acts = self.world.actions(cands[:, :T])  # (C, T, A) normalised
        imagined = self.world.imagine(now.expand(len(cands), -1), acts)  # (C, T, D)
        v_now = float(self.value.score(now)[0])
        v = self.value.score(imagined)  # (C, T)
        return (v - v_now).sum(dim=1).numpy(), v.numpy(), v_now

    def predict_chunk(self, history: list[dict[str, np.ndarray]]) -> np.ndarray:
        if not history:
            raise ConfigError("predict_chunk needs at least one observation in history")
        cands, sources = self.candidates(history)
        s, predicted, v_now = self.scores(history, cands)
        self._check_last(len(history), v_now)
        best = int(np.argmax(s))  # the first of equal scores: the base's own chunk wins ties
        self._log.chosen[sources[best]] = self._log.chosen.get(sources[best], 0) + 1
        self._last = _Decision(len(history), sources[best], v_now, predicted[best])
        self._decisions += 1
        return cands[best].astype(np.float32)

    def _check_last(self, length: int, v_now: float) -> None:
        """Compare the previous decision's predicted progress with what the real observation shows
        (``v_now``: the value model on it), ``length - last.length`` ticks later."""
        last, self._last = self._last, None
        if last is None:
            return
        d = length - last.length  # ticks since that decision (a full history: the pipeline's)
        if not 1 <= d <= len(last.predicted):
            return
        real = v_now - last.value_now
        pred = float(last.predicted[d - 1]) - last.value_now
        self._log.add(last.source, _direction(pred) == _direction(real), pred, real)

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self._history.append(obs)
        if not self._queue:
            self._queue = list(self.predict_chunk(self._history)[: self.n_action_steps])
        return self._queue.pop(0)


def _direction(change: float) -> int:
    """+1 up, -1 down, 0 within ``FLAT`` of no change."""
    return 0 if abs(change) <= FLAT else int(np.sign(change))
