"""The gate file (``gates/ladder.toml``): which gates run, in what order, judged how.

Parsed with :mod:`tomllib` into frozen models; a key the schema does not know is a
``ConfigError`` naming it (a typo must not silently disable a threshold). Layout::

    [ladder]
    name = "default"          # the ledger groups approved checkpoints by ladder and task
    allow_first_approval = true   # may a candidate with no baseline be promoted (default false)

    [[gate]]                  # one table per gate, in the order they run
    name = "offline"
    owner = "dataset/processors"   # optional: who a failure returns to (default: the gate's)
    frames = 200                   # gate-specific options (each gate's Options model)

      [[gate.threshold]]
      metric = "action_l1"
      upper = 0.5
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError

from ilgate.verdicts import Frozen, Threshold
from ilgate.decision import ladder_table
from ilgate.errors import ConfigError
from ilgate.gates import GATES
from ilgate.gates.base import Gate, GateConfig

_COMMON_KEYS = {"name", "owner", "threshold"}


class LadderConfig(Frozen):
    name: str = Field(description="the ledger groups approved checkpoints by ladder and task")
    allow_first_approval: bool = Field(False, description="[ladder] allow_first_approval: may a checkpoint "
                                                          "with no baseline be promoted (ilgate.decision)")
    gates: tuple[GateConfig, ...] = Field(description="in run order")

    @property
    def order(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gates)

    def gate(self, name: str) -> GateConfig:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)


def _validation_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown field {where!r}")
        else:
            parts.append(f"{where}: {err['msg']}" if where else err["msg"])
    return "; ".join(parts)


def parse_gate_text(text: str, source: str = "<gate file>",
                    registry: Mapping[str, Gate] | None = None) -> LadderConfig:
    registry = GATES if registry is None else registry
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    unknown = set(raw) - {"ladder", "gate"}
    if unknown:
        raise ConfigError(f"{source}: unknown field {sorted(unknown)[0]!r} (known: ladder, gate)")
    table = ladder_table(raw.get("ladder", {}), source)
    sections = raw.get("gate", [])
    if not isinstance(sections, list) or not sections:
        raise ConfigError(f"{source}: no [[gate]] tables; a ladder needs at least one gate")

    gates: list[GateConfig] = []
    for i, section in enumerate(sections):
        if not isinstance(section, dict):
            raise ConfigError(f"{source}: gate[{i}] must be a [[gate]] table, got {type(section).__name__}")
        gate_name = section.get("name")
        if not isinstance(gate_name, str):
            raise ConfigError(f"{source}: gate[{i}]: name must be a string (one of {', '.join(registry)}), "
                              f"got {gate_name!r}"[:400])
        where = f"{source}: gate[{i}]" + (f" ({gate_name})" if gate_name else "")
        if gate_name not in registry:
            raise ConfigError(f"{where}: unknown gate {gate_name!r}; known: {', '.join(registry)}")
        if gate_name in (g.name for g in gates):
            raise ConfigError(f"{where}: gate {gate_name!r} listed twice")
        gate = registry[gate_name]
        owner = section.get("owner", gate.owner)
        if not isinstance(owner, str) or not owner:
            raise ConfigError(f"{where}: owner must be a non-empty string, got {owner!r}")
        thresholds = []
        specs = section.get("threshold", [])
        if not isinstance(specs, list):
            raise ConfigError(f"{where}: threshold must be a list of [[gate.threshold]] tables, "
                              f"got {type(specs).__name__}")
        for j, spec in enumerate(specs):
            try:
                t = Threshold.model_validate(spec)
            except ValidationError as exc:
                raise ConfigError(f"{where}: threshold[{j}]: {_validation_message(exc)}") from exc
            if not gate.knows_metric(t.metric):
                raise ConfigError(f"{where}: threshold[{j}] names metric {t.metric!r}, which gate "
                                  f"{gate_name} does not report (patterns: "
                                  f"{', '.join(gate.metric_patterns)})")
            if t.kind == "change" and not gate.pairs_metric(t.metric):
                paired = [m.pattern for m in gate.metrics if m.paired]
                raise ConfigError(f"{where}: threshold[{j}] is a change bound on {t.metric!r}, for which gate "
                                  f"{gate_name} reports no paired per-episode or per-frame values, so no "
                                  f"paired test can judge it (paired: {', '.join(paired) or 'none'}); "
                                  "bound its value instead")
            thresholds.append(t)
        options_raw: dict[str, Any] = {k: v for k, v in section.items() if k not in _COMMON_KEYS}
        try:
            options = gate.Options.model_validate(options_raw)
        except ValidationError as exc:
            raise ConfigError(f"{where}: {_validation_message(exc)}") from exc
        gates.append(GateConfig(name=gate_name, owner=owner, thresholds=tuple(thresholds), options=options))
    return LadderConfig(name=table.name, allow_first_approval=table.allow_first_approval, gates=tuple(gates))


def load_gate_file(path: Path, registry: Mapping[str, Gate] | None = None) -> LadderConfig:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"gate file {path} does not exist (`ilgate init` writes the default)")
    return parse_gate_text(path.read_text(encoding="utf-8"), source=str(path), registry=registry)
