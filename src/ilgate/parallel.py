"""Rollouts on every core: the same jobs in this process, on a pool of worker processes, or as Ray tasks.

A gate's episodes are independent given their seeds: ``map_jobs(fn, jobs, parallel)`` runs
``fn(job, local)`` for every job and returns the results in job order, whatever ran them, so
the report is the same bits on one worker, on two, or through Ray (tests check the digest).
``local`` is a per-worker cache (``local.get(key, factory)``): each worker builds its own
MuJoCo/robosuite environment once and reuses it for every job it runs; whatever the cache
holds is closed when the pool ends.

- ``executor = "local"`` (the default): ``workers`` processes forked from this one, so they
  inherit the loaded policies and everything the job closes over (nothing is pickled on the
  way in; results come back pickled through the pool's pipe, never from a file). One worker,
  or one job, runs in this process with no pool at all. Each worker pins torch's intra-op
  threads (``threads``, one by default): two workers on two cores do not oversubscribe them,
  and a network's arithmetic does not depend on how many workers there are (this process's
  inference is pinned to the same single thread by ``policies.checkpoint``).
- ``executor = "ray"``: the same jobs as Ray tasks on the cluster at ``ray_address`` (or
  ``RAY_ADDRESS``; none: a local one started for the run). The job function and what it
  closes over travel with cloudpickle, as Ray does; Ray is imported only here and only then.

What the pool returns are plain results; the caller alone writes files, so a worker that
dies leaves nothing half-written (the error reaches the caller as an ``ExecutorError``).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
import warnings
from collections.abc import Callable, Hashable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from ilgate.errors import ConfigError, IlgateError

J = TypeVar("J")
R = TypeVar("R")
EXECUTORS = ("local", "ray")
RAY_CONNECT_TIMEOUT_S = 5.0  # a Ray address that accepts no connection within this is an error


class ExecutorError(IlgateError):
    """A worker failed in a way that is not one of ilgate's own errors (it died, Ray refused)."""


def available_cores() -> int:
    """The cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Parallel:
    """How a gate's jobs are spread. Not part of any hashed input: it changes wall time only."""

    workers: int = 1
    executor: Literal["local", "ray"] = "local"
    ray_address: str | None = None
    threads: int = 1  # torch intra-op threads per worker

    def __post_init__(self) -> None:
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ConfigError(f"--workers must be a whole number >= 1, got {self.workers!r}")
        if self.executor not in EXECUTORS:
            raise ConfigError(f"unknown executor {self.executor!r} (known: {', '.join(EXECUTORS)})")
        if self.threads < 1:
            raise ConfigError(f"threads per worker must be >= 1, got {self.threads!r}")

    @classmethod
    def auto(
        cls, workers: int | None = None, executor: str = "local", ray_address: str | None = None
    ) -> Parallel:
        """``workers`` None: every available core."""
        return cls(workers=available_cores() if workers is None else workers, executor=executor,  # type: ignore[arg-type]
                   ray_address=ray_address)

    def describe(self) -> str:
        if self.executor == "ray":
            return f"ray ({self.ray_address or os.environ.get('RAY_ADDRESS') or 'local cluster'})"
        return f"{self.workers} worker{'s' if self.workers != 1 else ''}"


SERIAL = Parallel()


class WorkerLocal:
    """What one worker builds once and reuses across its jobs (its environment)."""

    def __init__(self) -> None:
        self._items: dict[Hashable, Any] = {}

    def get(self, key: Hashable, factory: Callable[[], Any]) -> Any:
        if key not in self._items:
            self._items[key] = factory()
        return self._items[key]

    def close(self) -> None:
        items, self._items = self._items, {}
        for item in items.values():
            close = getattr(item, "close", None)
            if callable(close):
                close()


Advance = Callable[[int], None]


def map_jobs(fn: Callable[[J, WorkerLocal], R], jobs: Sequence[J], parallel: Parallel = SERIAL,
             advance: Advance | None = None, resources: dict[str, float] | None = None) -> list[R]:
    """``[fn(job, local) for job in jobs]``, spread as ``parallel`` says; results in job order.

    ``advance(1)`` is called in this process as each job finishes (a progress bar's step).
    ``resources``: what one job needs from a Ray cluster (``{"num_cpus": 2, "num_gpus": 1}``;
    default one CPU); the local pool runs one job per worker whatever they say.
    """
    jobs = list(jobs)
    tick = advance or (lambda _n: None)
    if not jobs:
        return []
    if parallel.executor == "ray":
        return _map_ray(fn, jobs, parallel, tick, resources or {"num_cpus": 1})
    if parallel.workers == 1 or len(jobs) == 1:
        return _map_here(fn, jobs, parallel, tick)
    return _map_forked(fn, jobs, parallel, tick)


# ---- in this process -------------------------------------------------------------------------
@contextmanager
def pinned_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads pinned to ``n`` for the block (put back after)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _map_here(fn, jobs, parallel: Parallel, tick: Advance) -> list:
    local = WorkerLocal()
    out = []
    try:
        with pinned_threads(parallel.threads):
            for job in jobs:
                out.append(fn(job, local))
                tick(1)
    finally:
        local.close()
    return out


# ---- forked worker processes ---------------------------------------------------------------
# The job function of the pool being started; a forked child inherits it (and what it closes
# over) without pickling. Pools are started one at a time (``_FORK_LOCK``).
_TASK: Callable | None = None
_LOCAL: WorkerLocal | None = None
_FORK_LOCK = threading.Lock()


def _worker_init(threads: int) -> None:
    global _LOCAL
    import torch

    torch.set_num_threads(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    _LOCAL = WorkerLocal()


def _worker_run(item: tuple[int, Any]) -> tuple[int, Any]:
    index, job = item
    assert _TASK is not None and _LOCAL is not None
    return index, _TASK(job, _LOCAL)


def _map_forked(fn, jobs, parallel: Parallel, tick: Advance) -> list:
    global _TASK
    if "fork" not in multiprocessing.get_all_start_methods():
        raise ConfigError("--workers > 1 needs the 'fork' start method (Linux, macOS); use --workers 1")
    results: list[Any] = [None] * len(jobs)
    with _FORK_LOCK:
        _TASK = fn
        try:
            with warnings.catch_warnings():
                # Python 3.12 warns on every fork of a process with threads (torch's, rich's
                # refresher). The children touch neither: they run jobs and return results.
                warnings.simplefilter("ignore", DeprecationWarning)
                # concurrent.futures, not multiprocessing.Pool: a worker that dies (a segfault in
                # the simulator, the OOM killer) breaks the pool and fails the run at once
                # instead of leaving its job waited on for ever.
                pool = ProcessPoolExecutor(max_workers=min(parallel.workers, len(jobs)),
                                           mp_context=multiprocessing.get_context("fork"),
                                           initializer=_worker_init, initargs=(parallel.threads,))
                futures = {pool.submit(_worker_run, (i, job)): i for i, job in enumerate(jobs)}
            try:
                for future in as_completed(futures):
                    index, value = future.result()
                    results[index] = value
                    tick(1)
            except IlgateError:
                raise
            except BrokenProcessPool as exc:
                raise ExecutorError(f"a worker process died ({exc}); nothing was written") from exc
            except Exception as exc:
                raise ExecutorError(f"a worker process failed: {type(exc).__name__}: {exc}") from exc
            finally:
                for future in futures:
                    future.cancel()
                pool.shutdown(wait=True, cancel_futures=True)
        finally:
            _TASK = None
    return results


# ---- Ray ------------------------------------------------------------------------------------
def _ray_run(fn, job, threads: int):
    """One job inside a Ray worker process: its own per-process cache, like a pool worker, and
    torch pinned to the CPUs the task asked for."""
    global _LOCAL
    import torch

    torch.set_num_threads(threads)
    if _LOCAL is None:
        _LOCAL = WorkerLocal()
    return fn(job, _LOCAL)


def connect(parallel: Parallel) -> None:
    """Join the Ray cluster now when ``parallel`` asks for Ray (a bad address fails before any work)."""
    if parallel.executor == "ray":
        _connect_ray(parallel)


def _connect_ray(parallel: Parallel):
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(
            "--executor ray needs Ray: pip install 'ilgate[ray]' (make setup installs it)"
        ) from exc
    if ray.is_initialized():
        return ray
    address = parallel.ray_address or os.environ.get("RAY_ADDRESS")
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
    if address:
        _check_reachable(address)
        kwargs["address"] = address
    else:
        kwargs["num_cpus"] = parallel.workers
    try:
        ray.init(**kwargs)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError for a bad address
        raise ExecutorError(f"cannot connect to Ray at {address or 'a new local cluster'}: "
                            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from exc
    return ray


def ray_has_gpus(parallel: Parallel) -> bool:
    """Whether the Ray cluster ``parallel`` names offers any GPU (connecting to it if needed)."""
    ray = _connect_ray(parallel)
    return float(ray.cluster_resources().get("GPU", 0)) > 0


def _check_reachable(address: str) -> None:
    """A Ray address host:port that accepts no TCP connection within the bound is an error now,
    not after Ray's own retries (minutes)."""
    import socket

    if address == "auto":  # Ray finds the cluster this node belongs to, or says it has none
        return
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"Ray address {address!r} is not host:port (or ray://host:port, or auto)")
    deadline = time.monotonic() + RAY_CONNECT_TIMEOUT_S
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=2.0):
                return
        except OSError as exc:
            last = exc
            time.sleep(0.5)
    raise ExecutorError(f"Ray at {address} does not answer ({last})")


def _map_ray(fn, jobs, parallel: Parallel, tick: Advance, resources: dict[str, float]) -> list:
    ray = _connect_ray(parallel)
    # A task that dies (a node lost) is retried: every job here is a pure function of its inputs
    # (a rollout of a seed, a training run that resumes from its own saved state), so a retry
    # gives the same result and writes the same content-addressed files.
    remote = ray.remote(max_retries=2, **resources)(_ray_run)
    threads = max(1, int(resources.get("num_cpus", 1)))
    fn_ref = ray.put(fn)
    pending = {remote.remote(fn_ref, job, threads): i for i, job in enumerate(jobs)}
    results: list[Any] = [None] * len(jobs)
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                results[i] = _ray_get(ray, ref)
                tick(1)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return results


def _ray_get(ray, ref):
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)  # the task's own exception, as it raised it
        if isinstance(cause, IlgateError):
            raise cause from None
        what = f"{type(cause).__name__}: {cause}" if cause is not None else str(exc).splitlines()[0]
        raise ExecutorError(f"a Ray task failed: {what}") from exc
    except ray.exceptions.RayError as exc:
        raise ExecutorError(f"a Ray task failed: {type(exc).__name__}: {str(exc).splitlines()[0]}") from exc
