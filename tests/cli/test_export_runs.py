"""`ilgate export mlflow` and `export wandb` (issue 21), on a real ladder run and its gate runs.

The world: an SO-100 dataset written by lerobot's API, frozen with its robot card, a tiny chunked
rung trained under two seeds and gated under the (tiny) no-simulator gate file by
``ilgate.ladder.run_ladder``, signed; the first seed is the rung's first approval in the ledger,
the second an unrecorded promotion. MLflow is a real sqlite tracking store (the workspace's
default one, made once for the module: its schema takes seconds) read back through
``MlflowClient``; W&B writes real offline run folders, read back from the ``.wandb`` log.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections import defaultdict
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.hashing import file_sha256
from ilgate.ladder import run_ladder
from ilgate.policies.checkpoint import read_manifest
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.synthetic import write_so100_dataset
from ilgate.signing import generate_key, load_signing_key, write_trusted_keys
from ilgate.workspace import init_workspace
from tests.no_sim import tiny_no_sim_file

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
mlflow_client = pytest.importorskip("mlflow.tracking")
pytest.importorskip("wandb")

TINY = {"policy": {"chunked": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1,
                               "chunk_size": 4, "n_action_steps": 2}},
        "train": {"steps": 60, "batch_size": 16, "val_every": 20, "lr": 3e-3}}
CARD = 'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'

@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    source = write_so100_dataset(root / "source", 16)
    (root / "robot.toml").write_text(CARD)
    ws = init_workspace(root / "ws", no_sim=True)
    ws.gate_file.write_text(tiny_no_sim_file())
    rel = freeze_dataset(ws, source, FreezeOptions(robot_card=root / "robot.toml")).release_id
    proc = freeze_processor(ws, rel).processor_id
    key = generate_key(root / "keys" / "ci.pem")
    write_trusted_keys(root / "trusted.json", [key])
    out = run_ladder(ws, rel, proc, stages=["chunked"], seeds=2, config=TINY, keep_going=True, progress=False,
                     signing_key=load_signing_key(root / "keys" / "ci.pem"))
    assert out.decision == "promote", out.verdict  # a first approval: the ledger has entry 0
    ladder = json.loads((ws.reports / out.ladder_id / "ladder.json").read_text())
    rung = ladder["rungs"][0]
    recorded = rung["seed_runs"][rung["checkpoints"].index(rung["representative"])]
    unrecorded = next(r for r in rung["seed_runs"] if r != recorded)
    return {"root": root, "ws": ws, "ladder": out.ladder_id, "ladder_json": ladder, "run": recorded,
            "unrecorded": unrecorded, "key_id": key["key_id"], "trusted": root / "trusted.json",
            "db": f"sqlite:///{ws.store / 'mlflow' / 'mlflow.db'}"}


@pytest.fixture(autouse=True)
def inside(lab, monkeypatch):
    monkeypatch.chdir(lab["ws"].root)
    for name in ("MLFLOW_TRACKING_URI", "ILGATE_STORE"):
        monkeypatch.delenv(name, raising=False)


def invoke(*args: str):
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    return res


def client(lab):
    return mlflow_client.MlflowClient(tracking_uri=lab["db"])


def runs_of(lab, experiment="ilgate", view=1):  # MLflow's ViewType: 1 active only, 2 deleted only
    c = client(lab)
    exp = c.get_experiment_by_name(experiment)
    return [] if exp is None else list(c.search_runs([exp.experiment_id], run_view_type=view))


def report_of(lab, run_id):
    folder = lab["ws"].reports / run_id
    return tuple(json.loads((folder / name).read_text()) for name in ("report.json", "decision.json"))


# ---- MLflow -----------------------------------------------------------------------------------
def test_a_gate_run_is_read_back_from_mlflow_with_its_values(lab, tmp_path):
    res = invoke("export", "mlflow", lab["run"][:10], "--trusted-keys", lab["trusted"], "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["status"] in ("created", "unchanged") and out["tracking_uri"] == lab["db"]
    c = client(lab)
    run = c.get_run(out["mlflow_run_id"])
    report, decision = report_of(lab, lab["run"])
    manifest = read_manifest(lab["ws"], decision["checkpoint_id"])
    p, m, t = run.data.params, run.data.metrics, run.data.tags
    assert run.info.status == "FINISHED" and run.info.run_name == lab["run"]
    assert p["release_id"] == decision["release_id"] and p["checkpoint_id"] == decision["checkpoint_id"]
    assert p["processor_id"] == decision["inputs"]["processor"]["id"]
    assert p["gate_file.sha256"] == decision["inputs"]["gate_file"]["sha256"]
    assert p["policy.chunk_size"] == "4" and p["train.steps"] == "60" and p["baseline_id"] == "null"
    gate_metrics = {f"{g['gate']}.{k}": v for g in report["gates"] for k, v in g["metrics"].items()
                    if isinstance(v, (int, float))}
    assert len(gate_metrics) > 50 and {k: m[k] for k in gate_metrics} == pytest.approx(gate_metrics)
    loss = c.get_metric_history(run.info.run_id, "train/loss")
    assert [x.step for x in loss] == manifest.curves.train.step
    assert [x.value for x in loss] == pytest.approx(manifest.curves.train.values["loss"])
    assert len(c.get_metric_history(run.info.run_id, "val/loss")) == len(manifest.curves.val.step)
    assert t["ilgate.id"] == t["ilgate.run_id"] == lab["run"] and t["ilgate.verdict"] == "promote"
    assert t["ilgate.first_approval"] == "true" and t["ilgate.ledger_seq"] == "0"
    assert t["ilgate.signing_key_id"] == lab["key_id"] and t["ilgate.signature"] == "verified"
    assert t["ilgate.gate.offline"] == "pass" and t["ilgate.decision_digest"] == decision["digest"]
    folder = lab["ws"].reports / lab["run"]
    listed = {a.path: a.file_size for a in c.list_artifacts(run.info.run_id)}
    assert listed == {n: (folder / n).stat().st_size for n in ("report.html", "report.json", "decision.json")}
    local = Path(c.download_artifacts(run.info.run_id, "", str(tmp_path)))
    assert {n: file_sha256(local / n) for n in listed} == {n: file_sha256(folder / n) for n in listed}


def test_a_second_export_changes_nothing(lab):
    first = invoke("export", "mlflow", lab["run"], "--json")
    assert first.exit_code == 0, first.output
    before = runs_of(lab)
    run_id = json.loads(first.stdout)["mlflow_run_id"]
    histories = {k: len(client(lab).get_metric_history(run_id, k)) for k in ("train/loss", "val/loss")}
    again = invoke("export", "mlflow", lab["run"])
    assert again.exit_code == 0, again.output
    assert again.stdout.startswith(f"{lab['run']}: already exported to MLflow experiment 'ilgate' at "
                                   f"{lab['db']} as run {run_id}, unchanged: nothing written")
    after = runs_of(lab)
    assert sorted(r.info.run_id for r in after) == sorted(r.info.run_id for r in before)
    assert histories == {k: len(client(lab).get_metric_history(run_id, k)) for k in histories}


def test_a_ladder_is_a_parent_run_with_a_child_per_seed(lab):
    res = invoke("export", "mlflow", lab["ladder"], "--trusted-keys", lab["trusted"], "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    c = client(lab)
    parent = c.get_run(out["mlflow_run_id"])
    rung = lab["ladder_json"]["rungs"][0]
    t = parent.data.tags
    assert t["ilgate.kind"] == "ladder" and t["ilgate.verdict"] == "promote"
    assert t["ilgate.approved_checkpoint"] == rung["representative"] and t["ilgate.ledger_seq"] == "0"
    assert t["ilgate.first_approval"] == "true" and t["ilgate.signing_key_id"] == lab["key_id"]
    assert parent.data.params["seeds"] == "2" and parent.data.params["rung.chunked.policy.dim_model"] == "16"
    means = {f"chunked/{k}.mean": v["mean"] for k, v in rung["metrics"].items() if v["mean"] is not None}
    assert {k: parent.data.metrics[k] for k in means} == pytest.approx(means)
    assert [a.path for a in c.list_artifacts(parent.info.run_id)] == ["ladder.json"]
    exp = parent.info.experiment_id
    children = c.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'")
    by_seed = {r.data.tags["ilgate.seed"]: r for r in children}
    assert sorted(by_seed) == ["0", "1"] and len(children) == 2
    for seed, child in by_seed.items():
        assert child.data.tags["ilgate.run_id"] == rung["seed_runs"][int(seed)]
        assert child.data.params["checkpoint_id"] == rung["checkpoints"][int(seed)]
        assert child.data.tags["ilgate.signature"] == "verified" and child.info.status == "FINISHED"
    # Only the representative was recorded; the other seed's promotion is its own gates' verdict.
    rep = rung["checkpoints"].index(rung["representative"])
    assert by_seed[str(rep)].data.tags["ilgate.ledger_seq"] == "0"
    assert by_seed[str(1 - rep)].data.tags["ilgate.ledger_seq"] == "none"
    count = len(runs_of(lab))
    again = invoke("export", "mlflow", lab["ladder"], "--trusted-keys", lab["trusted"], "--json")
    assert again.exit_code == 0 and json.loads(again.stdout)["status"] == "unchanged", again.output
    assert len(runs_of(lab)) == count


def test_an_unrecorded_seed_run_alone_is_refused_as_gate_check_refuses_it(lab):
    res = invoke("export", "mlflow", lab["unrecorded"])
    assert res.exit_code == 1
    assert res.stderr == (f"Error: {lab['unrecorded']} does not verify, so it is not exported: the promotion "
                          "is not recorded in manifests/ledger.jsonl\n")


def test_an_unreachable_server_is_one_line_within_seconds_and_nothing_is_logged(lab):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    before = len(runs_of(lab))
    t0 = time.perf_counter()
    res = invoke("export", "mlflow", lab["run"], "--tracking-uri", f"http://127.0.0.1:{port}")
    assert time.perf_counter() - t0 < 5
    assert res.exit_code == 1 and res.stdout == ""
    assert res.stderr.startswith(f"Error: the MLflow tracking server http://127.0.0.1:{port} accepts no "
                                 "connection within 5 s") and res.stderr.count("\n") == 1, res.stderr
    assert len(runs_of(lab)) == before


def test_a_failure_midway_deletes_the_partial_run_and_a_retry_starts_clean(lab, tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the artifact folder should go")
    client(lab).create_experiment("broken", artifact_location=(blocker / "artifacts").as_uri())
    res = invoke("export", "mlflow", lab["run"], "--experiment", "broken")
    assert res.exit_code == 1 and res.stderr.count("\n") == 1, res.output
    assert res.stderr.startswith(f"Error: MLflow at {lab['db']}: exporting {lab['run']} failed (")
    assert res.stderr.endswith("the partial run was deleted, nothing was kept: export again\n")
    assert runs_of(lab, "broken") == []
    deleted = runs_of(lab, "broken", view=2)  # it got as far as its params and metrics
    assert len(deleted) == 1 and deleted[0].data.params["checkpoint_id"]
    blocker.unlink()  # the store can write again
    retry = invoke("export", "mlflow", lab["run"], "--experiment", "broken", "--json")
    assert retry.exit_code == 0 and json.loads(retry.stdout)["status"] == "created", retry.output
    assert [r.info.status for r in runs_of(lab, "broken")] == ["FINISHED"]


def test_a_tampered_report_or_ladder_is_refused_and_nothing_is_logged(lab):
    before = len(runs_of(lab))
    for path, what in ((lab["ws"].reports / lab["run"] / "report.json", "gate run"),
                       (lab["ws"].reports / lab["ladder"] / "ladder.json", "ladder")):
        original = path.read_bytes()
        doc = json.loads(original)
        if what == "gate run":
            doc["gates"][0]["metrics"]["action_l1"] = 0.0  # a better-looking number
        else:
            doc["approved_stage"] = "act"
        path.write_text(json.dumps(doc))
        try:
            res = invoke("export", "mlflow", path.parent.name)
        finally:
            path.write_bytes(original)
        assert res.exit_code == 1 and res.stderr.count("\n") == 1, res.output
        assert "altered" in res.stderr and "not exported" in res.stderr, res.stderr
    assert len(runs_of(lab)) == before


def test_usage_and_unknown_ids(lab):
    assert invoke("export", "mlflow").exit_code == 2
    res = invoke("export", "mlflow", "run-ffffffff")
    assert res.exit_code == 1 and res.stderr.startswith("Error: no gate run or ladder run 'run-ffffffff' in ")
    res = invoke("export", "wandb", "../elsewhere")
    assert res.exit_code == 1 and "is not a gate-run or ladder id" in res.stderr


# ---- W&B --------------------------------------------------------------------------------------
def wandb_log(folder: Path) -> dict[str, list]:
    from wandb.proto import wandb_internal_pb2 as pb
    from wandb.sdk.internal import datastore

    store = datastore.DataStore()
    store.open_for_scan(str(next(folder.glob("run-*.wandb"))))
    records = defaultdict(list)
    while (data := store.scan_data()) is not None:
        rec = pb.Record()
        rec.ParseFromString(data)
        kind = rec.WhichOneof("record_type")
        records[kind].append(getattr(rec, kind))
    return records


def test_wandb_writes_one_offline_run_folder_with_the_values(lab, tmp_path):
    res = invoke("export", "wandb", lab["run"], "--dir", tmp_path, "--json")
    assert res.exit_code == 0, res.output
    folder = Path(json.loads(res.stdout)["folders"][lab["run"]])
    assert folder.parent == tmp_path / "wandb" and folder.name.endswith(f"-{lab['run']}")
    report, decision = report_of(lab, lab["run"])
    log = wandb_log(folder)
    run = log["run"][0]
    assert run.run_id == lab["run"] and run.project == "ilgate" and "promote" in run.tags
    config = {u.key: json.loads(u.value_json) for u in run.config.update}
    assert config["checkpoint_id"] == decision["checkpoint_id"] and config["policy.chunk_size"] == "4"
    summary = {u.key or "/".join(u.nested_key): json.loads(u.value_json)
               for s in log["summary"] for u in s.update}
    offline = next(g for g in report["gates"] if g["gate"] == "offline")["metrics"]
    assert summary["offline.action_l1"] == pytest.approx(offline["action_l1"])
    assert summary["ilgate.verdict"] == "promote" and summary["ilgate.ledger_seq"] == "0"
    losses = [json.loads(i.value_json) for h in log["history"] for i in h.item
              if (i.key or "/".join(i.nested_key)) == "train/loss"]
    assert len(losses) == TINY["train"]["steps"]
    saved = {f.path for r in log["files"] for f in r.files}
    assert {"report.html", "report.json", "decision.json"} <= saved
    assert file_sha256(folder / "files" / "report.json") == file_sha256(lab["ws"].reports / lab["run"]
                                                                         / "report.json")
    again = invoke("export", "wandb", lab["run"], "--dir", tmp_path)
    assert again.exit_code == 0 and again.stdout.startswith(f"{lab['run']}: already exported to {folder}")
    assert [p.name for p in (tmp_path / "wandb").glob("offline-run-*")] == [folder.name]
