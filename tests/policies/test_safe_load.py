"""A crafted checkpoint folder is refused before lerobot imports anything it names."""

from __future__ import annotations

import json

import pytest

from ilgate.errors import IntegrityError
from ilgate.policies.safe_load import check_policy_config, check_processor_files

GOOD_PRE = {"name": "policy_preprocessor", "steps": [
    {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
    {"registry_name": "to_batch_processor", "config": {}},
    {"registry_name": "normalizer_processor", "config": {"eps": 1e-8},
     "state_file": "policy_preprocessor_step_3_normalizer_processor.safetensors"}]}
GOOD_POST = {"name": "policy_postprocessor", "steps": [
    {"registry_name": "unnormalizer_processor", "config": {},
     "state_file": "policy_postprocessor_step_0_unnormalizer_processor.safetensors"},
    {"registry_name": "device_processor", "config": {"device": "cpu"}}]}


def _folder(tmp_path, pre=GOOD_PRE, post=GOOD_POST, cfg=None):
    (tmp_path / "policy_preprocessor.json").write_text(json.dumps(pre))
    (tmp_path / "policy_postprocessor.json").write_text(json.dumps(post))
    (tmp_path / "config.json").write_text(json.dumps(cfg if cfg is not None else {"type": "act"}))
    return tmp_path


def test_ilgate_written_folder_passes(tmp_path):
    folder = _folder(tmp_path)
    check_processor_files(folder, "checkpoint ckpt-x")
    assert check_policy_config(folder, "checkpoint ckpt-x", frozenset({"act"}))["type"] == "act"


@pytest.mark.parametrize("step,needle", [
    ({"class": "subprocess.Popen", "config": {"args": ["touch", "/tmp/pwned"]}}, "'subprocess.Popen'"),
    ({"registry_name": "my_evil_step", "config": {}}, "'my_evil_step'"),
    ({"registry_name": "normalizer_processor", "class": "os.system", "config": {}}, "'normalizer_processor'"),
])
def test_unknown_steps_are_refused(tmp_path, step, needle):
    pre = {**GOOD_PRE, "steps": [*GOOD_PRE["steps"], step]}
    with pytest.raises(IntegrityError) as err:
        check_processor_files(_folder(tmp_path, pre=pre), "checkpoint ckpt-x")
    assert str(err.value).startswith(
        f"checkpoint ckpt-x names processor step {needle} which ilgate does not load"
    )


def test_state_file_outside_the_folder_is_refused(tmp_path):
    post = {
        "steps": [{"registry_name": "unnormalizer_processor", "config": {}, "state_file": "../../etc/passwd"}]
    }
    with pytest.raises(IntegrityError, match="not one ilgate writes"):
        check_processor_files(_folder(tmp_path, post=post), "checkpoint ckpt-x")


@pytest.mark.parametrize("content,needle", [("[]", "no list of steps"), ("{", "not valid JSON")])
def test_malformed_processor_json(tmp_path, content, needle):
    folder = _folder(tmp_path)
    (folder / "policy_preprocessor.json").write_text(content)
    with pytest.raises(IntegrityError, match=needle):
        check_processor_files(folder, "checkpoint ckpt-x")


def test_config_type_must_be_known(tmp_path):
    with pytest.raises(IntegrityError, match="policy type 'vqbet' which ilgate does not load"):
        check_policy_config(
            _folder(tmp_path, cfg={"type": "vqbet"}), "checkpoint ckpt-x", frozenset({"act"})
        )
    with pytest.raises(IntegrityError, match="not an object"):
        check_policy_config(_folder(tmp_path, cfg=[1]), "checkpoint ckpt-x", frozenset({"act"}))
