"""The gate file: parsed in order, unknown fields refused by name, typos in metrics caught early."""

from __future__ import annotations

import pytest

from ilgate.errors import ConfigError
from ilgate.gates import GATE_ORDER, GATES
from ilgate.gates.config import load_gate_file, parse_gate_text
from ilgate.workspace import default_gate_text

from .fakes import ladder_text, registry


def test_default_gate_file_parses_in_canonical_order():
    ladder = parse_gate_text(default_gate_text())
    assert ladder.name == "default"
    assert ladder.order == tuple(n for n in GATE_ORDER if n in ladder.order)
    assert set(ladder.order) == set(GATES)  # only gates that exist, and all of them
    for g in ladder.gates:
        assert g.owner == GATES[g.name].owner
        assert g.thresholds, f"default gate {g.name} judges nothing"
        assert isinstance(g.options, GATES[g.name].Options)


def test_order_is_the_file_order():
    text = ladder_text()
    reordered = text.replace('name = "offline"', 'name = "tmp"').replace(
        'name = "simulation"', 'name = "offline"').replace('name = "tmp"', 'name = "simulation"')
    reg = registry()
    assert parse_gate_text(text, registry=reg).order == ("offline", "sequence_replay", "simulation")
    assert parse_gate_text(reordered, registry=reg).order[0] == "simulation"


@pytest.mark.parametrize("edit, message", [
    (("[ladder]", "[ladder]\ncolour = 1"), "unknown field 'ladder.colour'"),
    (("[ladder]", "[extras]\n[ladder]"), "unknown field 'extras'"),
    (("value = 1.0", "value = 1.0\nepisodez = 3", 1), "unknown field 'episodez'"),
    (('metric = "score"\n  lower = 0.5', 'metric = "score"\n  lower = 0.5\n  uper = 1', 1),
     "threshold\\[0\\]: unknown field 'uper'"),
    (('name = "offline"', 'name = "offlien"', 1), "unknown gate 'offlien'"),
    (('metric = "score"', 'metric = "scroe"', 1), "names metric 'scroe'"),
    (('name = "sequence_replay"', 'name = "offline"', 1), "listed twice"),
    (("value = 1.0", 'value = "high"', 1), "value"),
    (("lower = 0.5", "lower = 0.5\n  direction = 'higher_is_better'", 1), "either a value bound"),
])
def test_bad_gate_files_name_the_problem(edit, message):
    old, new, *count = edit
    text = ladder_text().replace(old, new, *count)
    with pytest.raises(ConfigError, match=message):
        parse_gate_text(text, source="gates/ladder.toml", registry=registry())


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_gate_text("[[gate]\n", registry=registry())
    with pytest.raises(ConfigError, match="no \\[\\[gate\\]\\] tables"):
        parse_gate_text("[ladder]\nname='x'\n", registry=registry())
    with pytest.raises(ConfigError, match="does not exist"):
        load_gate_file(tmp_path / "nope.toml")
