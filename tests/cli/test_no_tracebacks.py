"""The gate-file shapes that were tracebacks (issue 11): each is now one `Error:` line, exit 1.

The gate file is read before the checkpoint, so no checkpoint is needed to reach these.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from .test_errors import GATE_NAMES, assert_error


@pytest.mark.parametrize(
    "text, message",
    [
        ("gate = [1]\n", "bad.toml: gate[0] must be a [[gate]] table, got int"),
        (
            '[[gate]]\nname = "offline"\nthreshold = 5\n',
            "bad.toml: gate[0] (offline): threshold must be a list of [[gate.threshold]] tables, got int",
        ),
        (
            '[[gate]]\nname = ["offline"]\n',
            f"bad.toml: gate[0]: name must be a string (one of {GATE_NAMES}), got ['offline']",
        ),
        (
            '[[gate]]\nowner = "x"\n',
            f"bad.toml: gate[0]: name must be a string (one of {GATE_NAMES}), got None",
        ),
    ],
)
def test_gate_file_shapes(cli, ws, text, message):
    Path("bad.toml").write_text(text)
    assert_error(cli("gate", "run", "--checkpoint", "ckpt-ffff", "--gates", "bad.toml"), 1, message)
