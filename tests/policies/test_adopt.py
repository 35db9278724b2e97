"""`ilgate adopt` (issue 21): checkpoints lerobot-train made, gated like ilgate's own.

Someone else's data (an SO-100-style arm with a tracked cube, written by lerobot's own writer) is
frozen; its train split is exported with `ilgate export train-split`; the real `lerobot-train`
CLI trains tiny ACT and Diffusion policies on the export and a tiny ACT on the whole release tree
(the mistake the issue found). Each pretrained_model folder is adopted unmodified and gated under
the no-simulator gate file to a signed decision that `gate check --trusted-keys --policy`
verifies; the whole-release one is refused for its test-split statistics with the remedy named.
Crafted folders for each bad input are refused with nothing stored, executed or fetched.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from ilgate.release.synthetic import write_so100_dataset
from ilgate.signing import generate_key, write_trusted_keys
from ilgate.workspace import find_workspace
from tests.no_sim import invoke, tiny_no_sim_file

CARD = 'action_kind = "joint_position"\nunits = "deg"\ngrippers = ["gripper"]\n'
STEPS = 3
COMMON = [
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--wandb.enable=false",
    "--num_workers=0",
    f"--steps={STEPS}",
    "--batch_size=4",
    f"--save_freq={STEPS}",
    "--log_freq=1",
    "--seed=7",
]
TINY = {
    "act": [
        "--policy.type=act",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_vae_encoder_layers=1",
        "--policy.chunk_size=4",
        "--policy.n_action_steps=2",
    ],
    "diffusion": [
        "--policy.type=diffusion",
        "--policy.n_obs_steps=2",
        "--policy.horizon=8",
        "--policy.n_action_steps=4",
        "--policy.down_dims=[16,32]",
        "--policy.n_groups=4",
        "--policy.diffusion_step_embed_dim=16",
        "--policy.num_inference_steps=3",
        "--policy.noise_scheduler_type=DDIM",
        "--policy.drop_n_last_frames=3",
    ],
}
def lerobot_train(dataset: Path, out: Path, policy: str) -> subprocess.Popen:
    """The real lerobot-train console script, offline, one thread, a few steps."""
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "OMP_NUM_THREADS": "1",
        "HF_HOME": str(out.parent / "hf"),
    }
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset}",
        f"--output_dir={out}",
        *TINY[policy],
        *COMMON,
    ]
    log = open(out.parent / f"{out.name}.log", "w")  # noqa: SIM115 - closed with the process below
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("adopt")
    source = write_so100_dataset(root / "source", 16, with_object=True)
    (root / "robot.toml").write_text(CARD)
    (root / "ws").mkdir()
    mp = pytest.MonkeyPatch()
    mp.chdir(root / "ws")
    mp.delenv("ILGATE_SIGNING_KEY", raising=False)
    try:
        code, out, err = invoke("init", "--no-sim", "--json")
        assert code == 0, err
        gates = Path(json.loads(out)["gate_file"])
        gates.write_text(tiny_no_sim_file())
        code, out, err = invoke(
            "freeze-dataset", str(source), "--robot-card", str(root / "robot.toml"), "--json"
        )
        assert code == 0, err
        rel = json.loads(out)["release_id"]
        code, out, err = invoke("freeze-processor", "--release", rel, "--json")
        assert code == 0, err
        proc = json.loads(out)["processor_id"]
        code, out, err = invoke("export", "train-split", rel, "--out", str(root / "train"), "--json")
        assert code == 0, err
        release_tree = find_workspace().release_dir(rel)
        runs = {
            "act": lerobot_train(root / "train", root / "act", "act"),
            "diffusion": lerobot_train(root / "train", root / "diffusion", "diffusion"),
            "whole": lerobot_train(release_tree, root / "whole", "act"),
        }
        for name, p in runs.items():
            assert p.wait(timeout=600) == 0, (root / f"{name}.log").read_text()[-3000:]
        folders = {n: root / n / "checkpoints" / f"{STEPS:06d}" / "pretrained_model" for n in runs}
        key = generate_key(root / "keys" / "ci.pem")
        write_trusted_keys(root / "trusted.json", [key])
        yield {
            "root": root,
            "ws": root / "ws",
            "release": rel,
            "processor": proc,
            "gates": gates,
            "folders": folders,
            "key": root / "keys" / "ci.pem",
        }
    finally:
        mp.undo()


@pytest.fixture
def no_network(monkeypatch):
    """Every outgoing network connection attempt, recorded and refused (local sockets pass)."""
    attempts: list = []
    connect, connect_ex = socket.socket.connect, socket.socket.connect_ex

    def guard(real):
        def call(self, address, *a, **k):
            if self.family in (socket.AF_INET, socket.AF_INET6):
                attempts.append(address)
                raise OSError("network disabled in this test")
            return real(self, address, *a, **k)

        return call

    monkeypatch.setattr(socket.socket, "connect", guard(connect))
    monkeypatch.setattr(socket.socket, "connect_ex", guard(connect_ex))
    return attempts


def adopt(world, folder: Path, *extra: str) -> tuple[int, str, str]:
    return invoke(
        "adopt", str(folder), "--release", world["release"], "--processor", world["processor"], *extra
    )


@pytest.fixture(scope="module")
def adopted(world):
    os.chdir(world["ws"])
    out = {}
    for name, folder in world["folders"].items():
        code, stdout, err = adopt(world, folder, "--json")
        assert code == 0, err
        out[name] = json.loads(stdout)
    return out


def store_state(ws: Path) -> tuple:
    store = ws / ".ilgate"
    ckpts = (
        sorted(p.name for p in (store / "checkpoints").glob("*")) if (store / "checkpoints").exists() else []
    )
    manifests = sorted(p.name for p in (ws / "manifests" / "checkpoints").glob("*.json"))
    scratch = sorted(p.name for p in (store / "tmp").glob("*")) if (store / "tmp").exists() else []
    return ckpts, manifests, scratch


@pytest.mark.parametrize("name", ["act", "diffusion"])
def test_a_checkpoint_trained_on_the_export_adopts_with_train_split_provenance(
    world, adopted, name, monkeypatch
):
    monkeypatch.chdir(world["ws"])
    doc = adopted[name]
    origin = doc["origin"]
    assert origin["policy_type"] == name and origin["trainer"] == "lerobot-train"
    assert origin["steps"] == STEPS and origin["seed"] == 7 and origin["batch_size"] == 4
    assert origin["dataset_root"] == str(world["root"] / "train")
    seen = origin["episodes_seen"]
    assert seen["known"] and set(seen["by_split"]) == {"train"}
    # the lineage maps the export's episodes back to the release's train split, one for one
    lineage = json.loads((world["root"] / "train" / "meta/ilgate_lineage.json").read_text())
    assert seen["episodes"] == sorted(lineage["episodes"].values())
    modes = {f["feature"]: (f["mode"], f["statistics"]) for f in origin["normalisation"]}
    if name == "act":  # lerobot's ACT maps STATE and ACTION, not ENV
        assert modes == {
            "observation.state": ("MEAN_STD", "train_split"),
            "action": ("MEAN_STD", "train_split"),
            "observation.environment_state": ("IDENTITY", "none"),
        }
    else:  # Diffusion: min/max of STATE and ACTION
        assert modes == {
            "observation.state": ("MIN_MAX", "train_split"),
            "action": ("MIN_MAX", "train_split"),
            "observation.environment_state": ("IDENTITY", "none"),
        }
    assert doc["integrity_problems"] == []
    # stored unmodified: every file of the folder, byte for byte, and nothing else
    src = world["folders"][name]
    stored = Path(doc["path"])
    assert sorted(p.name for p in stored.iterdir()) == sorted(p.name for p in src.iterdir())
    assert all(sha(stored / p.name) == sha(p) for p in src.iterdir())
    manifest = json.loads(
        (world["ws"] / "manifests" / "checkpoints" / f"{doc['checkpoint_id']}.json").read_text()
    )
    assert manifest["format"] == "ilgate.checkpoint/4" and manifest["stage"] == f"lerobot_{name}"
    assert {f["path"]: f["sha256"] for f in manifest["files"]} == {p.name: sha(p) for p in src.iterdir()}
    # adopting the same folder again is the same checkpoint
    code, out, _ = adopt(world, src, "--json")
    assert code == 0 and json.loads(out)["checkpoint_id"] == doc["checkpoint_id"]


@pytest.mark.parametrize("name", ["act", "diffusion"])
def test_an_adopted_checkpoint_is_gated_to_a_decision_gate_check_verifies(
    world, adopted, name, monkeypatch, no_network
):
    monkeypatch.chdir(world["ws"])
    ckpt = adopted[name]["checkpoint_id"]
    code, out, err = invoke(
        "gate", "run", "--checkpoint", ckpt, "--keep-going", "--signing-key", str(world["key"]), "--json"
    )
    assert code in (0, 3), err
    run = json.loads(out)
    report = json.loads((world["ws"] / run["report_path"]).read_text())
    gates = {g["gate"]: g for g in report["gates"]}
    assert list(gates) == ["offline", "sequence_replay", "delay_drop", "shadow", "hardware_card"]
    assert gates["offline"]["metrics"]["integrity_problems"] == 0
    assert all(g["status"] in ("pass", "fail") for g in gates.values()), {
        k: g["reason"] for k, g in gates.items()
    }
    timing = gates["delay_drop"]["details"]
    assert timing["plant"] == "logged"
    code, _, err = invoke(
        "gate",
        "check",
        run["decision_path"],
        "--trusted-keys",
        str(world["root"] / "trusted.json"),
        "--policy",
        str(world["gates"]),
    )
    assert code in (0, 3), err  # intact and verified: promoted (0) or refused on its merits (3)
    assert no_network == []


def test_a_checkpoint_trained_on_the_whole_release_is_refused_for_test_split_statistics(
    world, adopted, monkeypatch
):
    monkeypatch.chdir(world["ws"])
    doc = adopted["whole"]
    origin = doc["origin"]
    stats = {f["feature"]: f["statistics"] for f in origin["normalisation"]}
    assert stats["observation.state"] == stats["action"] == "all_episodes"
    assert origin["episodes_seen"]["known"] and origin["episodes_seen"]["by_split"]["test"] > 0
    assert any(
        "test-split statistics" in p and "ilgate export train-split" in p for p in doc["integrity_problems"]
    )
    code, out, err = invoke(
        "gate", "run", "--checkpoint", doc["checkpoint_id"], "--only", "offline", "--json"
    )
    assert code == 3
    report = json.loads((world["ws"] / json.loads(out)["report_path"]).read_text())
    offline = report["gates"][0]
    assert offline["status"] == "fail" and offline["metrics"]["integrity_problems"] == 2
    assert "trained with test-split statistics" in offline["reason"]
    assert f"ilgate export train-split {world['release']}" in offline["reason"]


# ---- bad input --------------------------------------------------------------------------------
def _edit_json(folder: Path, name: str, edit) -> None:
    doc = json.loads((folder / name).read_text())
    edit(doc)
    (folder / name).write_text(json.dumps(doc))


def _lie_about_dtype(folder: Path) -> None:
    path = folder / "model.safetensors"
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    first = next(k for k in header if k != "__metadata__")
    header[first]["dtype"] = "F16" if header[first]["dtype"] == "F32" else "F32"
    raw = json.dumps(header, separators=(",", ":")).encode().ljust(n)
    path.write_bytes(data[:8] + raw + data[8 + n :])


BAD = {
    "not a model folder": (lambda f: (f / "config.json").unlink(), "is not a lerobot model folder"),
    "hub policy type": (
        lambda f: _edit_json(f, "config.json", lambda d: d.update(type="pi0")),
        "runs on a pretrained model from a hub",
    ),
    "unknown policy type": (
        lambda f: _edit_json(f, "config.json", lambda d: d.update(type="tdmpc")),
        "policy type 'tdmpc' which ilgate does not load",
    ),
    "processor step not on the list": (
        lambda f: _edit_json(
            f,
            "policy_preprocessor.json",
            lambda d: d["steps"].append({"registry_name": "os_system_processor"}),
        ),
        "names processor step 'os_system_processor' which ilgate does not load",
    ),
    "processor step by class": (
        lambda f: _edit_json(
            f,
            "policy_preprocessor.json",
            lambda d: d["steps"].append({"class": "builtins.exec", "config": {}}),
        ),
        "names processor step 'builtins.exec'",
    ),
    "PEFT adapters": (lambda f: _edit_json(f, "config.json", lambda d: d.update(use_peft=True)), "PEFT"),
    "camera input": (
        lambda f: _edit_json(
            f,
            "config.json",
            lambda d: d["input_features"].update(
                {"observation.images.front": {"type": "VISUAL", "shape": [3, 84, 84]}}
            ),
        ),
        "camera inputs",
    ),
    "a file lerobot does not write": (
        lambda f: (f / "modeling_evil.py").write_text("import os\n"),
        "modeling_evil.py is not a file",
    ),
    "a symbolic link": (
        lambda f: (f / "README.md").symlink_to("/etc/passwd"),
        "README.md is a symbolic link",
    ),
    "header lies about a dtype": (_lie_about_dtype, "claims"),
    "truncated weights": (
        lambda f: (f / "model.safetensors").write_bytes((f / "model.safetensors").read_bytes()[:-64]),
        "bytes of tensor data",
    ),
    "features the release lacks": (
        lambda f: _edit_json(
            f, "config.json", lambda d: d["input_features"]["observation.state"].update(shape=[7])
        ),
        "reads observation.state of shape (7,)",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_crafted_folder_is_refused_with_nothing_stored_executed_or_fetched(
    world, adopted, case, tmp_path, monkeypatch, no_network
):
    monkeypatch.chdir(world["ws"])
    folder = tmp_path / "pretrained_model"
    shutil.copytree(world["folders"]["act"], folder)
    craft, message = BAD[case]
    craft(folder)
    before = store_state(world["ws"])
    loaded = set(sys.modules)
    code, out, err = adopt(world, folder)
    assert code == 1 and out == "", (code, out, err)
    assert err.startswith("Error: ") and err.count("\n") == 1 and message in err, err
    assert store_state(world["ws"]) == before
    assert no_network == []
    assert not {m for m in set(sys.modules) - loaded if "evil" in m or "peft" in m}


def test_usage_errors_exit_2(world, monkeypatch):
    monkeypatch.chdir(world["ws"])
    code, _, err = adopt(world, world["folders"]["act"], "--stage", "Not A Name")
    assert code == 2 and err.startswith("Error: --stage")


def test_dagger_refuses_an_adopted_checkpoint_before_anything_runs(world, adopted, monkeypatch):
    monkeypatch.chdir(world["ws"])
    before = sorted(p.name for p in (world["ws"] / "reports").iterdir())
    code, _, err = invoke("dagger", "--checkpoint", adopted["act"]["checkpoint_id"], "--rounds", "1",
                          "--episodes", "2", "--finetune")
    assert code == 2 and err.startswith("Error: checkpoint") and "adopted" in err and err.count("\n") == 1
    assert sorted(p.name for p in (world["ws"] / "reports").iterdir()) == before


def test_an_adopted_checkpoint_is_a_rung_of_the_ladder(world, adopted, monkeypatch):
    monkeypatch.chdir(world["ws"])
    code, out, err = invoke("ladder", "run", "--release", world["release"], "--processor", world["processor"],
                            "--stages", "chunked", "--seeds", "1", "--steps", "20", "--batch-size", "8",
                            "--adopted", adopted["act"]["checkpoint_id"], "--json")
    assert code in (0, 3), err
    doc = json.loads(out)
    assert [r["stage"] for r in doc["rungs"]] == ["chunked", "lerobot_act"]
    assert doc["rungs"][1]["representative"] == adopted["act"]["checkpoint_id"]
    ladder = json.loads((world["ws"] / doc["report_path"]).with_name("ladder.json").read_text())
    assert ladder["stages"] == ["chunked", "lerobot_act"]
    # a trained checkpoint is not an adopted rung, nor one judged on another release
    code, _, err = invoke("ladder", "run", "--release", world["release"], "--processor", world["processor"],
                          "--stages", "chunked", "--adopted", ladder["rungs"][0]["representative"])
    assert code == 2 and "was trained by ilgate" in err
