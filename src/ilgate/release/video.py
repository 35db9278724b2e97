"""The one reader of a release's camera frames: the image sibling of :mod:`ilgate.release.frames`.

A LeRobotDataset v3 stores each camera as MP4 files under ``videos/<key>/chunk-CCC/file-FFF.mp4``
holding many episodes back to back; ``meta/episodes`` says which file holds an episode and from
which timestamp. Frame t of episode e is the video frame shown at
``from_timestamp(e) + timestamp(e, t)`` (the parquet row's own timestamp). This reader decodes
exactly those frames and checks the video against the parquet rows it belongs to: every row
has its frame (within ``TOLERANCE_S``), the frames have the feature's shape, and a file that is
missing, truncated or in a codec that cannot be decoded here is one :class:`DatasetError`
naming the file, the episode and the frame. No exception or log line from the video library
reaches the caller.

Backend: PyAV (FFmpeg's libraries as bundled with the ``av`` wheel), which decodes lerobot's
default AV1 here. lerobot prefers torchcodec, which cannot load on these machines
(``libavutil.so.60`` is missing); PyAV is what works, so it is the one backend and it is named in
every error.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ilgate.errors import DatasetError
from ilgate.fsio import loads_json

# A video frame belongs to a row when their times agree to within this (a frame period is 20-50 ms).
TOLERANCE_S = 1e-3
DEFAULT_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
BACKEND = "pyav"


def info(root: Path) -> dict:
    path = Path(root) / "meta/info.json"
    try:
        return loads_json(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: cannot read the dataset's info: {exc}") from exc


def video_keys(root: Path, meta: dict | None = None) -> dict[str, tuple[int, ...]]:
    """Camera feature -> its per-frame shape (H, W, C), for every video feature of the dataset."""
    feats = (meta if meta is not None else info(root)).get("features", {})
    return {
        k: tuple(int(x) for x in v.get("shape", ()))
        for k, v in feats.items()
        if isinstance(v, dict) and v.get("dtype") == "video"
    }


def episode_locations(root: Path, key: str,
                      episodes: Sequence[int]) -> dict[int, tuple[str, float, float | None]]:
    """episode -> (video file relative to root, its from_timestamp, its to_timestamp or None when
    ``meta/episodes`` has none), from ``meta/episodes``."""
    root = Path(root)
    files = sorted((root / "meta/episodes").rglob("*.parquet"))
    cols = [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
    template = info(root).get("video_path") or DEFAULT_VIDEO_PATH
    wanted = {int(e) for e in episodes}
    end = f"videos/{key}/to_timestamp"
    out: dict[int, tuple[str, float, float | None]] = {}
    for f in files:
        try:
            has_end = end in pq.read_schema(f).names
            t = pq.read_table(f, columns=["episode_index", *cols, *([end] if has_end else [])])
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(
                f"{f}: cannot read the episode table's video columns for {key!r}: {exc}"
            ) from exc
        for row in t.to_pylist():
            ep = int(row["episode_index"])
            if ep in wanted:
                rel = template.format(
                    video_key=key, chunk_index=int(row[cols[0]]), file_index=int(row[cols[1]])
                )
                out[ep] = (rel, float(row[cols[2]]), float(row[end]) if has_end else None)
    missing = sorted(wanted - set(out))
    if missing:
        raise DatasetError(
            f"{root}: meta/episodes has no video of {key!r} for episode(s) {', '.join(map(str, missing[:8]))}"
        )
    return out


@contextlib.contextmanager
def _quiet_av() -> Iterator[None]:
    import av

    av.logging.set_level(av.logging.PANIC)  # errors arrive as exceptions; FFmpeg's own log stays off
    yield


def decode_episode(
    path: Path, start_s: float, times: np.ndarray, shape: tuple[int, ...], fps: float, episode: int,
    end_s: float | None = None,
) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of ``path`` shown at ``start_s + times`` (times: (T,) seconds).

    ``end_s``: where the episode's part of the file ends (its ``to_timestamp``); a frame from there
    on is the next episode's, never this one's."""
    import av

    want = start_s + np.asarray(times, np.float64)  # (T,)
    out = np.empty((len(want), *shape), np.uint8)
    got = 0
    where = f"{path}: episode {episode}"
    if not path.is_file():
        raise DatasetError(f"{where}: the video file is missing")
    with _quiet_av():
        try:
            container = av.open(str(path))
        except av.FFmpegError as exc:
            raise DatasetError(f"{where}: cannot open the video ({BACKEND}): {exc}") from exc
        try:
            if not container.streams.video:
                raise DatasetError(f"{where}: the file holds no video stream")
            stream = container.streams.video[0]
            tb = float(stream.time_base or 0) or 1.0 / max(fps, 1.0)
            # Seek to the keyframe at or before the episode's first frame (lerobot writes one every
            # 2 frames), then decode forward, keeping the frames whose time is a row's time.
            container.seek(
                max(0, int(np.floor((want[0] - TOLERANCE_S) / tb))),
                stream=stream,
                backward=True,
                any_frame=False,
            )
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = frame.pts * tb
                if end_s is not None and t > end_s - TOLERANCE_S:
                    break  # the next episode's frames: this episode's video has ended
                if t < want[got] - TOLERANCE_S:
                    continue
                if abs(t - want[got]) > TOLERANCE_S:
                    raise DatasetError(
                        f"{where} frame {got}: no video frame at {want[got]:.4f} s (the next "
                        f"one is at {t:.4f} s); the video's timestamps disagree with the "
                        "parquet rows"
                    )
                img = frame.to_ndarray(format="rgb24")  # (H, W, 3)
                if img.shape != tuple(shape):
                    raise DatasetError(
                        f"{where} frame {got}: the video frame is {img.shape}, the feature "
                        f"says {tuple(shape)}"
                    )
                out[got] = img
                got += 1
                if got == len(want):
                    break
        except av.FFmpegError as exc:
            raise DatasetError(
                f"{where} frame {got}: cannot decode the video ({BACKEND}, codec "
                f"{_codec(container)}): {' '.join(str(exc).split())[:160]}"
            ) from exc
        finally:
            container.close()
    if got < len(want):
        raise DatasetError(
            f"{where} frame {got}: the video ends after {got} of the episode's {len(want)} "
            f"frames (truncated, or fewer frames than parquet rows at {fps:g} fps)"
        )
    return out


def _codec(container) -> str:
    try:
        return str(container.streams.video[0].codec_context.name)
    except Exception:  # noqa: BLE001 - only for the message
        return "unknown"


def read_images(
    root: Path, key: str, episodes: Sequence[int], times: Sequence[np.ndarray], meta: dict | None = None
) -> list[np.ndarray]:
    """Each listed episode's frames of camera ``key``: (T_e, H, W, 3) uint8, at its rows' ``times``."""
    root = Path(root)
    meta = meta if meta is not None else info(root)
    shapes = video_keys(root, meta)
    if key not in shapes:
        raise DatasetError(
            f"{root}: {key!r} is not a video feature of the dataset "
            f"(video features: {', '.join(shapes) or 'none'})"
        )
    fps = float(meta.get("fps") or 0) or 1.0
    where = episode_locations(root, key, episodes)
    return [
        decode_episode(root / where[int(ep)][0], where[int(ep)][1], t, shapes[key], fps, int(ep),
                       end_s=where[int(ep)][2])
        for ep, t in zip(episodes, times, strict=True)
    ]


def check_videos(root: Path, lengths: dict[int, int]) -> None:
    """Refuse a dataset whose videos cannot hold its parquet rows, from the containers' metadata
    (no frame is decoded): every episode of every camera is located in a file that opens here,
    spans its rows' duration at the dataset's fps, and each file holds at least the frames of the
    episodes it carries. ``lengths``: episode -> parquet rows. Run by ``freeze-dataset``."""
    import av

    root = Path(root)
    meta = info(root)
    keys = video_keys(root, meta)
    if not keys:
        return
    fps = float(meta.get("fps") or 0)
    if fps <= 0:
        raise DatasetError(f"{root}: meta/info.json has no fps, so video timestamps cannot be checked")
    for key in keys:
        where = episode_locations(root, key, sorted(lengths))
        per_file: dict[str, int] = {}
        last: dict[str, tuple[float, int]] = {}  # file -> (time of its last needed frame, episode)
        for ep, (rel, start, end) in sorted(where.items()):
            per_file[rel] = per_file.get(rel, 0) + lengths[ep]
            t_end = start + (lengths[ep] - 1) / fps
            if t_end >= last.get(rel, (-1.0, -1))[0]:
                last[rel] = (t_end, ep)
            if end is not None and abs((end - start) - lengths[ep] / fps) > 0.5 / fps:
                raise DatasetError(f"{root / rel}: episode {ep}: the video spans {end - start:.3f} s, its "
                                   f"{lengths[ep]} parquet rows {lengths[ep] / fps:.3f} s at {fps:g} fps")
        with _quiet_av():
            for rel, rows in sorted(per_file.items()):
                path = root / rel
                if not path.is_file():
                    raise DatasetError(f"{path}: the video file of {key!r} is missing")
                try:
                    with av.open(str(path)) as container:
                        if not container.streams.video:
                            raise DatasetError(f"{path}: the file holds no video stream")
                        stream = container.streams.video[0]
                        frames, codec = int(stream.frames or 0), stream.codec_context.name
                except av.FFmpegError as exc:
                    raise DatasetError(f"{path}: cannot open the video ({BACKEND}): {exc}") from exc
                if frames and frames < rows:
                    raise DatasetError(f"{path}: the video holds {frames} frames, fewer than the {rows} "
                                       f"parquet rows of the episodes it carries ({key!r}, codec {codec})")
                if not _decodable(codec):
                    raise DatasetError(f"{path}: codec {codec!r} cannot be decoded here ({BACKEND})")
                # The last frame any episode needs decodes: a file cut short (its index still
                # promising every frame) fails here, not in the middle of training.
                t_end, ep = last[rel]
                try:
                    decode_episode(path, t_end, np.zeros(1), keys[key], fps, ep)
                except DatasetError as exc:
                    short = "ends after" in str(exc)
                    why = ("the file ends before it (truncated, or fewer frames than rows)" if short
                           else str(exc).split(f"episode {ep}", 1)[-1].split(":", 1)[-1].strip())
                    raise DatasetError(f"{path}: episode {ep} frame {lengths[ep] - 1} (its last, at "
                                       f"{t_end:.3f} s) cannot be read ({BACKEND}): {why}") from exc


def _decodable(codec: str) -> bool:
    import av

    try:
        av.codec.Codec(codec, "r")
    except Exception:  # noqa: BLE001 - any failure means no decoder here
        return False
    return True


__all__ = [
    "BACKEND",
    "TOLERANCE_S",
    "check_videos",
    "decode_episode",
    "episode_locations",
    "info",
    "read_images",
    "video_keys",
]
