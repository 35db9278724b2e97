"""The gates' check of a gate file (:mod:`ilgate.gate_file` parses it, knowing no gate).

Each ``[[gate]]`` table is checked against the registered gate it names: every threshold's metric
against what the gate reports (a typo is refused when the file is loaded, not after a long run),
a change bound against the metrics it pairs, the gate's own keys against its Options model, and
a missing owner becomes the gate's own. The result is the same :class:`GateFile`, with each
gate's options its Options model.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pydantic import ValidationError

from ilgate.errors import ConfigError
from ilgate.gate_file import GateConfig, GateFile, UncheckedOptions, parse_gate_file, validation_message
from ilgate.gates import GATES
from ilgate.gates.base import Gate
from ilgate.gates.timing import action_space
from ilgate.release.manifest import ReleaseManifest
from ilgate.release.robot import RobotCard
from ilgate.sim import registry as simulators

__all__ = ["GateFile", "check_for_release", "check_gate_file", "load_gate_file", "parse_gate_text"]


def check_gate(cfg: GateConfig, gate: Gate, where: str) -> GateConfig:
    """One gate's table checked against ``gate``: its thresholds' metrics, its options, its owner."""
    for j, t in enumerate(cfg.thresholds):
        if not gate.knows_metric(t.metric):
            raise ConfigError(f"{where}: threshold[{j}] names metric {t.metric!r}, which gate "
                              f"{cfg.name} does not report (patterns: {', '.join(gate.metric_patterns)})")
        if t.kind == "change" and not gate.pairs_metric(t.metric):
            paired = [m.pattern for m in gate.metrics if m.paired]
            raise ConfigError(f"{where}: threshold[{j}] is a change bound on {t.metric!r}, for which gate "
                              f"{cfg.name} reports no paired per-episode or per-frame values, so no "
                              f"paired test can judge it (paired: {', '.join(paired) or 'none'}); "
                              "bound its value instead")
    written = (
        cfg.options.as_written() if isinstance(cfg.options, UncheckedOptions) else cfg.options.model_dump()
    )
    try:
        options = gate.Options.model_validate(written)
    except ValidationError as exc:
        raise ConfigError(f"{where}: {validation_message(exc)}") from exc
    return cfg.model_copy(update={"owner": cfg.owner or gate.owner, "options": options})


def check_gate_file(gate_file: GateFile, source: str = "<gate file>",
                    registry: Mapping[str, Gate] | None = None) -> GateFile:
    """``gate_file`` with every gate checked against ``registry`` (ConfigError naming ``source``)."""
    registry = GATES if registry is None else registry
    gates = []
    for i, cfg in enumerate(gate_file.gates):
        where = f"{source}: gate[{i}]" + (f" ({cfg.name})" if cfg.name else "")
        if cfg.name not in registry:
            raise ConfigError(f"{where}: unknown gate {cfg.name!r}; known: {', '.join(registry)}")
        gates.append(check_gate(cfg, registry[cfg.name], where))
    return gate_file.model_copy(update={"gates": tuple(gates)})


def check_for_release(gate_file: GateFile, release: ReleaseManifest, only: set[str] | None = None,
                      registry: Mapping[str, Gate] | None = None) -> None:
    """Refuse, before anything runs, a gate file that asks of ``release`` what it cannot have: a gate
    that needs a simulator when the release's task has none, or a bound on a metric the gate cannot
    report for this robot (``Gate.cannot_report``: a ``*.dim.<name>`` of a dimension its robot card
    does not have, metres of an OSC end-effector drift for a joint-space robot), unless optional.
    ``only``: the gates that will run (None: all)."""
    registry = GATES if registry is None else registry
    card = release.task_card
    has_sim = simulators.has_simulator(card)
    space: RobotCard | None = None
    chosen = [(i, cfg, registry[cfg.name]) for i, cfg in enumerate(gate_file.gates)
              if only is None or cfg.name in only]
    for i, cfg, gate in chosen:  # the simulator first: without one, no bound of that gate matters
        if not has_sim and gate.needs_simulator(cfg.options):
            raise ConfigError(f"gate[{i}] ({cfg.name}) needs a simulator, and release {release.release_id}'s "
                              f"task {card.task!r} has none here; gate a robot without a simulator with the "
                              "no-simulator gate file (`ilgate init --no-sim`)")
    for i, cfg, gate in chosen:
        where = f"gate[{i}] ({cfg.name})"
        for j, t in enumerate(cfg.thresholds):
            if t.optional:
                continue
            if space is None:
                space = action_space(release)
            why = gate.cannot_report(t.metric, space)
            if why is not None:
                raise ConfigError(f"{where}: threshold[{j}] on {t.metric!r} cannot be judged on release "
                                  f"{release.release_id}: {why}; drop the bound or mark it optional = true")


def parse_gate_text(text: str | bytes, source: str = "<gate file>",
                    registry: Mapping[str, Gate] | None = None) -> GateFile:
    """Parse and check: the gate file the runner runs."""
    registry = GATES if registry is None else registry
    return check_gate_file(parse_gate_file(text, source, known=tuple(registry)), source, registry)


def load_gate_file(path: Path, registry: Mapping[str, Gate] | None = None) -> GateFile:
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"gate file {path} does not exist (`ilgate init` writes the default)") from None
    except OSError as exc:  # a folder, unreadable, a name too long
        raise ConfigError(f"gate file {path}: {exc.strerror or exc}") from None
    return parse_gate_text(text, source=str(path), registry=registry)
