"""The gate file (``gates/ladder.toml``): which gates run, in what order, judged how.

One model, :class:`GateFile`, parsed here and only here: the gate runner, the decision and
``gate check`` all read a gate file through :func:`parse_gate_file`. Parsed with :mod:`tomllib`
into frozen models; a key the schema does not know is a ``ConfigError`` naming it (a typo must
not silently disable a threshold). Layout::

    [ladder]
    name = "default"          # the ledger groups approved checkpoints by ladder and task
    allow_first_approval = true   # may a candidate with no baseline be promoted (default false)
    allow_overrides = ["episodes"]  # run options `gate check --policy` lets vary (default none)
    attempts = 1              # gate runs one checkpoint may have (default 1; counted in the attempt log)
    strict = false            # true: a bound the episodes cannot show is an error, not a warning

    [[gate]]                  # one table per gate, in the order they run
    name = "offline"
    owner = "dataset/processors"   # optional: who a failure returns to (default: the gate's)
    frames = 200                   # gate-specific options (each gate's Options model)

      [[gate.threshold]]
      metric = "action_l1"
      upper = 0.5

    [instruction]             # only for a conditioned rung (intent), which cannot be gated without one
    label = "direct"          # a label it learned; or reference_episode = 12 (an episode of its
                              # release; reference_release = "rel-…" says which); or initial_state = true

This module knows no gate (it sits below them, so ``gate check`` reads a gate file without
importing a gate, and so without torch). A gate's own keys are kept as written
(:class:`UncheckedOptions`) until the gates check the file (``ilgate.gates.config``): each
gate's keys against its Options model, each threshold's metric against what the gate reports,
and a missing owner becomes the gate's own.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from pydantic import ConfigDict, Field, SerializeAsAny, ValidationError, model_validator

from ilgate.errors import ConfigError
from ilgate.fsio import loads_toml
from ilgate.verdicts import Frozen, Grown, Threshold

COMMON_KEYS = ("name", "owner", "threshold")  # every gate's; the rest of a [[gate]] table is its options


# The most attempts a gate file may allow one checkpoint: the evidence is judged at alpha / attempts,
# so a file allowing unlimited attempts with a fixed design is no gate.
MAX_ATTEMPTS = 20

# Every seed a gate file gives: numpy's and torch's seeding all take a 32-bit unsigned value.
SEED_LIMIT = 2**32


class GateOptions(Frozen):
    """A gate's own settings from the gate file; each gate subclasses this (unknown keys refused,
    and every float finite: TOML has nan and inf, and 1e400 reads as inf)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class UncheckedOptions(GateOptions):
    """A gate's own keys as the file writes them, before the gate's Options model has checked them."""

    model_config = ConfigDict(frozen=True, extra="allow", allow_inf_nan=False)

    def as_written(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


OptionsT = TypeVar("OptionsT", bound="GateOptions")

# Option changes keyed by the Options model they change: {SimulationOptions: {"seed": 7}}.
OptionUpdates = Mapping[type[GateOptions], Mapping[str, Any]]


class GateConfig(Frozen):
    """One ``[[gate]]`` table of the gate file."""

    name: str
    owner: str | None = Field(None, description="who a failure returns to; None: the file names none, "
                                                 "the gate's own (filled in when the gates check the file)")
    thresholds: tuple[Threshold, ...] = ()
    options: SerializeAsAny[GateOptions] = Field(
        default_factory=GateOptions, description="the gate's Options model (UncheckedOptions until checked)")

    def options_as(self, kind: type[OptionsT]) -> OptionsT:
        """The options as the Options model ``kind`` (ConfigError when they are another model, e.g.
        a gate file the gates never checked)."""
        if not isinstance(self.options, kind):
            raise ConfigError(f"gate {self.name!r} has {type(self.options).__name__} options, "
                              f"not the {kind.__name__} asked for")
        return self.options


class InstructionSpec(Frozen):
    """``[instruction]``: what a conditioned rung is asked to do in every gate (exactly one way)."""

    label: str | None = Field(None, min_length=1,
                              description="a label the rung learned (e.g. an operator style)")
    reference_episode: int | None = Field(
        None, ge=0, description="a reference demonstration: this episode of the checkpoint's release")
    reference_release: str | None = Field(
        None, min_length=1,
        description="the release reference_episode is from (it must be the checkpoint's); None: that one")
    initial_state: bool = Field(
        False, description="no instruction: the intention is inferred from each episode's initial state "
                           "(the seed's least informative view)")

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in ("label", "reference_episode") if getattr(self, k) is not None]
        given += ["initial_state"] if self.initial_state else []
        if len(given) != 1:
            raise ValueError("give exactly one of label, reference_episode or initial_state = true, got "
                             f"{', '.join(given) or 'none'}")
        if self.reference_release is not None and self.reference_episode is None:
            raise ValueError("reference_release needs reference_episode")
        return self

    def describe(self) -> str:
        if self.label is not None:
            return f"label {self.label!r}"
        if self.reference_episode is not None:
            return f"reference demonstration: episode {self.reference_episode}" + (
                f" of {self.reference_release}" if self.reference_release else " of the checkpoint's release"
            )
        return "none: inferred from each episode's initial state"


class GateFile(Grown):
    """A gate file: its ``[ladder]`` table and its gates in run order."""

    # Reports of gate files from before the table keep their digests.
    UNWRITTEN_AT_DEFAULT = ("instruction",)

    name: str = Field("default", description="[ladder] name: the ledger groups approved checkpoints by "
                                             "ladder and task")
    allow_first_approval: bool = Field(
        False,
        description="[ladder] allow_first_approval: may a checkpoint "
        "with no baseline be promoted on its value bounds alone?",
    )
    allow_overrides: tuple[str, ...] = Field(
        (), description="[ladder] allow_overrides: the run options (of OVERRIDABLE) a run may change "
                        "and still be a decision under this file for `gate check --policy`")
    attempts: int = Field(
        1, ge=1, le=MAX_ATTEMPTS,
        description="[ladder] attempts: how many recorded gate runs one checkpoint may have, over any "
                    "gate file (ilgate.attempts); a run past them is rejected, however its gates did")
    strict: bool = Field(
        False, description="[ladder] strict: a bound the episodes run cannot reasonably show (`gate plan`) "
                           "is an error before any rollout, not a warning")
    gates: tuple[GateConfig, ...] = Field(description="in run order")
    instruction: InstructionSpec | None = Field(
        None, description="[instruction]: what a conditioned rung is asked to do (None: none given)")

    @property
    def order(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.gates)

    def gate(self, name: str) -> GateConfig:
        for g in self.gates:
            if g.name == name:
                return g
        raise KeyError(name)

    def with_options(self, updates: OptionUpdates) -> GateFile:
        """This gate file with the options of each gate whose Options model is a key of ``updates``
        changed, validated like the file's own (ConfigError: a field the model does not have, or a
        value it refuses)."""
        for model, update in updates.items():
            unknown = [k for k in update if k not in model.model_fields]
            if unknown:
                raise ConfigError(f"{model.__name__} has no option {unknown[0]!r} "
                                  f"(it has: {', '.join(model.model_fields) or 'none'})")
        gates = []
        for cfg in self.gates:
            model = type(cfg.options)
            if updates.get(model):
                try:
                    options = model.model_validate({**cfg.options.model_dump(), **updates[model]})
                except ValidationError as exc:
                    raise ConfigError(f"gate {cfg.name}: {validation_message(exc)}") from exc
                cfg = cfg.model_copy(update={"options": options})
            gates.append(cfg)
        return self.model_copy(update={"gates": tuple(gates)})


# The [ladder] table's keys, as the file spells them, and their defaults.
LADDER_KEYS = ("name", "allow_first_approval", "allow_overrides", "attempts", "strict")
# Run options that change the evidence (`gate run --episodes`): a gate file may let them vary.
OVERRIDABLE = ("episodes", "sequential")


def validation_message(exc: ValidationError) -> str:
    """A pydantic error as one line that names the offending key."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown field {where!r}")
        else:
            parts.append(f"{where}: {err['msg']}" if where else err["msg"])
    return "; ".join(parts)


def _ladder_table(raw: Any, source: str) -> dict[str, Any]:
    """The ``[ladder]`` table's name, allow_first_approval, allow_overrides and attempts, as
    GateFile's fields; a key it does not know, or a value it refuses, is a ConfigError."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: [ladder] must be a table, got {type(raw).__name__}")
    for key in raw:
        if key not in LADDER_KEYS:
            raise ConfigError(f"{source}: unknown field 'ladder.{key}' (known: {', '.join(LADDER_KEYS)})")
    name = raw.get("name", "default")
    if not isinstance(name, str) or not name or "/" in name:
        raise ConfigError(f"{source}: ladder.name must be a non-empty string without '/', got {name!r}")
    allow = raw.get("allow_first_approval", False)
    if not isinstance(allow, bool):
        raise ConfigError(f"{source}: ladder.allow_first_approval must be true or false, got {allow!r}")
    overrides = raw.get("allow_overrides", [])
    if not isinstance(overrides, list) or any(o not in OVERRIDABLE for o in overrides):
        raise ConfigError(f"{source}: ladder.allow_overrides must be a list of run options from "
                          f"{', '.join(OVERRIDABLE)}, got {overrides!r}"[:400])
    attempts = raw.get("attempts", 1)
    if isinstance(attempts, bool) or not isinstance(attempts, int) or not 1 <= attempts <= MAX_ATTEMPTS:
        raise ConfigError(f"{source}: ladder.attempts must be an integer from 1 to {MAX_ATTEMPTS} (the "
                          f"recorded gate runs one checkpoint may have), got {attempts!r}"[:400])
    strict = raw.get("strict", False)
    if not isinstance(strict, bool):
        raise ConfigError(f"{source}: ladder.strict must be true or false, got {strict!r}"[:400])
    return {"name": name, "allow_first_approval": allow, "allow_overrides": tuple(sorted(set(overrides))),
            "attempts": attempts, "strict": strict}


def parse_gate_file(text: str | bytes, source: str = "<gate file>", known: Sequence[str] = ()) -> GateFile:
    """The gate file in ``text`` (ConfigError naming ``source`` when it is not one; bytes must be
    UTF-8). Everything is checked here, before any gate runs: a non-finite number is refused by
    the model that holds it (Threshold, the gate's Options), so the message names gate and key.

    known: the names a gate may have (the gates' registry passes its names down as data); empty:
    any name, as ``gate check`` reads the snapshot of a file the runner accepted.
    """
    try:
        raw = loads_toml(text, finite=False)
    except ValueError as exc:  # tomllib.TOMLDecodeError
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    unknown = set(raw) - {"ladder", "gate", "instruction"}
    if unknown:
        raise ConfigError(f"{source}: unknown field {sorted(unknown)[0]!r} (known: ladder, gate, "
                          "instruction)")
    instruction = None
    if "instruction" in raw:
        if not isinstance(raw["instruction"], dict):
            raise ConfigError(f"{source}: [instruction] must be a table, "
                              f"got {type(raw['instruction']).__name__}")
        try:
            instruction = InstructionSpec.model_validate(raw["instruction"])
        except ValidationError as exc:
            raise ConfigError(f"{source}: instruction: {validation_message(exc)}"[:400]) from exc
    ladder = _ladder_table(raw.get("ladder", {}), source)
    sections = raw.get("gate", [])
    if not isinstance(sections, list) or not sections:
        raise ConfigError(f"{source}: no [[gate]] tables; a ladder needs at least one gate")

    gates: list[GateConfig] = []
    for i, section in enumerate(sections):
        if not isinstance(section, dict):
            raise ConfigError(f"{source}: gate[{i}] must be a [[gate]] table, got {type(section).__name__}")
        gate_name = section.get("name")
        if not isinstance(gate_name, str):
            choices = f" (one of {', '.join(known)})" if known else ""
            raise ConfigError(f"{source}: gate[{i}]: name must be a string{choices}, got {gate_name!r}"[:400])
        where = f"{source}: gate[{i}]" + (f" ({gate_name})" if gate_name else "")
        if known and gate_name not in known:
            raise ConfigError(f"{where}: unknown gate {gate_name!r}; known: {', '.join(known)}")
        if gate_name in (g.name for g in gates):
            raise ConfigError(f"{where}: gate {gate_name!r} listed twice")
        owner = section.get("owner")
        if owner is not None and (not isinstance(owner, str) or not owner):
            raise ConfigError(f"{where}: owner must be a non-empty string, got {owner!r}")
        specs = section.get("threshold", [])
        if not isinstance(specs, list):
            raise ConfigError(f"{where}: threshold must be a list of [[gate.threshold]] tables, "
                              f"got {type(specs).__name__}")
        thresholds = []
        for j, spec in enumerate(specs):
            try:
                thresholds.append(Threshold.model_validate(spec))
            except ValidationError as exc:
                raise ConfigError(f"{where}: threshold[{j}]: {validation_message(exc)}") from exc
        options = UncheckedOptions.model_validate({k: v for k, v in section.items() if k not in COMMON_KEYS})
        gates.append(GateConfig(name=gate_name, owner=owner, thresholds=tuple(thresholds), options=options))
    return GateFile(**ladder, gates=tuple(gates), instruction=instruction)
