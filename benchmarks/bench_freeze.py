"""Freeze throughput against its limit, a bare read + hash + write loop, on a >= 500 MB dataset.

    python benchmarks/bench_freeze.py [--size-mb 520] [--repeats 5] [--cpus 0] [--rss-size-mb 2100]

The dataset (bench-data/freeze-<size>mb/) mimics what ``ilgate collect`` writes at scale: the v3
layout, lerobot's own schema metadata (taken from a one-episode dataset written by lerobot's
writer), parquet data files of ~100 MB, the sidecar (7,976 episodes of 200 frames for 520 MB).
It is built once and reused.

Measured in one run, page cache warm, the steps of each repeat interleaved (so that a busy
machine slows them alike); medians and best of ``--repeats`` reported:
  - ``hash``: a bare ``hashlib.sha256`` read-and-hash loop (1 MiB reads) over every file;
  - ``copy``: read, hash and write every file into a fresh folder — the limit a freeze is held to
    (a freeze must read, hash and store every byte); ``copy+fsync`` adds the fsync a store that
    survives a power loss needs, as the freeze does;
  - ``freeze``: ``freeze_dataset`` into a fresh workspace (validation, train-only statistics,
    content-addressed store, hard-linked tree, manifest), with its time in the data pass
    (``scan``: read, decode, check, statistics, hash, stage) separated from the per-episode
    metadata around it (sidecar, splits, manifest).
``one core``: pinned to ``--cpus`` with ``os.sched_setaffinity`` (the freeze then uses one
hashing thread); ``all cores``: the freeze unpinned (one hashing thread per core). Ratios are
the one-core copy loop's time over the freeze's. ``--rss-size-mb``: peak RSS of one freeze of a
dataset that large, in a fresh process (0: skip).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import ilgate.release.freeze as freeze_module  # noqa: E402
from ilgate.release.freeze import FreezeOptions, freeze_dataset  # noqa: E402
from ilgate.release.synthetic import EPOCHS, OPERATORS, task_card, write_dataset  # noqa: E402
from ilgate.workspace import init_workspace  # noqa: E402

DIMS = {"observation.state": 50, "observation.environment_state": 14, "action": 7, "sent_action": 7}
EPISODE_LEN = 200
FILE_FRAMES = 280_000  # ~100 MB per data file, lerobot's default data_files_size_in_mb
CHUNK = 1 << 20


# ---- the dataset ---------------------------------------------------------------------------
def _template(tmp: Path) -> Path:
    """A one-episode dataset from lerobot's writer: its schema metadata and meta files."""
    feats = {k: {"dtype": "float32", "shape": (d,), "names": None} for k, d in DIMS.items()}
    feats["projection_active"] = {"dtype": "float32", "shape": (1,), "names": None}
    feats["phase"] = {"dtype": "int64", "shape": (1,), "names": None}
    rng = np.random.default_rng(0)
    ep = {k: rng.standard_normal((3, d)).astype(np.float32) for k, d in DIMS.items()}
    ep["projection_active"] = np.zeros((3, 1), np.float32)
    ep["phase"] = np.zeros((3, 1), np.int64)
    return write_dataset(tmp / "template", feats, [ep], fps=20)


def build(root: Path, size_mb: int) -> Path:
    if (root / ".complete").exists():
        return root
    shutil.rmtree(root, ignore_errors=True)
    with tempfile.TemporaryDirectory() as tmp:
        tpl = _template(Path(tmp))
        shutil.copytree(tpl / "meta", root / "meta")
        schema = pq.read_schema(tpl / "data/chunk-000/file-000.parquet")
        ep_table = pq.read_table(tpl / "meta/episodes/chunk-000/file-000.parquet")
    row_bytes = 326  # on disk per frame: 79 float32 components + columns that snappy/RLE compress well
    n_frames = int(size_mb * 1e6 / row_bytes) // EPISODE_LEN * EPISODE_LEN + EPISODE_LEN
    n_eps = n_frames // EPISODE_LEN
    rng = np.random.default_rng(0)
    episodes = []
    for f, start in enumerate(range(0, n_frames, FILE_FRAMES)):
        n = min(FILE_FRAMES, n_frames - start)
        idx = np.arange(start, start + n)
        ep = idx // EPISODE_LEN
        cols = {k: pa.FixedSizeListArray.from_arrays(pa.array(rng.standard_normal(n * d, np.float32)), d)
                for k, d in DIMS.items()}
        cols.update({"projection_active": pa.array(np.zeros(n, np.float32)),
                     "phase": pa.array(np.minimum(idx % EPISODE_LEN // 40, 4)),
                     "timestamp": pa.array((idx % EPISODE_LEN / 20).astype(np.float32)),
                     "frame_index": pa.array(idx % EPISODE_LEN), "episode_index": pa.array(ep),
                     "index": pa.array(idx), "task_index": pa.array(np.zeros(n, np.int64))})
        table = pa.table({name: cols[name] for name in schema.names}, schema=schema)
        path = root / f"data/chunk-000/file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        for e in np.unique(ep).tolist():
            episodes.append(
                {
                    "episode_index": e,
                    "length": EPISODE_LEN,
                    "data/chunk_index": 0,
                    "data/file_index": f,
                    "dataset_from_index": e * EPISODE_LEN,
                    "dataset_to_index": (e + 1) * EPISODE_LEN,
                }
            )
    keep = [c for c in ep_table.column_names if not c.startswith("stats/")]
    rows = {c: [r.get(c, 0) for r in episodes] for c in keep if c != "tasks"}
    rows["tasks"] = [["lift"]] * n_eps
    pq.write_table(pa.table({c: rows[c] for c in keep}), root / "meta/episodes/chunk-000/file-000.parquet")
    info = json.loads((root / "meta/info.json").read_text())
    info.update(total_episodes=n_eps, total_frames=n_frames, splits={"train": f"0:{n_eps}"})
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    sidecar = {"task_card": task_card(20), "episodes": {
        str(e): {"groups": {"operator": OPERATORS[e % 3], "calibration_epoch": EPOCHS[(e // 3) % 3]},
                 "seed": e, "init_bin": "bin_0", "success": True} for e in range(n_eps)}}
    (root / "meta/ilgate.json").write_text(json.dumps(sidecar))
    (root / ".complete").write_text("")
    return root


# ---- the measurements ----------------------------------------------------------------------
def files_of(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith("."))


def hash_loop(files):
    for p in files:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            while chunk := f.read(CHUNK):
                h.update(chunk)


def copy_loop(files, out: Path, sync: bool = False):
    out.mkdir(parents=True)
    for i, p in enumerate(files):
        h = hashlib.sha256()
        with open(p, "rb") as f, open(out / str(i), "wb") as g:
            while chunk := f.read(CHUNK):
                h.update(chunk)
                g.write(chunk)
            if sync:
                g.flush()
                os.fsync(g.fileno())
    shutil.rmtree(out)


class _ScanTimer:
    """Times the data pass inside freeze_dataset (the benchmark's own hook, not the library's)."""

    def __init__(self):
        self.seconds = 0.0
        self._scan = freeze_module.scan_data

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self._scan(*args, **kwargs)
        finally:
            self.seconds = time.perf_counter() - t


def freeze_once(data: Path, scratch: Path, jobs: int | None = None):
    """(wall s, CPU s of every thread, wall s of the data pass, manifest) of one freeze."""
    ws = init_workspace(scratch)
    timer = _ScanTimer()
    freeze_module.scan_data = timer
    try:
        t, c = time.perf_counter(), time.process_time()
        manifest = freeze_dataset(ws, data, FreezeOptions(jobs=jobs))
        elapsed, cpu = time.perf_counter() - t, time.process_time() - c
    finally:
        freeze_module.scan_data = timer._scan
    shutil.rmtree(scratch)
    return elapsed, cpu, timer.seconds, manifest


def timed(fn) -> tuple[float, float]:
    """(wall s, CPU s) of fn()."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def peak_rss_mb(data: Path, scratch: Path) -> float:
    """Peak RSS of a fresh process that imports ilgate and freezes ``data`` once."""
    code = ("import resource, sys; sys.path.insert(0, sys.argv[3]);"
            "from pathlib import Path; from ilgate.workspace import init_workspace;"
            "from ilgate.release.freeze import freeze_dataset;"
            "freeze_dataset(init_workspace(Path(sys.argv[2])), Path(sys.argv[1]));"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    out = subprocess.run([sys.executable, "-c", code, str(data), str(scratch), str(ROOT / "src")],
                         check=True, capture_output=True, text=True).stdout
    shutil.rmtree(scratch, ignore_errors=True)
    return int(out.split()[-1]) / 1024.0


def _summary(times: list[float]) -> dict:
    return {"median_s": round(statistics.median(times), 3), "best_s": round(min(times), 3),
            "runs_s": [round(t, 3) for t in times]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size-mb", type=int, default=520)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cpus", default="0", help="CPU(s) for the one-core runs, e.g. 0")
    ap.add_argument(
        "--rss-size-mb", type=int, default=0, help="also: peak RSS of a freeze this large (e.g. 2100)"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    data = build(ROOT / "bench-data" / f"freeze-{args.size_mb}mb", args.size_mb)
    files = files_of(data)
    mb = sum(p.stat().st_size for p in files) / 1e6
    all_cpus = os.sched_getaffinity(0)
    one = {int(c) for c in args.cpus.split(",")}
    scratch = ROOT / "bench-data" / "scratch"
    shutil.rmtree(scratch, ignore_errors=True)
    load_before = os.getloadavg()[0]

    hash_loop(files)  # warm the page cache
    manifest = freeze_once(data, scratch / "ws")[3]  # and the imports / compiled kernels
    runs: dict[str, list[float]] = {k: [] for k in ("hash", "copy", "copy_fsync", "freeze_1", "scan_1",
                                                    "freeze_all", "scan_all")}
    cpu: dict[str, list[float]] = {k: [] for k in ("hash", "copy", "copy_fsync", "freeze_1", "freeze_all")}
    for _ in range(args.repeats):
        os.sched_setaffinity(0, one)
        for key, fn in (
            ("hash", lambda: hash_loop(files)),
            ("copy", lambda: copy_loop(files, scratch / "copy")),
            ("copy_fsync", lambda: copy_loop(files, scratch / "copy", sync=True)),
        ):
            wall, used = timed(fn)
            runs[key].append(wall)
            cpu[key].append(used)
        for key, cpus in (("1", one), ("all", all_cpus)):
            os.sched_setaffinity(0, cpus)
            wall, used, scan, _ = freeze_once(data, scratch / "ws")
            runs[f"freeze_{key}"].append(wall)
            runs[f"scan_{key}"].append(scan)
            cpu[f"freeze_{key}"].append(used)
    med = {k: statistics.median(v) for k, v in runs.items()}
    best = {k: min(v) for k, v in runs.items()}
    cpu_med = {k: statistics.median(v) for k, v in cpu.items()}
    n_train = sum(e.length for e in manifest.episodes if e.split == "train")
    r = {
        "dataset_mb": round(mb, 1), "files": len(files), "episodes": len(manifest.episodes),
        "frames": sum(e.length for e in manifest.episodes), "train_frames": n_train,
        "cpus_one_core": sorted(one), "cpus_all": len(all_cpus), "repeats": args.repeats,
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "runs": {k: _summary(v) for k, v in runs.items()},
        "cpu_s_median": {k: round(v, 3) for k, v in cpu_med.items()},
        # CPU time is what a busy shared machine distorts least: the one-core ratio in CPU seconds
        "cpu_ratio_freeze_one_core_over_copy": round(cpu_med["copy"] / cpu_med["freeze_1"], 3),
        "MBps_median": {k: round(mb / v, 1) for k, v in med.items()},
        "ratios_median": {
            "freeze_one_core_over_copy": round(med["copy"] / med["freeze_1"], 3),
            "freeze_all_cores_over_one_core_copy": round(med["copy"] / med["freeze_all"], 3),
            "scan_one_core_over_copy": round(med["copy"] / med["scan_1"], 3),
            "scan_all_cores_over_one_core_copy": round(med["copy"] / med["scan_all"], 3),
            "freeze_one_core_over_copy_fsync": round(med["copy_fsync"] / med["freeze_1"], 3),
            "copy_over_hash": round(med["hash"] / med["copy"], 3)},
        "ratios_best": {
            "freeze_one_core_over_copy": round(best["copy"] / best["freeze_1"], 3),
            "freeze_all_cores_over_one_core_copy": round(best["copy"] / best["freeze_all"], 3),
            "scan_one_core_over_copy": round(best["copy"] / best["scan_1"], 3),
            "scan_all_cores_over_one_core_copy": round(best["copy"] / best["scan_all"], 3)},
    }
    if args.rss_size_mb:
        big = build(ROOT / "bench-data" / f"freeze-{args.rss_size_mb}mb", args.rss_size_mb)
        big_mb = sum(p.stat().st_size for p in files_of(big)) / 1e6
        rss = peak_rss_mb(big, scratch / "rss")
        r["peak_rss"] = {"dataset_mb": round(big_mb, 1), "peak_rss_mb": round(rss, 1)}
    if args.json:
        print(json.dumps(r, indent=2))
        return
    m, q, b = r["MBps_median"], r["ratios_median"], r["ratios_best"]
    print(f"dataset: {mb:.0f} MB in {len(files)} files, {r['episodes']} episodes, {r['frames']} frames "
          f"({n_train} train); {args.repeats} repeats, medians (best); load average {r['load_average_1min']}")
    print(f"one core (cpu {args.cpus}):")
    print(f"  bare sha256 loop        {m['hash']:8.1f} MB/s")
    print(f"  read+hash+write (limit) {m['copy']:8.1f} MB/s  ({q['copy_over_hash']:.2f} x hash)")
    print(f"  read+hash+write+fsync   {m['copy_fsync']:8.1f} MB/s")
    print(
        f"  ilgate freeze           {m['freeze_1']:8.1f} MB/s  {q['freeze_one_core_over_copy']:.2f} x the "
        "limit "
        f"({b['freeze_one_core_over_copy']:.2f} best; target 0.8)"
    )
    print(
        f"    its data pass         {m['scan_1']:8.1f} MB/s  {q['scan_one_core_over_copy']:.2f} x the limit "
        f"({b['scan_one_core_over_copy']:.2f} best)"
    )
    c = r["cpu_s_median"]
    print(f"  in CPU seconds          copy {c['copy']:.3f}, freeze {c['freeze_1']:.3f}: "
          f"{r['cpu_ratio_freeze_one_core_over_copy']:.2f} x")
    print(f"all {len(all_cpus)} cores:")
    print(
        f"  ilgate freeze           {m['freeze_all']:8.1f} MB/s  "
        f"{q['freeze_all_cores_over_one_core_copy']:.2f} x "
        f"the one-core limit ({b['freeze_all_cores_over_one_core_copy']:.2f} best; target 1.3)"
    )
    print(
        f"    its data pass         {m['scan_all']:8.1f} MB/s  {q['scan_all_cores_over_one_core_copy']:.2f} "
        "x "
        f"the one-core limit ({b['scan_all_cores_over_one_core_copy']:.2f} best)"
    )
    if "peak_rss" in r:
        print(
            f"peak RSS of one freeze of {r['peak_rss']['dataset_mb']:.0f} MB: "
            f"{r['peak_rss']['peak_rss_mb']:.0f} MB"
        )


if __name__ == "__main__":
    main()
