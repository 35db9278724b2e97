"""What the no-simulator tests share: the CLI run in-process, and the no-simulator gate file at test sizes."""

from __future__ import annotations

import re

from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.workspace import default_gate_text

cli = CliRunner()


def invoke(*args: str) -> tuple[int, str, str]:
    res = cli.invoke(app, list(args))
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    return res.exit_code, res.stdout, res.stderr


def tiny_no_sim_file() -> str:
    """The no-simulator default at test sizes (fewer frames, a smaller fault grid)."""
    text = default_gate_text(no_sim=True)
    text = re.sub(r"^frames = \d+", "frames = 24", text, flags=re.M)
    text = re.sub(r"^latency_steps = \[[^\]]*\]", "latency_steps = [0, 2]", text, flags=re.M)
    return text.replace("measure_latency = true", "measure_latency = false")
