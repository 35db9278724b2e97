"""`ilgate` starts without the heavy libraries of the commands it does not run.

Each case runs in a fresh interpreter (this process has long since imported everything) and
reports which of the heavy libraries ended up in ``sys.modules``. The signed decision is made
here, through the runner and scripted gates (tests/gates/fakes); only the child must stay light.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import typer.main

from ilgate.cli import COMMANDS, Group, _load, app
from ilgate.gates.runner import run_gates
from ilgate.signing import generate_key, load_signing_key, write_trusted_keys
from tests.gates.fakes import ladder_text, make_inputs, make_workspace, registry

HEAVY = ("torch", "scipy", "matplotlib", "mujoco", "robosuite", "lerobot", "mlflow", "wandb")

# Runs the command line as the console script does, then prints its exit code and the heavy
# modules loaded, as the last line of stdout.
PROBE = """
import json, sys
from ilgate.cli import main
args, heavy = json.loads(sys.argv[1]), json.loads(sys.argv[2])
sys.argv = ["ilgate", *args]
try:
    main()
    code = 0
except SystemExit as exc:
    code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
print(json.dumps({"exit_code": code, "heavy": sorted(m for m in heavy if m in sys.modules)}))
"""


def _probe(*args: str, cwd=None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ILGATE_")}
    proc = subprocess.run([sys.executable, "-c", PROBE, json.dumps(args), json.dumps(HEAVY)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]) | {"output": proc.stdout + proc.stderr}


def test_importing_the_cli_loads_no_heavy_library():
    code = f"import sys, ilgate.cli; print([m for m in {HEAVY!r} if m in sys.modules])"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          check=True)
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("args", [("--help",), ("gate", "check", "--help"), ("keys", "--help"),
                                  ("ladder", "status", "--help"), ("export", "--help")])
def test_help_loads_no_heavy_library(args):
    out = _probe(*args)
    assert out["exit_code"] == 0 and "Usage: ilgate" in out["output"], out["output"]
    assert out["heavy"] == [], f"ilgate {' '.join(args)} loaded {out['heavy']}"


@pytest.fixture
def signed_decision(tmp_path):
    ws = make_workspace(tmp_path / "ws")
    key_path = tmp_path / "keys" / "ci.pem"
    write_trusted_keys(tmp_path / "trusted.json", [generate_key(key_path)])
    reg = registry()
    out = run_gates(make_inputs(ws, ladder_text(), reg), registry=reg, signing_key=load_signing_key(key_path))
    assert out.decision == "promote" and out.signed_by
    return ws, out.decision_path, tmp_path / "trusted.json"


def test_gate_check_of_a_signed_decision_loads_no_heavy_library(signed_decision):
    ws, decision, trusted = signed_decision
    out = _probe("gate", "check", str(decision), "--trusted-keys", str(trusted), cwd=ws.root)
    assert out["exit_code"] == 0 and "intact" in out["output"] and "signed by" in out["output"], out["output"]
    assert out["heavy"] == [], f"gate check loaded {out['heavy']}"


def _entries(table, path=()):
    for name, entry in table.items():
        if isinstance(entry, Group):
            yield path + (name,), entry
            yield from _entries(entry.commands, path + (name,))
        else:
            yield path + (name,), entry


@pytest.mark.parametrize(
    "path,entry",
    [pytest.param(p, e, id=" ".join(p)) for p, e in _entries(COMMANDS)])
def test_the_table_lists_each_command_with_its_own_help(path, entry):
    # --help lists the table's help lines, so they must be what the command itself says.
    if isinstance(entry, Group):
        assert entry.help and entry.commands
        return
    command = _load(entry.module, path[-1])
    assert command.help == entry.help


def test_an_unknown_command_is_a_usage_error_with_a_suggestion(cli):
    res = cli("gat")
    assert res.exit_code == 2 and "No such command 'gat'. Did you mean 'gate'?" in res.output
    res = cli("gate", "chek")
    assert res.exit_code == 2 and "No such command 'chek'. Did you mean 'check'?" in res.output
    assert "Usage: ilgate gate [OPTIONS] COMMAND [ARGS]..." in res.output
    res = cli("frobnicate")
    assert res.exit_code == 2 and "No such command 'frobnicate'." in res.output
    assert "Did you mean" not in res.output


def test_groups_list_their_commands_in_table_order():
    group = typer.main.get_command(app)
    assert group.list_commands(None) == list(COMMANDS)


def test_gate_plan_loads_scipy_only():
    # `gate plan` is statistics alone: the exact bound's power sum needs scipy.stats, nothing else heavy.
    out = _probe("gate", "plan", "--target", "0.5", "--expect", "0.75")
    assert out["exit_code"] == 0 and "35 episodes" in out["output"], out["output"]
    assert out["heavy"] == ["scipy"], f"gate plan loaded {out['heavy']}"
