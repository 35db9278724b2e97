"""The rollout pool's mechanics: job order, per-worker caches, pinned threads, errors."""

from __future__ import annotations

import os

import pytest
import torch

from ilgate.errors import ConfigError, IntegrityError
from ilgate.parallel import SERIAL, ExecutorError, Parallel, WorkerLocal, available_cores, map_jobs


class Closeable:
    closed = 0

    def __init__(self) -> None:
        self.pid = os.getpid()

    def close(self) -> None:
        Closeable.closed += 1


def _job(job: int, local: WorkerLocal) -> tuple[int, int, int, int]:
    made = local.get("thing", Closeable)
    return job * job, made.pid, os.getpid(), torch.get_num_threads()


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_results_come_back_in_job_order_whoever_ran_them(workers):
    ticks = []
    out = map_jobs(_job, list(range(7)), Parallel(workers=workers), ticks.append)
    assert [o[0] for o in out] == [j * j for j in range(7)]
    assert ticks == [1] * 7  # one progress step per finished job, in this process
    assert all(made == ran for _, made, ran, _ in out)  # each worker used the cache it built
    assert all(threads == 1 for *_, threads in out)  # torch pinned to one thread per worker
    pids = {ran for _, _, ran, _ in out}
    if workers == 1:
        assert pids == {os.getpid()}  # no pool at all
    else:
        assert os.getpid() not in pids and 1 <= len(pids) <= workers


def test_the_serial_path_closes_its_cache_and_restores_threads():
    before_threads, before_closed = torch.get_num_threads(), Closeable.closed
    torch.set_num_threads(2)
    try:
        map_jobs(_job, [1, 2, 3], SERIAL)
        assert torch.get_num_threads() == 2
        assert Closeable.closed == before_closed + 1  # one object built, reused, closed once
    finally:
        torch.set_num_threads(before_threads)


def _fails(job: int, local: WorkerLocal) -> int:
    if job == 3:
        raise IntegrityError(f"job {job} found a bad file")
    if job == 4:
        raise KeyError("not ilgate's")
    return job


@pytest.mark.parametrize("workers", [1, 2])
def test_an_ilgate_error_in_a_worker_reaches_the_caller_as_itself(workers):
    with pytest.raises(IntegrityError, match="job 3 found a bad file"):
        map_jobs(_fails, [0, 1, 2, 3], Parallel(workers=workers))


def test_any_other_failure_in_a_worker_is_an_executor_error():
    with pytest.raises(ExecutorError, match="a worker process failed: KeyError"):
        map_jobs(_fails, [0, 4, 1], Parallel(workers=2))


def test_no_jobs_is_no_pool():
    assert map_jobs(_job, [], Parallel(workers=2)) == []


@pytest.mark.parametrize("kwargs, message", [
    ({"workers": 0}, "--workers must be a whole number >= 1, got 0"),
    ({"workers": -2}, "--workers must be a whole number >= 1, got -2"),
    ({"executor": "dask"}, "unknown executor 'dask' (known: local, ray)"),
])
def test_bad_settings_are_config_errors(kwargs, message):
    with pytest.raises(ConfigError) as err:
        Parallel(**kwargs)
    assert str(err.value) == message


def test_auto_uses_every_available_core():
    assert Parallel.auto().workers == available_cores() == len(os.sched_getaffinity(0))
    assert Parallel.auto(1).workers == 1


def _dies(job: int, local: WorkerLocal) -> int:
    if job == 2:
        os._exit(9)  # a worker killed mid-job (a simulator segfault, the OOM killer)
    return job


def test_a_worker_that_dies_fails_the_run_instead_of_hanging():
    with pytest.raises(ExecutorError, match="a worker process died"):
        map_jobs(_dies, [0, 1, 2, 3], Parallel(workers=2))
