"""Where a run trains: the device rule, and data-parallel replicas through Hugging Face accelerate.

Device: ``auto`` is ``cuda`` when torch sees a CUDA device, else ``cpu``; asking for ``cuda``
where there is none is an error, never a silent fallback. The checkpoint records the device that
ran, and the world size.

Data parallel: ``accelerate launch --multi_gpu --num_processes N -m ilgate train …`` (or
``torchrun``) starts N processes; each sees WORLD_SIZE/RANK in its environment and trains one
replica (``--multi_gpu`` without GPUs gives N CPU processes over gloo: how the tests run it).
Every step has one global batch of ``batch_size`` frames — the same batch a single process
would draw — and replica r takes every N-th of its frames from the r-th; the replicas' gradients
are averaged (one all-reduce of a flat buffer) before the clip and the optimizer step, so each
step is a step on the global batch's mean loss, whatever N. Dropout noise is drawn per replica.
Rank 0 alone writes saved state, the checkpoint and progress.

Reproducibility: a run is bit-for-bit repeatable for a fixed world size and device kind (same
batches, same per-replica seeds, a fixed reduction order). Across world sizes it is not: each
replica averages its own share of the loss and the all-reduce sums in another order (float
addition is not associative), and the dropout masks differ; the batches, the schedule and the
objective are the same, so runs agree to rounding at the first step and statistically after.
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass

import numpy as np
import torch

from ilgate.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")


def cuda_available() -> bool:
    return torch.cuda.is_available()


def resolve_device(requested: str, source: str = "train.device") -> str:
    """'cpu' or 'cuda' for a requested 'auto' | 'cpu' | 'cuda'; ConfigError for a missing GPU."""
    if requested not in DEVICES:
        raise ConfigError(f"{source} must be one of {', '.join(DEVICES)}, got {requested!r}")
    if requested == "auto":
        return "cuda" if cuda_available() else "cpu"
    if requested == "cuda" and not cuda_available():
        built = torch.version.cuda or "no CUDA"
        raise ConfigError(
            f"{source} is 'cuda' but torch sees no CUDA device here (torch {torch.__version__}, "
            f"built with {built}); use 'cpu', or 'auto' to take a GPU only when there is one"
        )
    return requested


def launched_world_size() -> int:
    """Processes of this run, as a launcher (accelerate launch, torchrun) announces it."""
    try:
        return max(1, int(os.environ.get("WORLD_SIZE", "1")))
    except ValueError:
        raise ConfigError(f"WORLD_SIZE must be an integer, got {os.environ['WORLD_SIZE']!r}") from None


def launched_main() -> bool:
    """This process is a launched run's rank 0 (or not launched at all)."""
    return os.environ.get("RANK", "0") == "0"


@dataclass
class Replicas:
    """This process's place among the data-parallel replicas of one run (world_size 1: alone)."""

    rank: int = 0
    world_size: int = 1
    device: str = "cpu"  # the torch device string this replica computes on
    accelerator: object | None = None  # accelerate.Accelerator when world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def shard(self, indices):
        """This replica's frames of a global batch (every world_size-th, from its rank)."""
        return indices if self.world_size == 1 else indices[self.rank::self.world_size]

    def step_seed(self, seed: int, step: int) -> int:
        """torch's seed for step ``step``: decorrelated across steps, seeds and replicas, stable
        across runs (replica 0's is a single process's: a run alone keeps its numbers)."""
        key = [seed, step] if self.rank == 0 else [seed, step, self.rank]
        return int(np.random.SeedSequence(key).generate_state(1, np.uint64)[0] >> 1)

    def average_gradients(self, module: torch.nn.Module) -> None:
        if self.world_size == 1:
            return
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        torch.distributed.all_reduce(flat)
        flat /= self.world_size
        at = 0
        for g in grads:
            g.copy_(flat[at:at + g.numel()].view_as(g))
            at += g.numel()

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        """The mean over replicas of each value (loss components of equal shares: the global mean)."""
        if self.world_size == 1:
            return values
        names = sorted(values)
        t = torch.tensor([values[k] for k in names], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(t)
        return dict(zip(names, (t / self.world_size).tolist(), strict=True))

    def sum(self, values: dict[str, float]) -> dict[str, float]:
        if self.world_size == 1:
            return values
        names = sorted(values)
        t = torch.tensor([values[k] for k in names], dtype=torch.float64, device=self.device)
        torch.distributed.all_reduce(t)
        return dict(zip(names, t.tolist(), strict=True))

    def any(self, flag: bool) -> bool:
        """True on every replica when it is True on one (e.g. Ctrl-C reached one process first)."""
        if self.world_size == 1:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return bool(t.item())

    def same_start(self, module: torch.nn.Module) -> None:
        """Every replica starts from rank 0's weights (they are seeded alike; this makes it so)."""
        if self.world_size == 1:
            return
        with torch.no_grad():
            for p in module.parameters():
                torch.distributed.broadcast(p.data, src=0)

    def from_main(self, value):
        """Rank 0's ``value`` on every replica (a picklable object, e.g. a checkpoint id)."""
        if self.world_size == 1:
            return value
        box = [value]
        torch.distributed.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self) -> None:
        if self.world_size > 1:
            torch.distributed.barrier()


ALONE = Replicas()


def _destroy_process_group() -> None:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def replicas(device: str, batch_size: int) -> Replicas:
    """This process's Replicas: alone, or one of WORLD_SIZE started by accelerate / torchrun."""
    world = launched_world_size()
    if world == 1:
        return Replicas(device=device)
    if batch_size % world:
        raise ConfigError(
            f"batch_size must be a multiple of the world size (each replica takes an equal share), "
            f"got {batch_size} and {world}"
        )
    from accelerate import Accelerator  # heavy; only a launched run needs it

    accelerator = Accelerator(cpu=device == "cpu")
    # Tear the process group down before the interpreter does: left to interpreter shutdown,
    # gloo's threads are destroyed still joinable and a replica dies in std::terminate (SIGABRT,
    # seen on CI after a finished run), failing a launch whose checkpoint was already written.
    atexit.register(_destroy_process_group)
    if device == "cuda" and torch.cuda.device_count() < accelerator.num_processes:
        raise ConfigError(f"{accelerator.num_processes} processes on cuda need as many GPUs; torch sees "
                          f"{torch.cuda.device_count()}")
    if device == "cuda":
        torch.cuda.set_device(accelerator.local_process_index)
    return Replicas(rank=accelerator.process_index, world_size=accelerator.num_processes,
                    device="cuda" if device == "cuda" else "cpu", accelerator=accelerator)
