"""Reading the LeRobotDataset (v3) to be frozen: its metadata, files, task card and groups.

Nothing here reads the frame data (that is :mod:`ilgate.release.scan`), so every problem this
module finds is reported before the store is touched.
"""

from __future__ import annotations

import csv
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import pyarrow.parquet as pq
from pydantic import ValidationError

from ilgate.errors import ConfigError, DatasetError
from ilgate.fsio import loads_json
from ilgate.release.manifest import SIDECAR, FeatureSchema, TaskCard

INFO = "meta/info.json"
# Columns lerobot adds to every frame; the scan needs all of them.
FRAME_COLUMNS = ("timestamp", "frame_index", "episode_index", "index")
FLOAT_DTYPES = ("float16", "float32", "float64")
NOT_IN_PARQUET = ("video",)  # features stored outside the data files
# Episode attributes a groups file may carry beside the group keys.
EPISODE_ATTRS = ("seed", "init_bin", "success", "noise_sigma", "dagger_round")


@dataclass(frozen=True)
class EpisodeInfo:
    """What the sidecar or a groups file says about one episode."""

    groups: dict[str, str] = field(default_factory=dict)
    seed: int | None = None
    init_bin: str | None = None
    success: bool | None = None
    noise_sigma: float | None = None  # DART σ on the executed action (0: none); None: not recorded
    dagger_round: int | None = None  # the DAgger round that collected it; None: not a DAgger episode


@dataclass(frozen=True)
class DatasetSource:
    root: Path
    version: str  # codebase_version
    fps: int
    features: dict[str, FeatureSchema]
    files: list[str]  # every file, relative POSIX path, sorted
    data_files: list[str]  # the frame parquet files, sorted (lerobot's order)
    lengths: dict[int, int]  # episode index -> length from meta/episodes
    tasks: list[str]
    robot_type: str | None
    sidecar: dict[str, Any] | None

    @property
    def numeric_features(self) -> list[str]:
        """Float features the statistics cover (vectors and scalars; not timestamps)."""
        return [k for k, f in self.features.items()
                if f.dtype in FLOAT_DTYPES and len(f.shape) == 1 and k != "timestamp"]

    @property
    def parquet_features(self) -> list[str]:
        return [k for k, f in self.features.items() if f.dtype not in NOT_IN_PARQUET]

    def dim(self, feature: str) -> int:
        return int(self.features[feature].shape[0]) if self.features[feature].shape else 1


def _read_json(path: Path, what: str) -> Any:
    try:
        return loads_json(path.read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read {what}: {exc}") from exc


def _list_files(root: Path, follow_symlinks: bool = False) -> list[str]:
    """Every regular file under root, skipping hidden files and folders (.cache, .DS_Store).

    A link is read as its target's bytes. A file or folder that resolves outside ``root`` (a
    link, or a link above it) is refused, naming it, unless ``follow_symlinks``: a dataset must
    not carry a file from elsewhere (a key, a password file) into the store. Hugging Face caches
    link each snapshot file into a blob folder beside it, hence the option.
    """
    inside = root.resolve()

    def check(path: Path) -> None:
        target = path.resolve()
        if not follow_symlinks and not target.is_relative_to(inside):
            raise DatasetError(f"{path}: resolves to {target}, outside the dataset folder {root}; "
                               "pass --follow-symlinks to read it anyway")

    out = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        here = Path(folder)
        real = here.resolve()
        if any(real == (root / p).resolve() for p in here.relative_to(root).parents):
            dirs[:] = []  # a link back to a folder above it: walked already
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for d in dirs:
            check(here / d)
        for name in names:
            path = here / name
            if name.startswith("."):
                continue
            check(path)
            if path.is_file():
                out.append(path.relative_to(root).as_posix())
    return sorted(out)


def open_source(root: Path, follow_symlinks: bool = False) -> DatasetSource:
    """The dataset at ``root``; every file must resolve inside it unless ``follow_symlinks``."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"{root}: no such file or directory")
    if not root.is_dir() or not (root / INFO).is_file():
        raise DatasetError(f"{root}: not a LeRobotDataset (no {INFO})")
    files = _list_files(root, follow_symlinks)  # first: nothing is read from outside the folder
    info = _read_json(root / INFO, "dataset info")
    if not isinstance(info, dict):
        raise DatasetError(f"{root / INFO}: expected a JSON object, got {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise DatasetError(f"{root / INFO}: codebase_version {version or 'missing'!r} is not supported "
                           "(ilgate freezes LeRobotDataset v3.x; convert older datasets with lerobot first)")
    fps = info.get("fps")  # finite: the reader refuses NaN, Infinity and 1e400
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps <= 0 or int(fps) != fps:
        raise DatasetError(f"{root / INFO}: fps must be a positive integer, got {fps!r}")
    raw_features = info.get("features") or {}
    if not isinstance(raw_features, dict):
        raise DatasetError(f"{root / INFO}: features must be an object (name -> dtype, shape, names), "
                           f"got {type(raw_features).__name__}")
    for k, v in raw_features.items():
        if not isinstance(v, dict) or "dtype" not in v:
            raise DatasetError(f"{root / INFO}: feature {k!r} must be an object with a dtype and a shape, "
                               f"got {str(v)[:80]!r}")
    features = {k: _feature(k, v, root / INFO) for k, v in raw_features.items()}
    missing = [c for c in FRAME_COLUMNS if c not in features]
    if missing:
        raise DatasetError(f"{root / INFO}: missing required feature(s) {', '.join(missing)}")
    check_path_templates(info, features, root / INFO)
    data_files = [f for f in files if f.startswith("data/") and f.endswith(".parquet")]
    if not data_files:
        raise DatasetError(f"{root}: not a LeRobotDataset (no data/*.parquet files)")
    sidecar = _read_json(root / SIDECAR, "ilgate sidecar") if (root / SIDECAR).is_file() else None
    if sidecar is not None and not isinstance(sidecar, dict):
        raise DatasetError(f"{root / SIDECAR}: expected a JSON object (task_card, episodes), "
                           f"got {type(sidecar).__name__}")
    return DatasetSource(root=root, version=version, fps=int(fps), features=features, files=files,
                         data_files=data_files, lengths=_episode_lengths(root, files),
                         tasks=_tasks(root), robot_type=info.get("robot_type"), sidecar=sidecar)


def _feature(name: str, raw: dict[str, Any], where: Path) -> FeatureSchema:
    """One info.json feature; a bad key is named with the feature (``shape[0]: … >= 0``)."""
    shape = raw.get("shape")
    try:
        return FeatureSchema.model_validate({"dtype": raw["dtype"], "shape": [] if shape is None else shape,
                                             "names": raw.get("names")})
    except ValidationError as exc:
        err = exc.errors()[0]
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"]).lstrip(".")
        raise DatasetError(f"{where}: feature {name[:80]!r}: {key}: {err['msg']}, got "
                           f"{str(err.get('input'))[:80]}") from None


# info.json's file-name templates, and the values lerobot formats them with.
PATH_TEMPLATES = ("data_path", "video_path")
_TEMPLATE_NUMBERS = ("chunk_index", "file_index", "episode_chunk", "episode_index")
_WIDE_FIELD = re.compile(r"\{[^}]*:[^}]*\d{4,}")


def check_path_templates(info: dict[str, Any], features: dict[str, FeatureSchema], where: Path) -> None:
    """Refuse a ``data_path`` or ``video_path`` that could name a file outside the dataset folder.

    ilgate lists the folder's files itself and never formats these templates, but lerobot's
    reader does: ``"../../elsewhere/{chunk_index}.parquet"`` (or a video feature named ``..``)
    would make a release whose training reads data from outside it. Each template is formatted
    with the values lerobot passes (every video feature's name for ``video_key``) and must give
    a relative path without ``..``.
    """
    video_keys = [k for k, f in features.items() if f.dtype == "video"] or ["video"]
    for key in PATH_TEMPLATES:
        template = info.get(key)
        if template is None:
            continue
        if not isinstance(template, str) or not template:
            raise DatasetError(f"{where}: {key} must be a non-empty string, got {str(template)[:80]!r}")
        if _WIDE_FIELD.search(template):  # "{chunk_index:999999999}" would format a gigabyte
            raise DatasetError(f"{where}: {key} {template[:120]!r} pads a field wider than 999 characters")
        for video_key in video_keys:
            try:
                path = template.format(video_key=video_key, **dict.fromkeys(_TEMPLATE_NUMBERS, 0))
            except (KeyError, IndexError, ValueError, AttributeError) as exc:
                raise DatasetError(f"{where}: {key} {template[:120]!r} is not a template lerobot can "
                                   f"format ({type(exc).__name__}: {str(exc)[:80]})") from None
            pure = PurePosixPath(path.replace("\\", "/"))  # a backslash is a separator to Windows
            if pure.is_absolute() or ".." in pure.parts or not pure.parts:
                raise DatasetError(f"{where}: {key} {template[:120]!r} names {path[:120]!r}, outside the "
                                   "dataset folder")


def _episode_lengths(root: Path, files: list[str]) -> dict[int, int]:
    ep_files = [f for f in files if f.startswith("meta/episodes/") and f.endswith(".parquet")]
    if not ep_files:
        raise DatasetError(f"{root}: not a LeRobotDataset (no meta/episodes/*.parquet)")
    lengths: dict[int, int] = {}
    where: dict[int, str] = {}
    for rel in ep_files:
        try:
            table = pq.read_table(root / rel, columns=["episode_index", "length"])
        except Exception as exc:  # pyarrow raises several types for bad files / columns
            raise DatasetError(f"{root / rel}: cannot read the episode table: {exc}") from exc
        for ep, n in zip(table["episode_index"].to_pylist(), table["length"].to_pylist(), strict=True):
            if ep in lengths:
                raise DatasetError(f"duplicate episode index {ep}: listed twice in meta/episodes "
                                   f"({where[ep]} and {rel})")
            if n is None or n <= 0:
                raise DatasetError(f"empty episode {ep}: length {n} in {rel}")
            lengths[int(ep)], where[int(ep)] = int(n), rel
    if not lengths:
        raise DatasetError(f"{root}: the dataset has no episodes")
    return lengths


def _tasks(root: Path) -> list[str]:
    path = root / "meta" / "tasks.parquet"
    if not path.is_file():
        return []
    try:
        table = pq.read_table(path)
    except Exception:  # tasks only name the task card; a broken file is not worth failing on
        return []
    col = "task" if "task" in table.column_names else "__index_level_0__"
    return sorted(str(t) for t in table[col].to_pylist()) if col in table.column_names else []


# ---- task card --------------------------------------------------------------------------
def task_card_for(src: DatasetSource, *, action_key: str | None = None, state_key: str | None = None,
                  env_state_key: str | None = None) -> TaskCard:
    """The sidecar's card (keys overridable), or a minimal one for data ilgate did not write."""
    if src.sidecar is not None:
        raw = src.sidecar.get("task_card")
        try:
            card = TaskCard.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            raise DatasetError(f"{src.root / SIDECAR}: task_card.{'.'.join(map(str, first['loc']))}: "
                               f"{first['msg']}") from exc
        update: dict[str, Any] = {}
        if action_key and action_key != card.action_key:
            update["action_key"] = action_key
            update["action_semantics"] = "sent" if action_key == "sent_action" else card.action_semantics
        if state_key:
            update["state_key"] = state_key
        if env_state_key:
            update["env_state_key"] = env_state_key
        card = card.model_copy(update=update) if update else card
        if card.fps != src.fps:
            raise DatasetError(f"{src.root / SIDECAR}: task card fps {card.fps} disagrees with "
                               f"fps {src.fps} in {INFO}")
    else:
        numeric = src.numeric_features
        obs = [k for k in numeric if k.startswith("observation.")]
        state = state_key or (
            "observation.state" if "observation.state" in numeric else (obs[0] if obs else None)
        )
        env = env_state_key or ("observation.environment_state"
                                if "observation.environment_state" in numeric else None)
        if state is None:
            raise DatasetError(f"{src.root / INFO}: no float observation.* feature to use as the state; "
                               "pass --state-key")
        action = action_key or "action"
        card = TaskCard(
            task=src.tasks[0] if len(src.tasks) == 1 else "unknown",
            robot=src.robot_type or "unknown",
            fps=src.fps,
            action_key=action,
            action_semantics="unknown",
            action_names=_names(src, action) or [],
            state_key=state,
            env_state_key=env,
            # What info.json names, as it names it: the dataset's own words for its components.
            observation_layout={k: n for k in (state, env) if k is not None and (n := _names(src, k))},
        )
    for role, key in (
        ("action", card.action_key),
        ("state", card.state_key),
        ("env-state", card.env_state_key),
    ):
        if key is not None and key not in src.numeric_features:
            raise DatasetError(f"{src.root / INFO}: the {role} feature {key!r} is not a float feature of the "
                               f"dataset (float features: {', '.join(src.numeric_features)}); "
                               f"pass --{role}-key")
    return card


def _names(src: DatasetSource, key: str) -> list[str] | None:
    """The component names info.json gives a 1-D feature (a list of one string per component), else None."""
    f = src.features.get(key)
    if f is None or not isinstance(f.names, list) or len(f.shape) != 1 or len(f.names) != f.shape[0]:
        return None
    return list(f.names) if all(isinstance(n, str) and n for n in f.names) else None


# ---- episode groups ---------------------------------------------------------------------
def episode_info(src: DatasetSource, groups_file: Path | None = None) -> dict[int, EpisodeInfo]:
    """Per episode: group keys and attributes, from the sidecar and/or a groups file."""
    out = {ep: EpisodeInfo() for ep in src.lengths}
    if src.sidecar is not None:
        entries = src.sidecar.get("episodes") or {}
        if not isinstance(entries, dict):
            raise DatasetError(f"{src.root / SIDECAR}: episodes must be an object keyed by episode index, "
                               f"got {type(entries).__name__}")
        for key, entry in entries.items():
            ep = _episode_key(key, src.root / SIDECAR)
            if ep not in out:
                raise DatasetError(f"{src.root / SIDECAR}: episode {ep} is not in the dataset")
            if not isinstance(entry, dict) or not isinstance(entry.get("groups") or {}, dict):
                raise DatasetError(f"{src.root / SIDECAR}: episode {ep} must be an object with a 'groups' "
                                   "object (group key -> value)")
            out[ep] = _info(entry.get("groups") or {}, entry, src.root / SIDECAR, ep)
        missing = sorted(set(out) - {_episode_key(k, src.root / SIDECAR) for k in entries})
        if missing and groups_file is None:
            raise DatasetError(f"{src.root / SIDECAR}: no entry for episode(s) {_short(missing)}")
    if groups_file is not None:
        rows = read_episode_table(Path(groups_file), "groups")
        for ep, row in rows.items():
            if ep not in out:
                raise ConfigError(f"{groups_file}: episode {ep} is not in the dataset "
                                  f"(episodes {min(out)}..{max(out)})")
            groups = {k: v for k, v in row.items() if k not in EPISODE_ATTRS}
            base = out[ep]
            merged = _info({**base.groups, **groups}, {**_attrs(base), **row}, Path(groups_file), ep)
            out[ep] = merged
    return out


def _attrs(info: EpisodeInfo) -> dict[str, Any]:
    return {k: getattr(info, k) for k in EPISODE_ATTRS if getattr(info, k) is not None}


def _info(groups: dict[str, Any], attrs: dict[str, Any], where: Path, ep: int) -> EpisodeInfo:
    try:
        seed = attrs.get("seed")
        success = attrs.get("success")
        if isinstance(success, str):
            lowered = success.strip().lower()
            if lowered not in ("true", "false", "1", "0", ""):
                raise ValueError(f"success must be true/false, got {success!r}")
            success = None if lowered == "" else lowered in ("true", "1")
        noise, round_ = attrs.get("noise_sigma"), attrs.get("dagger_round")
        noise = None if noise in (None, "") else float(noise)
        if noise is not None and not noise >= 0:
            raise ValueError(f"noise_sigma must be a non-negative number, got {attrs['noise_sigma']!r}")
        round_ = None if round_ in (None, "") else int(round_)
        if round_ is not None and round_ < 1:
            raise ValueError(f"dagger_round must be >= 1, got {attrs['dagger_round']!r}")
        return EpisodeInfo(groups={str(k): str(v) for k, v in groups.items() if v is not None and v != ""},
                           seed=None if seed in (None, "") else int(seed),
                           init_bin=None if attrs.get("init_bin") in (None, "") else str(attrs["init_bin"]),
                           success=None if success is None else bool(success),
                           noise_sigma=noise, dagger_round=round_)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: episode {ep}: {exc}") from exc


def _episode_key(key: Any, where: Path) -> int:
    try:
        return int(key)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: episode key {key!r} is not an episode index") from None


def read_episode_table(path: Path, what: str) -> dict[int, dict[str, Any]]:
    """episode index -> {column: value} from JSON ({"<ep>": {...}} or a list of rows) or CSV."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such {what} file")
    data_bytes = path.read_bytes()
    rows: list[dict[str, Any]]
    if path.suffix.lower() == ".json":
        try:
            data = loads_json(data_bytes)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not valid JSON: {exc}") from exc
        if isinstance(data, dict):
            rows = []
            for key, value in data.items():
                row = dict(value) if isinstance(value, dict) else {"value": value}
                rows.append({"episode_index": key, **row})
        elif isinstance(data, list) and all(isinstance(r, dict) for r in data):
            rows = data
        else:
            raise ConfigError(f"{path}: expected an object keyed by episode index or a list of rows")
    else:
        try:
            text = data_bytes.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{path}: not UTF-8 (byte {exc.start})") from None
        rows = list(csv.DictReader(text.splitlines()))
        if rows and "episode_index" not in rows[0]:
            raise ConfigError(f"{path}: CSV needs an 'episode_index' column (columns: {', '.join(rows[0])})")
    out: dict[int, dict[str, Any]] = {}
    for n, row in enumerate(rows, start=1):
        if "episode_index" not in row:
            raise ConfigError(f"{path}: row {n} has no episode_index")
        ep = _episode_key(row["episode_index"], path)
        if ep in out:
            raise ConfigError(f"{path}: episode {ep} is listed twice")
        out[ep] = {k: v for k, v in row.items() if k != "episode_index"}
    return out


def _short(items: list[int], limit: int = 8) -> str:
    text = ", ".join(map(str, items[:limit]))
    return text + (f", … ({len(items)} in all)" if len(items) > limit else "")
