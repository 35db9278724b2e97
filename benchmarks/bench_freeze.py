"""Freeze throughput against the hashing limit, on a >= 500 MB LeRobotDataset.

    python benchmarks/bench_freeze.py [--size-mb 520] [--repeats 3] [--cpus 0]

The dataset (bench-data/freeze-<size>mb/) mimics what ``ilgate collect`` writes at scale: the v3
layout, lerobot's own schema metadata (taken from a one-episode dataset written by lerobot's
writer), parquet data files of ~100 MB, the sidecar. It is built once and reused.

Measured in the same run, page cache warm, best of ``--repeats``:
  - ``hash_1``: a bare ``hashlib.sha256`` read-and-hash loop (1 MiB reads) over every file, one thread;
  - ``hash_2``: the same loop with the files spread over two threads (hashlib releases the GIL);
  - ``copy_hash``: read, hash and write every file into a fresh folder (the store's share of a freeze);
  - ``freeze``: ``freeze_dataset`` into a fresh workspace (validation, train-only statistics,
    content-addressed store, hard-linked tree, manifest).
The one-core figures run pinned to one CPU (``os.sched_setaffinity``); the ratio is
freeze MB/s over hash_1 MB/s.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from ilgate.release.freeze import freeze_dataset  # noqa: E402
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
            episodes.append({"episode_index": e, "length": EPISODE_LEN, "data/chunk_index": 0, "data/file_index": f,
                             "dataset_from_index": e * EPISODE_LEN, "dataset_to_index": (e + 1) * EPISODE_LEN})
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


def _hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def hash_1(files):
    for p in files:
        _hash(p)


def hash_2(files):
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(_hash, sorted(files, key=lambda p: -p.stat().st_size)))


def copy_hash(files, out: Path):
    out.mkdir(parents=True)
    for i, p in enumerate(files):
        h = hashlib.sha256()
        with open(p, "rb") as f, open(out / str(i), "wb") as g:
            while chunk := f.read(CHUNK):
                h.update(chunk)
                g.write(chunk)
    shutil.rmtree(out)


def freeze_once(data: Path, scratch: Path):
    ws = init_workspace(scratch)
    t = time.perf_counter()
    manifest = freeze_dataset(ws, data)
    elapsed = time.perf_counter() - t
    shutil.rmtree(scratch)
    return elapsed, manifest


def phases(data: Path, out: Path) -> dict[str, float]:
    """Where a freeze's time goes, step by step with the library's own pieces (seconds)."""
    from ilgate.hashing import sha256_bytes
    from ilgate.release.scan import _floats
    from ilgate.release.source import open_source
    from ilgate.release.stats import FeatureAccumulator

    src = open_source(data)
    out.mkdir(parents=True)
    spent = dict.fromkeys(("read", "sha256", "write", "parse", "stats"), 0.0)

    def timed(key, fn):
        t = time.perf_counter()
        value = fn()
        spent[key] += time.perf_counter() - t
        return value

    accs = {k: FeatureAccumulator(src.dim(k), 25) for k in src.numeric_features}
    for i, rel in enumerate(src.data_files):
        raw = timed("read", (data / rel).read_bytes)
        timed("sha256", lambda: sha256_bytes(raw))
        timed("write", lambda: (out / str(i)).write_bytes(raw))
        table = timed("parse", lambda: pq.ParquetFile(pa.BufferReader(raw)).read())
        for k, acc in accs.items():
            x = _floats(table, k, src.dim(k), lambda r: "")
            timed("stats", lambda: (np.add.reduce(x, axis=0, dtype=np.float64), acc.add(x)))
    shutil.rmtree(out)
    return {k: round(v, 3) for k, v in spent.items()}


def best(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times), times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size-mb", type=int, default=520)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cpus", default="0", help="CPU(s) for the one-core runs, e.g. 0")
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

    hash_1(files)  # warm the page cache
    os.sched_setaffinity(0, one)
    t_h1, h1_runs = best(lambda: hash_1(files), args.repeats)
    t_ch, _ = best(lambda: copy_hash(files, scratch / "copy"), args.repeats)
    fr1 = [freeze_once(data, scratch / "ws") for _ in range(args.repeats)]
    split = phases(data, scratch / "phases")
    os.sched_setaffinity(0, all_cpus)
    t_h2, _ = best(lambda: hash_2(files), args.repeats)
    t_h1b, _ = best(lambda: hash_1(files), args.repeats)
    fr2 = [freeze_once(data, scratch / "ws") for _ in range(args.repeats)]
    t_fr1, t_fr2 = min(t for t, _ in fr1), min(t for t, _ in fr2)
    manifest = fr1[0][1]
    n_train = sum(e.length for e in manifest.episodes if e.split == "train")
    r = {
        "dataset_mb": round(mb, 1), "files": len(files), "frames": sum(e.length for e in manifest.episodes),
        "train_frames": n_train, "cpus_one_core": sorted(one), "cpus_all": len(all_cpus),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "one_core": {"hash_MBps": round(mb / t_h1, 1), "copy_hash_MBps": round(mb / t_ch, 1),
                     "freeze_MBps": round(mb / t_fr1, 1), "freeze_over_hash": round(t_h1 / t_fr1, 3),
                     "copy_hash_over_hash": round(t_h1 / t_ch, 3), "freeze_runs_s": [round(t, 3) for t, _ in fr1],
                     "hash_runs_s": [round(t, 3) for t in h1_runs], "phases_s": split},
        "all_cores": {"hash_1_thread_MBps": round(mb / t_h1b, 1), "hash_2_threads_MBps": round(mb / t_h2, 1),
                      "hash_2_over_one_core_hash": round(t_h1 / t_h2, 3), "freeze_MBps": round(mb / t_fr2, 1),
                      "freeze_over_one_core_hash": round(t_h1 / t_fr2, 3),
                      "freeze_runs_s": [round(t, 3) for t, _ in fr2]},
    }
    if args.json:
        print(json.dumps(r, indent=2))
        return
    one_, all_ = r["one_core"], r["all_cores"]
    print(f"dataset: {mb:.0f} MB in {len(files)} files, {r['frames']} frames ({n_train} train); "
          f"load average {r['load_average_1min']}")
    print(f"one core (cpu {args.cpus}):")
    print(f"  bare sha256 loop     {one_['hash_MBps']:8.1f} MB/s")
    print(f"  read+hash+write      {one_['copy_hash_MBps']:8.1f} MB/s  ({one_['copy_hash_over_hash']:.2f} x hash)")
    print(f"  ilgate freeze        {one_['freeze_MBps']:8.1f} MB/s  ({one_['freeze_over_hash']:.2f} x hash; target 0.8)")
    print(f"  freeze phases (s)    {one_['phases_s']}")
    print(f"all {len(all_cpus)} cores:")
    print(f"  sha256, 2 threads    {all_['hash_2_threads_MBps']:8.1f} MB/s  "
          f"({all_['hash_2_over_one_core_hash']:.2f} x the one-core loop)")
    print(f"  ilgate freeze        {all_['freeze_MBps']:8.1f} MB/s  ({all_['freeze_over_one_core_hash']:.2f} x one-core hash)")


if __name__ == "__main__":
    main()
