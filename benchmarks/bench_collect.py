"""Collection rate of `ilgate collect` against raw robosuite stepping, in the same process.

    python benchmarks/bench_collect.py [--task lift|square] [--episodes N] [--seed S]

Three timings over the same episodes (same seeds, same scenes, same frame counts):
  raw      robosuite.make per scene + reset + step per frame, replaying the `sent_action`s the
           collector recorded (same controller, same physics workload; no ilgate code at all)
  sim      ilgate's SimEnv + expert + projection + bias, nothing written
  collect  `ilgate.sim.collect.collect` end to end (lerobot writer, sidecar, atomic rename)
Overhead = time(collect) / time(raw) - 1. Imports and numba compilation are warmed first; the
three are interleaved --repeat times and each keeps its best time (the cores are shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from ilgate.sim import tasks  # noqa: E402
from ilgate.sim.collect import assignment, collect, run_episode  # noqa: E402
from ilgate.sim.envs import SETTLE_STEPS, make_env  # noqa: E402
from ilgate.sim.tasks import SCENES, SENT_KEY  # noqa: E402


def warm(task: str) -> None:
    """Pay imports and robosuite's one-off numba compilation before any clock starts."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401

    env = make_env(task, 0)
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.zeros(7))
    env.close()


class WriterTimer:
    """CPU seconds spent inside lerobot's writer calls during `collect`: an attribution that
    holds even when the end-to-end comparison drowns in other processes' noise."""

    METHODS = ("create", "add_frame", "save_episode", "finalize")

    def __init__(self):
        self.cpu = 0.0

    def __enter__(self):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.saved = {m: LeRobotDataset.__dict__[m] for m in self.METHODS}
        for name, original in self.saved.items():
            setattr(LeRobotDataset, name, self._timed(original))
        return self

    def _timed(self, original):
        fn = original.__func__ if isinstance(original, classmethod) else original

        def timed(*args, **kwargs):
            t0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.cpu += time.process_time() - t0

        return classmethod(timed) if isinstance(original, classmethod) else timed

    def __exit__(self, *exc):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        for name, original in self.saved.items():
            setattr(LeRobotDataset, name, original)


def recorded(out: Path) -> list[np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    table = LeRobotDataset("bench/collect", root=out).hf_dataset.with_format("numpy")
    sent, ep = np.stack(table[SENT_KEY]), np.asarray(table["episode_index"])
    return [sent[ep == i] for i in range(int(ep.max()) + 1)]


class Clock:
    """Wall and process-CPU seconds: on shared cores the CPU time is the steadier comparison."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu


def time_raw(task: str, seed: int, actions: list[np.ndarray]) -> Clock:
    import robosuite

    spec = tasks.get_task(task)
    clock = Clock().__enter__()
    envs = {}
    for i, acts in enumerate(actions):
        scene = assignment(spec, i)["scene"]
        if scene not in envs:
            envs[scene] = robosuite.make(
                spec.env_name, robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                use_camera_obs=False, control_freq=tasks.FPS, horizon=10 * spec.horizon, ignore_done=True,
                hard_reset=False, table_friction=(SCENES[scene].table_friction, 0.005, 0.0001), seed=seed + i)
        env = envs[scene]
        # Same placement as the collected episode (SimEnv's seeding), so the replayed actions
        # grasp the same object and the contact work is the same.
        env.rng.bit_generator.state = np.random.default_rng(seed + i).bit_generator.state
        env.reset()
        for _ in range(SETTLE_STEPS):  # SimEnv settles the object too; same work on both sides
            env.step(np.zeros(7))
        for a in acts:
            env.step(a.astype(np.float64))
    clock.__exit__()
    return clock


def time_sim(task: str, seed: int, episodes: int) -> Clock:
    spec = tasks.get_task(task)
    clock = Clock().__enter__()
    envs = {}
    for i in range(episodes):
        g = assignment(spec, i)
        if g["scene"] not in envs:
            envs[g["scene"]] = make_env(spec, seed + i, scene=g["scene"])
        run_episode(envs[g["scene"]], spec.make_expert(g["operator"]), g["calibration_epoch"], seed + i)
    clock.__exit__()
    return clock


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="lift", choices=sorted(tasks.TASKS))
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2, help="interleaved repetitions; the best of each is kept")
    args = ap.parse_args(argv)
    warm(args.task)
    # Other processes share these cores: interleave the three and keep each one's best time.
    best = {"raw": [np.inf, np.inf], "sim": [np.inf, np.inf], "collect": [np.inf, np.inf]}

    def keep(name: str, clock: Clock) -> None:
        best[name] = [min(best[name][0], clock.wall), min(best[name][1], clock.cpu)]

    writer_cpu = np.inf
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "ds"
            with Clock() as clock, WriterTimer() as writer:
                summary = collect(args.task, args.episodes, args.seed, out, progress=False)
            keep("collect", clock)
            writer_cpu = min(writer_cpu, writer.cpu)
            actions = recorded(out)
        keep("raw", time_raw(args.task, args.seed, actions))
        keep("sim", time_sim(args.task, args.seed, args.episodes))
    frames = summary["frames"]
    print(
        f"task {args.task}, {args.episodes} episodes, {frames} frames, success "
        f"{summary['successes']}/{args.episodes}, best of {args.repeat}, torch threads "
        f"{torch.get_num_threads()}"
    )
    print(f"  {'':22s} {'wall s':>8s} {'frames/s':>9s} {'cpu s':>8s} {'frames/cpu-s':>13s}")
    for name, label in (
        ("raw", "raw robosuite"),
        ("sim", "ilgate SimEnv+expert"),
        ("collect", "ilgate collect"),
    ):
        wall, cpu = best[name]
        print(f"  {label:22s} {wall:8.2f} {frames / wall:9.1f} {cpu:8.2f} {frames / cpu:13.1f}")
    for name, label in (("sim", "SimEnv+expert"), ("collect", "collect")):
        wall = 100 * (best[name][0] / best["raw"][0] - 1)
        cpu = 100 * (best[name][1] / best["raw"][1] - 1)
        print(f"  overhead of {label:14s} over raw: wall {wall:+.1f} %, cpu {cpu:+.1f} %  (target <= 15 %)")
    print(
        f"  of which inside lerobot's writer: {writer_cpu:.2f} cpu s = "
        f"{100 * writer_cpu / best['raw'][1]:.1f} % of raw ({1e3 * writer_cpu / args.episodes:.0f} ms an "
        "episode)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
