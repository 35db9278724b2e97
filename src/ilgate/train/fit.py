"""`fit`: the one optimization loop every stage trains through (`ilgate.train.loop.train` for a
checkpoint, and the window study's cells), with its validation, optimizer and schedule.

Deterministic on CPU: the batch of step s is a function of (seed, s) (`EpochSampler`), and
torch's RNG (dropout, the VAE's sample) is reseeded from (seed, s) before every step, so a run
resumed at step s continues exactly as if it had never stopped (`deterministic` pins the kernels
and the thread count around a run).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import torch

from ilgate.errors import ConfigError
from ilgate.policies.base import BatchSource, TrainablePolicy
from ilgate.train.config import TrainConfig
from ilgate.train.data import EpochSampler, evenly_spaced
from ilgate.train.devices import ALONE, Replicas

VAL_BATCH = 512  # frames per forward pass when scoring the val split (memory, not results)


@contextlib.contextmanager
def deterministic(num_threads: int):
    """Deterministic torch kernels and a fixed thread count for the duration of a run."""
    previous, threads = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous)
        torch.set_num_threads(threads)


@torch.no_grad()
def validate(policy: TrainablePolicy, source: BatchSource, frames: torch.Tensor,
             replicas: Replicas = ALONE) -> dict[str, float]:
    """Frame-weighted mean of each loss component over ``frames`` of ``source`` (eval mode);
    data-parallel replicas each score their share and add up."""
    was_training = policy.module.training
    policy.module.eval()
    sums: dict[str, float] = {}
    mine = replicas.shard(frames)
    for lo in range(0, len(mine), VAL_BATCH):
        idx = mine[lo:lo + VAL_BATCH]
        _, parts = policy.loss(source.batch(idx))
        for name, value in parts.items():
            sums[name] = sums.get(name, 0.0) + value * len(idx)
    policy.module.train(was_training)
    return {k: v / len(frames) for k, v in replicas.sum(sums).items()}


def optimizer(module: torch.nn.Module, tcfg: TrainConfig) -> torch.optim.Optimizer:
    # fused: one kernel for all parameters; on CPU it is ~2x cheaper than the per-tensor loop
    # (27 ms of a 175 ms step for lerobot's default-size ACT here), and as deterministic.
    return torch.optim.AdamW(
        module.parameters(), lr=tcfg.lr, betas=tcfg.betas, weight_decay=tcfg.weight_decay, fused=True
    )


@dataclass(frozen=True)
class Step:
    """What one optimizer step of `fit` leaves for its caller."""

    step: int  # optimizer steps done, 1-based
    parts: dict[str, float]  # the train batch's loss components
    val: dict[str, float] | None  # the val split's loss components when this step validated, else None
    improved: bool = False  # this validation set a new best of the schedule's monitored value
    stop: bool = False  # early stopping: this is the last step fit runs
    lr: float | None = None  # the learning rate the next step uses (after any plateau cut)


@dataclass(frozen=True)
class ValSchedule:
    """What `fit` does with each validation besides returning it (seed 000 §4.1: early stopping,
    patience 20 epochs, and a plateau learning-rate scheduler, both monitored on val).

    Patience counts validations without a new best of ``monitor`` (one of the loss components
    the val split reports, e.g. "loss" or "action_mse"). The plateau cut is torch's
    ReduceLROnPlateau (mode min, its default relative threshold 1e-4). Without a schedule — as
    `train` runs — every step runs at a fixed lr. A scheduled run does not resume mid-way: the
    scheduler's state is not part of the saved training state.
    """

    monitor: str = "loss"
    # validations without improvement before stopping; None: never stop early
    stop_patience: int | None = None
    lr_patience: int | None = None  # validations without improvement before the lr is cut; None: fixed lr
    lr_factor: float = 0.1  # new lr = lr_factor * lr at a plateau (torch's default)

    def __post_init__(self):
        for name in ("stop_patience", "lr_patience"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ConfigError(f"{name} must be >= 1 validations, got {value}")
        if not 0.0 < self.lr_factor < 1.0:
            raise ConfigError(f"lr_factor must be in (0, 1), got {self.lr_factor}")


def fit(
    policy: TrainablePolicy,
    opt: torch.optim.Optimizer,
    train_src: BatchSource,
    val_src: BatchSource | None,
    tcfg: TrainConfig,
    seed: int,
    start: int = 0,
    schedule: ValSchedule | None = None,
    replicas: Replicas = ALONE,
) -> Iterator[Step]:
    """The training loop: steps ``start``..``tcfg.steps`` of one policy, yielding after each.

    The batch of step s is `EpochSampler`'s (seed, s) batch and torch's RNG is reseeded from
    (seed, s) first, so the steps are the same whether a run starts at 0 or resumes at
    ``start``. The val split is scored every ``val_every`` steps and at the last step; a
    ``schedule`` then tracks the best monitored value, cuts the lr at a plateau and stops
    early (see `ValSchedule`). What happens between steps (curves, saved state, progress,
    keeping the best weights) is the caller's. ``replicas``: this process's share of a
    data-parallel run (:mod:`ilgate.train.devices`): its frames of each global batch, gradients
    and reported losses averaged over the replicas.
    """
    module = policy.module
    sampler = EpochSampler(len(train_src), tcfg.batch_size, seed)
    val_frames = evenly_spaced(len(val_src), tcfg.val_max_frames) if val_src is not None else None
    if schedule is not None and val_src is None:
        raise ConfigError(
            "a validation schedule (early stopping, plateau lr) needs a val split; this run has none"
        )
    plateau = (torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=schedule.lr_factor,
                                                          patience=schedule.lr_patience)
               if schedule is not None and schedule.lr_patience is not None else None)
    best, since_best = float("inf"), 0
    module.train()
    for step in range(start, tcfg.steps):
        torch.manual_seed(replicas.step_seed(seed, step))
        loss, parts = policy.loss(train_src.batch(replicas.shard(sampler.indices(step))))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        replicas.average_gradients(module)
        torch.nn.utils.clip_grad_norm_(module.parameters(), tcfg.grad_clip_norm)
        opt.step()
        parts = replicas.mean(parts)
        done = step + 1
        val, improved, stop = None, False, False
        if val_src is not None and (done % tcfg.val_every == 0 or done == tcfg.steps):
            val = validate(policy, val_src, val_frames, replicas)
            if schedule is not None:
                if schedule.monitor not in val:
                    raise ConfigError(
                        f"the schedule monitors val {schedule.monitor!r}, which this stage does not "
                        f"report; it reports {', '.join(sorted(val))}"
                    )
                value = val[schedule.monitor]
                improved = value < best
                best, since_best = (value, 0) if improved else (best, since_best + 1)
                if plateau is not None:
                    plateau.step(value)
                stop = schedule.stop_patience is not None and since_best >= schedule.stop_patience
        yield Step(done, parts, val, improved, stop, float(opt.param_groups[0]["lr"]))
        if stop:
            return
