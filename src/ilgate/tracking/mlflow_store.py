"""A tracked run into an MLflow tracking store, once.

Identity: every MLflow run ilgate writes carries the tag ``ilgate.id`` (run-…, ladder-…, or
ladder-…/RUNG/seedN for a ladder's children) and, written last with the run's FINISHED status,
``ilgate.content_digest`` (:attr:`TrackedRun.digest`). An export first looks for an active run
of the experiment with its ``ilgate.id``: one that is FINISHED with the same digest means the
export was done, and nothing is written ("unchanged"); one that is not (an export cut off
midway, or a run exported from other evidence) is deleted with its children and written anew
("replaced"). A ladder is one parent run with a child per rung x seed and per matched run,
each tagged ``mlflow.parentRunId``, exported and compared as a whole.

Nothing half-logged: params, tags and metrics go in ``log_batch`` calls (100 params and tags,
1,000 metrics each, MLflow's batch limits), artifacts in one ``log_artifacts`` per run from a
checked copy; if any call fails, every run this export created is deleted before the error is
raised, and a run the deletion could not reach is still unfinished, so the next export replaces
it. An ``http(s)`` tracking URI must accept a TCP connection within :data:`CONNECT_TIMEOUT_S`
before anything is created, and MLflow's own retries are cut to :data:`HTTP_RETRIES` (MLflow
retries for minutes by default) unless the environment sets them.

The default store, when neither ``--tracking-uri`` nor ``MLFLOW_TRACKING_URI`` names one, is the
workspace's own: ``sqlite:///<store>/mlflow/mlflow.db`` with artifacts in
``<store>/mlflow/artifacts`` (under the store, which ``ilgate init`` keeps out of git).
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import socket
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

from ilgate.errors import IlgateError, UsageError
from ilgate.tracking.record import TrackedRun, stage_artifacts
from ilgate.workspace import Workspace

URI_ENV = "MLFLOW_TRACKING_URI"
DEFAULT_EXPERIMENT = "ilgate"
CONNECT_TIMEOUT_S = 5.0
HTTP_RETRIES = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_TIMEOUT": "20"}
ID_TAG, DIGEST_TAG, PARENT_TAG = "ilgate.id", "ilgate.content_digest", "mlflow.parentRunId"
MAX_PARAMS_TAGS, MAX_METRICS = 100, 1000  # MLflow's log_batch limits
QUIET = ("mlflow", "alembic")  # schema creation and migrations log at INFO on every new store


@dataclass(frozen=True)
class Store:
    uri: str
    artifact_root: Path | None  # where a new experiment keeps its artifacts (None: the store decides)
    default: bool  # the workspace's own store


@dataclass
class MlflowExport:
    status: Literal["created", "unchanged", "replaced"]
    uri: str
    experiment: str
    experiment_id: str
    run_ids: dict[str, str] = field(default_factory=dict)  # ilgate id -> MLflow run id, parent first

    @property
    def run_id(self) -> str:
        return next(iter(self.run_ids.values()))


def resolve_store(ws: Workspace, uri: str | None) -> Store:
    """``uri``, else ``MLFLOW_TRACKING_URI``, else the workspace's sqlite store (see the module)."""
    chosen = uri or os.environ.get(URI_ENV)
    if chosen:  # anything MLflow accepts (http://host:5000, sqlite:///path, databricks, a folder)
        return Store(uri=chosen, artifact_root=None, default=False)
    folder = ws.store / "mlflow"
    folder.mkdir(parents=True, exist_ok=True)
    return Store(uri=f"sqlite:///{folder / 'mlflow.db'}", artifact_root=folder / "artifacts", default=True)


def probe(uri: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """An http(s) tracking server must accept a connection within ``timeout_s`` (else one IlgateError)."""
    parts = urlsplit(uri)
    if parts.scheme not in ("http", "https"):
        return
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        raise UsageError(f"--tracking-uri {uri!r} has no valid port") from None
    try:
        socket.create_connection((parts.hostname or "localhost", port), timeout=timeout_s).close()
    except OSError as exc:
        raise IlgateError(f"the MLflow tracking server {uri} accepts no connection within {timeout_s:g} s "
                          f"({exc.strerror or exc}): start it (`mlflow server`) or pass another "
                          "--tracking-uri; nothing was exported") from None


@contextmanager
def _quiet_and_bounded() -> Iterator[None]:
    """MLflow's INFO logging off and its HTTP retries bounded, for this export only."""
    saved_env = {k: os.environ.get(k) for k in HTTP_RETRIES}
    saved_levels = {name: logging.getLogger(name).level for name in QUIET}
    for k, v in HTTP_RETRIES.items():
        os.environ.setdefault(k, v)
    for name in QUIET:
        logging.getLogger(name).setLevel(logging.WARNING)
    try:
        yield
    finally:
        for k, old in saved_env.items():
            if old is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = old
        for name, level in saved_levels.items():
            logging.getLogger(name).setLevel(level)


def _mlflow() -> Any:
    try:
        from mlflow.tracking import MlflowClient  # noqa: PLC0415 - the optional extra, only here
    except ImportError:
        raise IlgateError("MLflow is not installed: pip install 'ilgate[mlflow]'") from None
    return MlflowClient


def _ms(iso: str | None) -> int | None:
    if not iso:
        return None
    try:
        return int(_dt.datetime.fromisoformat(iso).timestamp() * 1000)
    except ValueError:
        return None


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:300] + "…"


def export_mlflow(run: TrackedRun, store: Store, experiment: str = DEFAULT_EXPERIMENT) -> MlflowExport:
    """Write ``run`` (and its children) to ``store`` under ``experiment``, unless it is there already."""
    probe(store.uri)  # before importing MLflow (seconds): an unreachable server fails at once
    client_cls = _mlflow()
    with _quiet_and_bounded():
        try:
            client = client_cls(tracking_uri=store.uri)
            experiment_id = _experiment(client, experiment, store)
            existing = _existing(client, experiment_id, run.key)
        except IlgateError:
            raise
        except Exception as exc:  # whatever the store raises (MlflowException, a driver's, an OSError)
            raise IlgateError(f"MLflow at {store.uri}: {_one_line(exc)}; nothing was exported") from None
        result = MlflowExport("created", store.uri, experiment, experiment_id)
        done = next((r for r in existing if r.info.status == "FINISHED"
                     and r.data.tags.get(DIGEST_TAG) == run.digest), None)
        if done is not None and len(existing) == 1:
            result.status = "unchanged"
            result.run_ids = _known_ids(client, experiment_id, run, done)
            return result
        if existing:
            result.status = "replaced"
            _delete(client, experiment_id, existing)
        created: list[str] = []
        try:
            _write_all(client, experiment_id, run, created, result)
        except Exception as exc:
            _delete_ids(client, created)
            raise IlgateError(f"MLflow at {store.uri}: exporting {run.key} failed ({_one_line(exc)}); the "
                              "partial run was deleted, nothing was kept: export again") from None
    return result


def _experiment(client: Any, name: str, store: Store) -> str:
    found = client.get_experiment_by_name(name)
    if found is None:
        location = None
        if store.artifact_root is not None:
            location = (store.artifact_root / name.replace("/", "_")).as_uri()
        return client.create_experiment(name, artifact_location=location)
    if found.lifecycle_stage != "active":
        raise IlgateError(f"MLflow experiment {name!r} at {store.uri} is deleted: restore it "
                          "(`mlflow experiments restore`) or pass another --experiment; nothing was exported")
    return found.experiment_id


def _quote(value: str) -> str:
    return value.replace("\\", "\\\\").replace("'", "\\'")


def _existing(client: Any, experiment_id: str, key: str) -> list[Any]:
    return list(client.search_runs([experiment_id], f"tags.`{ID_TAG}` = '{_quote(key)}'", max_results=100))


def _children_of(client: Any, experiment_id: str, parent_id: str) -> list[Any]:
    return list(client.search_runs([experiment_id], f"tags.`{PARENT_TAG}` = '{_quote(parent_id)}'",
                                   max_results=1000))


def _known_ids(client: Any, experiment_id: str, run: TrackedRun, parent: Any) -> dict[str, str]:
    ids = {run.key: parent.info.run_id}
    for child in _children_of(client, experiment_id, parent.info.run_id):
        ids[child.data.tags.get(ID_TAG, child.info.run_id)] = child.info.run_id
    return ids


def _delete(client: Any, experiment_id: str, runs: list[Any]) -> None:
    ids = []
    for r in runs:
        ids += [c.info.run_id for c in _children_of(client, experiment_id, r.info.run_id)] + [r.info.run_id]
    _delete_ids(client, ids)


def _delete_ids(client: Any, ids: list[str]) -> None:
    for run_id in ids:
        try:
            client.delete_run(run_id)
        except Exception:  # noqa: BLE001 - best effort: an unfinished run is replaced by the next export
            pass


def _write_all(client: Any, experiment_id: str, run: TrackedRun, created: list[str],
               result: MlflowExport) -> None:
    now = int(time.time() * 1000)
    parent = _write_one(client, experiment_id, run, None, created, now)
    result.run_ids[run.key] = parent
    children = [(c, _write_one(client, experiment_id, c, parent, created, now)) for c in run.children]
    for child, child_id in children:
        _finish(client, child_id, child)
        result.run_ids[child.key] = child_id
    _finish(client, parent, run)


def _write_one(client: Any, experiment_id: str, run: TrackedRun, parent: str | None, created: list[str],
               now: int) -> str:
    from mlflow.entities import Metric, Param, RunTag  # noqa: PLC0415 - the optional extra, only here

    when = _ms(run.started_at) or now
    tags = {ID_TAG: run.key} | ({PARENT_TAG: parent} if parent else {})
    made = client.create_run(experiment_id, start_time=when, tags=tags, run_name=run.name)
    run_id = made.info.run_id
    created.append(run_id)
    note = {"mlflow.note.content": run.tags["ilgate.summary"]} if "ilgate.summary" in run.tags else {}
    params = [Param(k, v) for k, v in run.params.items()]
    tag_list = [RunTag(k, v) for k, v in (run.tags | note).items() if k != ID_TAG]
    metrics = [Metric(k, v, when, 0) for k, v in run.metrics.items()]
    metrics += [Metric(k, v, when, step) for k, points in run.curves.items() for step, v in points]
    small = params + tag_list
    for i in range(0, len(small), MAX_PARAMS_TAGS):
        chunk = small[i:i + MAX_PARAMS_TAGS]
        client.log_batch(run_id, params=[p for p in chunk if isinstance(p, Param)],
                         tags=[t for t in chunk if isinstance(t, RunTag)], synchronous=True)
    for i in range(0, len(metrics), MAX_METRICS):
        client.log_batch(run_id, metrics=metrics[i:i + MAX_METRICS], synchronous=True)
    if run.artifacts:
        with tempfile.TemporaryDirectory(prefix="ilgate-mlflow-") as tmp:
            client.log_artifacts(run_id, str(stage_artifacts(run, Path(tmp) / "files")))
    return run_id


def _finish(client: Any, run_id: str, run: TrackedRun) -> None:
    """The digest goes last, with FINISHED: a run without both is an export that did not finish."""
    from mlflow.entities import RunTag  # noqa: PLC0415 - the optional extra, only here

    client.log_batch(run_id, tags=[RunTag(DIGEST_TAG, run.digest)], synchronous=True)
    client.set_terminated(run_id, "FINISHED")
