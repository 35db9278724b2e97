"""The default gate file lives in the package (src/ilgate/data/ladder.toml); `ilgate init` copies
it into a new workspace, and the repository's own gates/ladder.toml is a byte-identical copy.

When the default changes, edit the packaged file and copy it: ``cp src/ilgate/data/ladder.toml gates/``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ilgate.gates import GATE_ORDER
from ilgate.gates.config import parse_gate_text
from ilgate.workspace import init_workspace

ROOT = Path(__file__).resolve().parents[2]
PACKAGED = resources.files("ilgate").joinpath("data/ladder.toml")


def test_the_repository_gate_file_is_the_packaged_one():
    assert (ROOT / "gates" / "ladder.toml").read_bytes() == PACKAGED.read_bytes(), (
        "gates/ladder.toml differs from src/ilgate/data/ladder.toml: edit the packaged one and regenerate "
        "the repository's copy with `cp src/ilgate/data/ladder.toml gates/ladder.toml`")


def test_init_copies_the_packaged_gate_file(tmp_path):
    ws = init_workspace(tmp_path / "ws")
    assert ws.gate_file.read_bytes() == PACKAGED.read_bytes()


def test_the_packaged_gate_file_has_a_block_per_gate_in_registry_order():
    assert parse_gate_text(PACKAGED.read_text(encoding="utf-8")).order == GATE_ORDER
