"""`ilgate train` in-process: output, --json, exit codes and one-line errors."""

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app


@pytest.fixture
def run(tiny_release, monkeypatch):
    monkeypatch.chdir(tiny_release.ws.root)
    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(app, list(args))

    return invoke


def _base(r, stage="bc"):
    return ["train", "--stage", stage, "--release", r.release_id, "--processor", r.processor_id,
            "--steps", "3", "--batch-size", "8", "--no-progress"]


def _config(tmp_path, r, stage="bc"):
    path = tmp_path / "tiny.toml"
    policy = r.tiny_config(stage)["policy"]
    lines = ["[policy]", *(f"{k} = {json.dumps(v)}" for k, v in policy.items()), "[train]", "val_every = 2"]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_train_prints_the_checkpoint_id(run, tiny_release, tmp_path):
    cfg = _config(tmp_path, tiny_release)
    result = run(*_base(tiny_release), "--config", str(cfg))
    assert result.exit_code == 0, result.output
    ckpt = result.stdout.strip().splitlines()[-1]
    assert ckpt.startswith("ckpt-") and tiny_release.ws.manifest_path("checkpoints", ckpt).is_file()
    as_json = run(*_base(tiny_release), "--config", str(cfg), "--json")
    assert as_json.exit_code == 0, as_json.output
    payload = json.loads(as_json.stdout.strip().splitlines()[-1])
    assert payload["checkpoint_id"] == ckpt and payload["stage"] == "bc"


def test_prefixes_resolve(run, tiny_release, tmp_path):
    args = ["train", "--stage", "bc", "--release", tiny_release.release_id[:8],
            "--processor", tiny_release.processor_id[:9], "--steps", "2", "--no-progress",
            "--config", str(_config(tmp_path, tiny_release)), "--json"]
    result = run(*args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.strip().splitlines()[-1])["checkpoint_id"].startswith("ckpt-")


def test_unknown_stage_is_a_usage_error(run, tiny_release):
    result = run("train", "--stage", "vqbet", "--release", tiny_release.release_id,
                 "--processor", tiny_release.processor_id)
    assert result.exit_code == 2
    assert (
        "Error: --stage must be one of bc, chunked, act, diffusion, intent, window_mlp, window_bc, "
        "latent_forecast, world_model, value, got 'vqbet'"
        in result.stderr
    )


def test_unknown_release_is_an_error(run, tiny_release):
    result = run(
        "train", "--stage", "bc", "--release", "rel-ffffffff", "--processor", tiny_release.processor_id
    )
    assert result.exit_code == 1
    assert result.stderr.startswith("Error: no dataset 'rel-ffffffff'")


def test_bad_config_file_is_an_error(run, tiny_release, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[policy]\nchunk_size = 10\n")
    result = run(*_base(tiny_release), "--config", str(bad))
    assert result.exit_code == 1
    assert result.stderr.strip() == "Error: stage 'bc' fixes chunk_size=1, got 10"
    missing = run(*_base(tiny_release), "--config", str(tmp_path / "none.toml"))
    assert missing.exit_code == 1 and "does not exist" in missing.stderr
