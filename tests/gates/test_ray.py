"""The Ray executor against a real local Ray cluster on 127.0.0.1 (`ray start --head`): a gate run
through it gives the same report digest as the local pool, a ladder trains its rungs as Ray tasks
into the same store (the same checkpoint ids as training here), and an address that does not
answer is one error line, in bounded time, with nothing written (issue 12)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.gates.runner import load_inputs, run_gates
from ilgate.ladder import train_all
from ilgate.parallel import Parallel
from ilgate.train.loop import train
from ilgate.workspace import init_workspace

from .timing_world import ACT_TINY, TRAIN_TINY, gate_text, world

ray = pytest.importorskip("ray")
pytestmark = [pytest.mark.sim, pytest.mark.slow]
RAY = Path(sys.executable).with_name("ray")
COMMON = "seed = 6000000\nepisodes = 3\nhorizon = 30"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A head node on 127.0.0.1 with 2 CPUs, stopped after the module's tests."""
    port = _free_port()
    temp = tmp_path_factory.mktemp("ray")
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}
    started = subprocess.run(
        [
            str(RAY),
            "start",
            "--head",
            "--node-ip-address",
            "127.0.0.1",
            "--port",
            str(port),
            "--num-cpus",
            "2",
            "--include-dashboard",
            "false",
            "--disable-usage-stats",
            "--temp-dir",
            str(temp),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert started.returncode == 0, started.stderr[-2000:]
    address = f"127.0.0.1:{port}"
    try:
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([str(RAY), "stop", "--force"], env=env, capture_output=True, timeout=120)


def test_a_gate_run_through_ray_gives_the_local_pools_report_digest(cluster, tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    w = world()
    gates = tmp_path / "gates.toml"
    gates.write_text(gate_text("simulation", COMMON) + '[[gate]]\nname = "delay_drop"\n' + COMMON
                     + "\nlatency_steps = [0, 3]\ndrop_rates = [0.0]\nmeasure_latency = false\n")
    digests = []
    for parallel in (Parallel(workers=2), Parallel(executor="ray", ray_address=cluster)):
        inputs = load_inputs(w.ws, w.chunked.manifest.checkpoint_id, w.bc.manifest.checkpoint_id, gates)
        out = run_gates(inputs, keep_going=True, record=False, parallel=parallel)
        digests.append(json.loads(out.report_path.read_text())["digest"])
    assert digests[0] == digests[1]
    assert ray.is_initialized() and ray.cluster_resources().get("CPU") == 2  # it ran on the cluster


def test_a_ladder_trains_its_rungs_as_ray_tasks_into_the_same_store(cluster, monkeypatch):
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    w = world()
    over = {**TRAIN_TINY, "steps": 6}
    configs = {"bc": {"policy": dict(ACT_TINY), "train": over},
               "chunked": {"policy": {**ACT_TINY, "chunk_size": 4, "n_action_steps": 2}, "train": over}}
    trained = train_all(w.ws, w.release.release_id, w.processor.processor_id, configs, 1,
                           Parallel(executor="ray", ray_address=cluster))
    assert set(trained) == {("bc", 0), ("chunked", 0)}
    here = train(w.ws, "chunked", w.release.release_id, w.processor.processor_id, configs["chunked"], seed=0,
                 progress=False)  # already in the store: returned as is, or trained to the same bits
    assert trained[("chunked", 0)].checkpoint_id == here.checkpoint_id
    assert trained[("bc", 0)].stage == "bc" and trained[("bc", 0)].release_id == w.release.release_id


def test_an_ilgate_error_in_a_ray_task_reaches_the_caller_as_itself(cluster, monkeypatch):
    from ilgate.errors import IntegrityError
    from ilgate.parallel import ExecutorError, map_jobs

    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")

    def bad_file(job, local):  # nested: Ray ships it by value
        if job == 1:
            raise IntegrityError(f"job {job} found a bad file")
        return job

    def not_ours(job, local):
        raise KeyError("k")

    ray_parallel = Parallel(executor="ray", ray_address=cluster)
    with pytest.raises(IntegrityError) as err:
        map_jobs(bad_file, [0, 1, 2], ray_parallel)
    assert str(err.value) == "job 1 found a bad file"  # one line, no Ray traceback in it
    with pytest.raises(ExecutorError, match="a Ray task failed: KeyError"):
        map_jobs(not_ours, [0], ray_parallel)


def test_an_address_that_does_not_answer_is_one_error_line(tmp_path, monkeypatch):
    if ray.is_initialized():  # this process joined the module's cluster above: a fresh driver here
        ray.shutdown()

    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    before = sorted(p.relative_to(ws.root) for p in ws.root.rglob("*"))
    t0 = time.monotonic()
    res = CliRunner().invoke(app, ["gate", "run", "--checkpoint", "ckpt-ffff", "--executor", "ray",
                                   "--ray-address", f"127.0.0.1:{_free_port()}"])
    assert res.exit_code == 1
    assert res.stderr.startswith("Error: Ray at 127.0.0.1:") and "does not answer" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert time.monotonic() - t0 < 30
    assert sorted(p.relative_to(ws.root) for p in ws.root.rglob("*")) == before


@pytest.mark.parametrize("args, message", [
    (["--workers", "0"], "Error: --workers must be >= 1, got 0"),
    (["--workers", "-3"], "Error: --workers must be >= 1, got -3"),
    (["--executor", "dask"], "Error: --executor must be local or ray, got 'dask'"),
])
def test_bad_executor_settings(args, message, tmp_path, monkeypatch):
    ws = init_workspace(tmp_path / "ws")
    monkeypatch.chdir(ws.root)
    res = CliRunner().invoke(app, ["gate", "run", "--checkpoint", "ckpt-ffff", *args])
    assert res.exit_code == 2 and res.stderr.strip() == message
