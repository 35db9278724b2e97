"""What a camera costs: rendering, writing and decoding Lift's 84x84 frames against bare MuJoCo and lerobot.

    python benchmarks/bench_cameras.py [--episodes 4] [--frames 60] [--ticks 60] [--repeats 3]
        [--cameras agentview:84x84[,robot0_eye_in_hand:84x84]] [--no-llvmpipe] [--json OUT]

Everything runs on a tiny dataset this script collects itself (``--episodes`` scripted Lift
episodes, ``ilgate.sim.collect.collect``, in a temporary folder). The first camera of ``--cameras``
is the one compared; a second one adds the all-cameras rows.

1. render (ms a frame, median over ``--frames`` recorded states x ``--repeats``, the renderers
   in alternating blocks over the same states of one model):
   a. bare ``mujoco.Renderer(model, H, W)`` created the plain way, on the model's own offscreen
      settings (robosuite's 640x480 buffer, 4 samples), ``update_scene`` + ``render``;
   b. ilgate's ``CameraRenderer`` (buffer sized to the camera, no multisampling);
   c. ilgate's whole per-frame camera cost in collection: (b) + lerobot's writer cost of the image
      (``add_frame``'s PNG write, the episode's AV1 encode, image statistics), the latter measured
      by writing the same pre-rendered episodes through ilgate's ``DatasetWriter`` with and
      without the camera feature (best of ``--repeats``; the difference over the frame count).
      Cross-check (c'): ``collect`` with and without the first camera (one run each), the
      difference per frame.
   Target: (c)/(a) <= 1.3.
2. decode (frames/s over every frame of the collected episodes, one camera): ilgate's
   ``read_frames`` against ``LeRobotDataset(repo_id, root=…, video_backend="pyav")`` iterating
   ``ds[i]`` over the same rows (which also returns the row's other columns). Target >= 1.0.
3. gate (``make_env`` stepped with zero actions): ms a tick and s an episode (reset + ``--ticks``
   ticks) with no camera, the first camera and every camera; best of ``--repeats``, interleaved.
4. llvmpipe threads (unless ``--no-llvmpipe``): (a) and (b) in a fresh process with
   ``LP_NUM_THREADS=1`` and with it unset (Mesa then uses one thread per core); the variable is
   read when the GL context is made, hence the subprocesses.
Wall-clock times: the cores are shared, so each figure is a median or a best of interleaved runs.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ilgate.sim.cameras import CameraRenderer, CameraSpec, camera_cards, parse_cameras  # noqa: E402
from ilgate.sim.collect import assignment, run_episode  # noqa: E402
from ilgate.sim.envs import make_env, task_card  # noqa: E402
from ilgate.sim.tasks import get_task  # noqa: E402

TASK = "lift"
STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # enough to redraw a recorded tick exactly


def median_ms(times: list[float]) -> float:
    return 1e3 * statistics.median(times)


def bare_renderer(model, defaults: tuple[int, int, int], cam: CameraSpec) -> mujoco.Renderer:
    """``mujoco.Renderer(model, H, W)`` on the model's own offscreen settings (the MjrContext reads
    them once, here; a CameraRenderer made on the same model afterwards does not change it)."""
    saved = (model.vis.global_.offwidth, model.vis.global_.offheight, model.vis.quality.offsamples)
    model.vis.global_.offwidth, model.vis.global_.offheight, model.vis.quality.offsamples = defaults
    try:
        return mujoco.Renderer(model, cam.height, cam.width)
    finally:
        model.vis.global_.offwidth, model.vis.global_.offheight, model.vis.quality.offsamples = saved


def offscreen_defaults() -> tuple[int, int, int]:
    env = make_env(TASK, 0)
    m = env.raw.sim.model._model
    out = (int(m.vis.global_.offwidth), int(m.vis.global_.offheight), int(m.vis.quality.offsamples))
    env.close()
    return out


def time_renders(draw, model, data, states: list[np.ndarray]) -> list[float]:
    """Seconds of ``draw(data)`` at each recorded state (the state set and forwarded off the clock)."""
    out = []
    for s in states:
        mujoco.mj_setState(model, data, s, STATE)
        mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        draw(data)
        out.append(time.perf_counter() - t0)
    return out


# ---- 1. rendering + writing ----------------------------------------------------------------
def record_episodes(specs: list[CameraSpec], episodes: int, seed: int):
    """Scripted episodes rendered through SimEnv's camera path: their frames and each tick's state."""
    task = get_task(TASK)
    env = make_env(task, seed, cameras=specs)
    model = env.raw.sim.model._model
    frames: list[list[dict]] = []
    states: list[np.ndarray] = []
    for i in range(episodes):
        g = assignment(task, i)
        ep: list[dict] = []

        def keep(frame: dict, ep=ep) -> None:
            ep.append(frame)
            s = np.empty(mujoco.mj_stateSize(model, STATE))
            mujoco.mj_getState(model, env.raw.sim.data._data, s, STATE)
            states.append(s)

        run_episode(env, task.make_expert(g["operator"]), g["calibration_epoch"], seed + i, keep)
        frames.append(ep)
    return env, frames, states


def bench_render(env, specs: list[CameraSpec], states: list[np.ndarray], repeats: int,
                 defaults: tuple[int, int, int]) -> dict:
    model = env.raw.sim.model._model
    data = mujoco.MjData(model)  # the env's own data stays untouched
    cam = specs[0]
    bare = bare_renderer(model, defaults, cam)
    ours = CameraRenderer(model, [cam])
    every = CameraRenderer(model, specs) if len(specs) > 1 else None

    def draw_bare(d):
        bare.update_scene(d, camera=cam.name)
        return bare.render()

    draws = {"bare": draw_bare, "ilgate": ours.render}
    if every is not None:
        draws["ilgate_all"] = every.render
    times: dict[str, list[float]] = {k: [] for k in draws}
    try:
        for draw in draws.values():  # each context's first frames compile llvmpipe's shaders
            time_renders(draw, model, data, states[:3])
        for r in range(repeats):
            order = list(draws) if r % 2 == 0 else list(reversed(draws))
            for name in order:
                times[name] += time_renders(draws[name], model, data, states)
        mujoco.mj_setState(model, data, states[len(states) // 2], STATE)
        mujoco.mj_forward(model, data)
        diff = float(np.abs(draw_bare(data).astype(np.int16) - ours.render(data)[cam.key]).mean())
    finally:
        bare.close()
        ours.close()
        if every is not None:
            every.close()
    return {"ms": {k: median_ms(v) for k, v in times.items()},
            "mean_ms": {k: 1e3 * float(np.mean(v)) for k, v in times.items()},
            "n": {k: len(v) for k, v in times.items()}, "pixel_mean_abs_diff": diff}


def write_once(frames: list[list[dict]], specs: list[CameraSpec], out: Path) -> float:
    from ilgate.sim.writer import DatasetWriter

    task = get_task(TASK)
    card = task_card(task)
    if specs:
        card = card.model_copy(update={"cameras": camera_cards(specs)})
    keys = {s.key for s in specs}
    t0 = time.perf_counter()
    with DatasetWriter(out, card, f"ilgate/{TASK}", task.instruction) as w:
        for ep in frames:
            for f in ep:
                w.add({k: v for k, v in f.items() if not k.startswith("observation.images.") or k in keys})
            w.end_episode()
        w.commit({str(i): {} for i in range(len(frames))})
    wall = time.perf_counter() - t0
    shutil.rmtree(out)
    return wall


def bench_write(frames: list[list[dict]], cam: CameraSpec, repeats: int, tmp: Path) -> dict:
    # The first write pays lerobot's, datasets' and torch's lazy imports and the encoder's start-up.
    write_once(frames[:1], [cam], tmp / "write-warm")
    best = {"camera": np.inf, "none": np.inf}
    for r in range(repeats):
        for name in (("camera", "none") if r % 2 == 0 else ("none", "camera")):
            best[name] = min(best[name], write_once(frames, [cam] if name == "camera" else [],
                                                    tmp / f"write-{name}-{r}"))
    n = sum(len(ep) for ep in frames)
    return {"frames": n, "camera_s": best["camera"], "none_s": best["none"],
            "image_ms": 1e3 * (best["camera"] - best["none"]) / n}


def bench_collect(episodes: int, seed: int, cameras: str, tmp: Path) -> tuple[Path, dict]:
    from ilgate.sim.collect import collect

    walls = {}
    for name, cams in (("none", None), ("camera", cameras)):
        out = tmp / f"collect-{name}"
        t0 = time.perf_counter()
        summary = collect(TASK, episodes, seed, out, progress=False, cameras=cams)
        walls[name] = time.perf_counter() - t0
    shutil.rmtree(tmp / "collect-none")
    n = summary["frames"]
    return tmp / "collect-camera", {"frames": n, "successes": summary["successes"],
                                    "camera_s": walls["camera"], "none_s": walls["none"],
                                    "camera_ms": 1e3 * (walls["camera"] - walls["none"]) / n}


# ---- 2. decoding -----------------------------------------------------------------------------
def bench_decode(root: Path, key: str, episodes: int, repeats: int) -> dict:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilgate.release.frames import read_frames

    eps = list(range(episodes))
    best, images = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        images = read_frames(root, [key], eps).images[key]  # (N, H, W, 3) uint8
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    ds = LeRobotDataset(f"ilgate/{TASK}", root=root, video_backend="pyav")
    load_s = time.perf_counter() - t0
    rows = len(ds)
    if rows != len(images):
        raise SystemExit(f"lerobot sees {rows} rows, read_frames {len(images)}")
    t0 = time.perf_counter()
    worst = 0
    for i in range(rows):
        img = ds[i][key]  # (3, H, W) float in [0, 1]
        theirs = (img.permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
        worst = max(worst, int(np.abs(theirs.astype(np.int16) - images[i]).max()))
    lerobot_s = time.perf_counter() - t0
    return {"frames": rows, "ilgate_s": best, "ilgate_fps": rows / best, "lerobot_s": lerobot_s,
            "lerobot_fps": rows / lerobot_s, "lerobot_load_s": load_s, "max_abs_pixel_diff": worst}


# ---- 3. the gate's stepping --------------------------------------------------------------------
def bench_gate(specs: list[CameraSpec], ticks: int, repeats: int, seed: int) -> dict:
    variants = {"none": [], "camera": specs[:1]}
    if len(specs) > 1:
        variants["all"] = specs
    envs = {name: make_env(TASK, seed, cameras=cams) for name, cams in variants.items()}
    zero = np.zeros(7)
    best = {name: [np.inf, np.inf] for name in envs}  # (s an episode, s a tick)
    try:
        for env in envs.values():
            env.reset(seed=seed)
            env.step(zero)
        for r in range(repeats):
            for name in (list(envs) if r % 2 == 0 else list(reversed(envs))):
                env = envs[name]
                t0 = time.perf_counter()
                env.reset(seed=seed + r)
                t1 = time.perf_counter()
                for _ in range(ticks):
                    env.step(zero)
                t2 = time.perf_counter()
                best[name] = [min(best[name][0], t2 - t0), min(best[name][1], (t2 - t1) / ticks)]
    finally:
        for env in envs.values():
            env.close()
    return {name: {"episode_s": ep, "tick_ms": 1e3 * tick} for name, (ep, tick) in best.items()}


# ---- 4. llvmpipe threads -------------------------------------------------------------------------
def bare_only(frames: int, defaults: tuple[int, int, int]) -> dict:
    """(a) and (b) on a few states of one scripted episode: run in a fresh process by bench_llvmpipe."""
    cam = CameraSpec("agentview", 84, 84)
    env, _, states = record_episodes([], 1, 0)
    states = (states * (frames // max(len(states), 1) + 1))[:frames]
    out = bench_render(env, [cam], states, 2, defaults)["ms"]
    env.close()
    return out


def bench_llvmpipe(frames: int) -> dict:
    out = {}
    for name, value in (("unset", None), ("1", "1"), ("unset (again)", None), ("1 (again)", "1")):
        env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        if value is not None:
            env["LP_NUM_THREADS"] = value
        proc = subprocess.run([sys.executable, __file__, "--_bare-only", str(frames)], env=env,
                              capture_output=True, text=True, check=False)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            raise SystemExit(f"the LP_NUM_THREADS={value} subprocess failed: {proc.stderr[-800:]}")
        out[name] = json.loads(lines[-1])
    return out


# ---- report ----------------------------------------------------------------------------------------
def report(res: dict, cam: CameraSpec, two: bool) -> None:
    r, w, c, d, g = res["render"], res["write"], res["collect"], res["decode"], res["gate"]
    a, b = r["ms"]["bare"], r["ms"]["ilgate"]
    full, e2e = b + w["image_ms"], c["camera_ms"]
    print(f"Lift, {cam.name} {cam.height}x{cam.width}; {res['episodes']} episodes, {w['frames']} frames "
          f"({c['successes']}/{res['episodes']} successes); render over {r['n']['bare']} frames each; "
          f"load average {res['load']:.1f}")
    ow, oh, samples = res["defaults"]
    rows = [
        (f"1  (a) bare mujoco.Renderer (buffer {ow}x{oh}, {samples} samples)", f"{a:.1f} ms/frame", ""),
        ("1  (b) ilgate CameraRenderer", f"{b:.1f} ms/frame", f"(b)/(a) {b / a:.2f}x"),
    ]
    if two:
        rows.append(("1      ilgate CameraRenderer, every camera", f"{r['ms']['ilgate_all']:.1f} ms/tick",
                     f"/(a) {r['ms']['ilgate_all'] / a:.2f}x"))
    rows += [
        ("1      writer: image write + encode (writer with - without camera)",
         f"{w['image_ms']:.1f} ms/frame", f"{w['camera_s']:.2f} s vs {w['none_s']:.2f} s"),
        ("1  (c) render + image write + encode", f"{full:.1f} ms/frame",
         f"(c)/(a) {full / a:.2f}x (target <= 1.3)"),
        ("1  (c') collect with - without --cameras", f"{e2e:.1f} ms/frame",
         f"/(a) {e2e / a:.2f}x ({c['camera_s']:.1f} s vs {c['none_s']:.1f} s)"),
        ("2      ilgate read_frames", f"{d['ilgate_fps']:.0f} frames/s", ""),
        ("2      lerobot LeRobotDataset ds[i] (pyav)", f"{d['lerobot_fps']:.0f} frames/s",
         f"ilgate/lerobot {d['ilgate_fps'] / d['lerobot_fps']:.1f}x (target >= 1.0)"),
    ]
    for name, label in (("none", "no camera"), ("camera", cam.name), ("all", "every camera")):
        if name in g:
            ratio = "" if name == "none" else f"{g[name]['episode_s'] / g['none']['episode_s']:.1f}x none"
            rows.append((f"3      gate step, {label}", f"{g[name]['tick_ms']:.1f} ms/tick",
                         f"{g[name]['episode_s']:.2f} s/{res['ticks']}-tick episode  {ratio}"))
    for name, ms in res.get("llvmpipe", {}).items():
        rows.append((f"4      LP_NUM_THREADS={name}: (a) / (b)", f"{ms['bare']:.1f} / {ms['ilgate']:.1f} ms",
                     f"(b)/(a) {ms['ilgate'] / ms['bare']:.2f}x"))
    width = max(len(x[0]) for x in rows)
    for label, value, note in rows:
        print(f"  {label:{width}s}  {value:>16s}  {note}")
    print(f"  frames agree: bare vs ilgate mean |diff| {r['pixel_mean_abs_diff']:.2f}/255 (multisampling); "
          f"lerobot vs read_frames max |diff| {d['max_abs_pixel_diff']}/255; lerobot's load "
          f"{d['lerobot_load_s']:.2f} s not counted")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4, help="scripted Lift episodes collected and timed")
    ap.add_argument("--frames", type=int, default=60, help="recorded states rendered per renderer and repeat")
    ap.add_argument("--ticks", type=int, default=60, help="ticks of a gate episode")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cameras", default="agentview:84x84")
    ap.add_argument("--no-llvmpipe", action="store_true", help="skip the LP_NUM_THREADS subprocesses")
    ap.add_argument("--json", type=Path, help="also write the figures here (sorted JSON)")
    ap.add_argument("--_bare-only", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    defaults = offscreen_defaults()
    if args._bare_only:
        print(json.dumps(bare_only(args._bare_only, defaults)))
        return 0
    specs = parse_cameras(args.cameras)
    import torch

    torch.set_num_threads(1)
    res: dict = {"episodes": args.episodes, "ticks": args.ticks, "defaults": defaults,
                 "cameras": [s.key for s in specs], "load": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory(prefix="bench-cameras-") as tmp:
        env, frames, states = record_episodes(specs, args.episodes, args.seed)
        try:
            picked = states[:: max(1, len(states) // args.frames)][: args.frames]  # spread over the episodes
            res["render"] = bench_render(env, specs, picked, args.repeats, defaults)
        finally:
            env.close()
        res["write"] = bench_write(frames, specs[0], args.repeats, Path(tmp))
        del frames
        first = f"{specs[0].name}:{specs[0].height}x{specs[0].width}"  # (c') and 2. are about one camera
        root, res["collect"] = bench_collect(args.episodes, args.seed, first, Path(tmp))
        res["decode"] = bench_decode(root, specs[0].key, args.episodes, args.repeats)
    res["gate"] = bench_gate(specs, args.ticks, args.repeats, args.seed)
    if not args.no_llvmpipe:
        res["llvmpipe"] = bench_llvmpipe(min(args.frames, 30))
    report(res, specs[0], len(specs) > 1)
    if args.json:
        args.json.write_text(json.dumps(res, sort_keys=True, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
