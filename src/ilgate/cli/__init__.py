"""The `ilgate` command line. Each command is a few lines over a library function.

Library code raises :class:`ilgate.errors.IlgateError`; this module alone turns it into a
one-line ``Error: …`` on stderr and the exit code documented in the README.

The commands are listed in one table, ``COMMANDS`` (name -> the module that registers it and
the help line `--help` shows), and a command's module is imported only when that command runs:
`ilgate --help`, `keys generate` or `gate check` do not load torch, the simulator and the gates
for the commands they do not run. tests/test_layers.py reads the table as cli -> module imports.
"""

from __future__ import annotations

import importlib
import logging
import warnings
from dataclasses import dataclass

import typer
from typer.core import TyperCommand, TyperGroup

from ilgate.errors import IlgateError, IlgateWarning


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _os_error(exc: OSError) -> str:
    """``<path>: <reason>`` (both paths for a rename or link), or the error's own text."""
    reason = exc.strerror or str(exc)
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    if not names:
        return reason
    return f"{' -> '.join(_short(n) for n in names)}: {reason}"


def _short(path: str, keep: int = 120) -> str:
    """A path cut in the middle when longer than ``keep`` (a 300-character name stays readable)."""
    return path if len(path) <= keep else f"{path[:keep // 2]}…{path[-keep // 2:]}"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    if issubclass(category, IlgateWarning):
        typer.echo(f"Warning: {_one_line(message)}", err=True)
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


_python_showwarning = warnings.showwarning


LEROBOT_IMPORT_LOGGER = "lerobot.utils.import_utils"

# Help and usage errors in click's plain format, not Typer's rich panels: rendering a rich help
# screen imports typer.rich_utils (rich.markdown, markdown_it, pygments), ~0.35 s of CPU on every
# `--help` and usage error, more than twice what `import typer, rich` costs
# (benchmarks/bench_startup.py); and a usage error is then one `Error: ...` line like every other.
MARKUP = None
# Help wraps at the terminal's width up to 120 columns (click's default caps it at 80).
CONTEXT = {"max_content_width": 120}


@dataclass(frozen=True)
class Command:
    module: str  # the ilgate.cli module whose register(app) adds this command
    help: str  # what the group's --help lists: the command's docstring (a test holds them equal)


@dataclass(frozen=True)
class Group:
    help: str
    commands: dict[str, Command]


# Listing order is --help's order.
COMMANDS: dict[str, Command | Group] = {
    "collect": Command(
        "ilgate.cli.collect",
        "Collect scripted expert episodes (operators, calibration epochs, scenes cycle).",
    ),
    "dagger": Command(
        "ilgate.cli.dagger",
        "Roll the policy out, let the scripted expert label (and take over), aggregate, retrain, gate.",
    ),
    "init": Command(
        "ilgate.cli.data",
        "Make a workspace in the current folder: manifests/, gates/, reports/ and the store.",
    ),
    "freeze-dataset": Command(
        "ilgate.cli.data", "Freeze a dataset into a content-hashed release; prints the release id."
    ),
    "verify": Command(
        "ilgate.cli.data",
        "Re-hash a release (or recompute a processor's golden batch); exit 1 on any difference.",
    ),
    "show": Command(
        "ilgate.cli.data",
        "A readable summary of a release: episodes per split and group, success, statistics.",
    ),
    "freeze-processor": Command(
        "ilgate.cli.data",
        "Freeze the processor (keys, normalisation, train-only stats, golden batch); prints its id.",
    ),
    "train": Command(
        "ilgate.cli.train", "Train a rung; resumes an interrupted identical run. Prints the checkpoint id."
    ),
    "adopt": Command(
        "ilgate.cli.adopt",
        "Adopt a lerobot-train checkpoint folder unmodified: copy and hash it, record where it came from,\n"
        "and report whose statistics it normalises with and which episodes it saw.",
    ),
    "steer": Command(
        "ilgate.cli.steer",
        "Wrap a checkpoint in deploy-time steering (seed 002): world model + value model pick each chunk.",
    ),
    "gate": Group(
        "Run the gate ladder on a checkpoint; check a decision.",
        {
            "run": Command(
                "ilgate.cli.gates",
                "Run the ladder's gates in order; write the report and decision "
                "(signed with a key);\nexit 3 on reject.",
            ),
            "check": Command(
                "ilgate.cli.gate_check",
                "Verify digests, files, the verdict (re-derived), the ledger, the attempt "
                "log and\nsignatures: 0 intact and promoted, 3 intact but refused, "
                "1 altered, unreadable or unauthenticated.",
            ),
            "plan": Command(
                "ilgate.cli.gate_plan",
                "Episodes from which a value bound (--target) or a change bound on success (--margin) "
                "is shown.",
            ),
            "efficacy": Command(
                "ilgate.cli.gates",
                "Run the whole gate file (as --keep-going) on the checkpoint and on "
                "perturbations of it applied at\ninference; print and write "
                "(reports/<efficacy_id>/) which gate rejected each, on which "
                "threshold.",
            ),
        },
    ),
    "ladder": Group(
        "The promotion ladder: run it, and see what is approved.",
        {
            "status": Command(
                "ilgate.cli.ladder_status",
                "Approved checkpoint per rung (stage), the rollback chain and the head digest; the "
                "attempts each\ncheckpoint used; verifies both chains.",
            ),
            "run": Command(
                "ilgate.cli.ladder",
                "Train every rung under N seeds, gate each, promote a rung only for an "
                "independent gain;\nexit 3 if none.",
            ),
        },
    ),
    "study": Group(
        "Studies over a release (seed 000's window study).",
        {
            "window": Command(
                "ilgate.cli.study",
                "Test action MSE per window and model (seed 000 Table 2), raw and per "
                "dimension, and\nclosed-loop success.",
            ),
        },
    ),
    "export": Group(
        "Write what ilgate holds in the formats other tools read.",
        {
            "train-split": Command(
                "ilgate.cli.export",
                "Write a release's train episodes as a LeRobotDataset v3 (lerobot-train's input: the test "
                "split never\nseen, train-only meta/stats.json), with its lineage.",
            ),
            "mlflow": Command(
                "ilgate.cli.export_runs",
                "Log a verified gate run or ladder run as MLflow runs (params, metrics, tags, report\n"
                "files); a second export of the same run writes nothing.",
            ),
            "wandb": Command(
                "ilgate.cli.export_runs",
                "Write a verified gate run or ladder run as offline W&B runs (`wandb sync` uploads\n"
                "them); a second export of the same run writes nothing.",
            ),
        },
    ),
    "keys": Group(
        "Signing keys for decisions and ledger entries.",
        {
            "generate": Command(
                "ilgate.cli.keys",
                "Make an Ed25519 key pair: the private key to --out (mode 0600), the "
                "public record to stdout.",
            ),
        },
    ),
}


def _load(module: str, name: str) -> TyperCommand:
    """Import ``module`` and return the command it registers as ``name``."""
    commands = typer.Typer(rich_markup_mode=MARKUP, context_settings=CONTEXT)
    importlib.import_module(module).register(commands)
    command = typer.main.get_group(commands).get_command(None, name)  # type: ignore[arg-type]
    if command is None:
        raise RuntimeError(f"{module}.register() adds no command {name!r}: fix the table in ilgate.cli")
    return command


class _LazyGroup(TyperGroup):
    """Lists its commands from a table and imports a command's module only to run it (or to
    print that command's own --help).

    ``self.commands`` holds stand-ins carrying each command's name and help, so the listing, the
    "No such command ... Did you mean ...?" suggestion and get_command (completion) need no
    import; resolve_command, the one way to a command that runs, swaps in the real one.
    """

    table: dict[str, Command | Group] = COMMANDS

    def __init__(self, *args, table: dict[str, Command | Group] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        if table is not None:
            self.table = table
        for name, entry in self.table.items():
            # short_help: the listing shows the whole line (click would cut it at ~45 columns).
            self.add_command(TyperCommand(name=name, help=entry.help, short_help=entry.help), name)

    def resolve_command(self, ctx, args):  # noqa: D401 - click API
        name, stand_in, rest = super().resolve_command(ctx, args)  # unknown: usage error, suggestions
        if name is None:  # resilient parsing (completion) of an unknown name
            return name, stand_in, rest
        entry = self.table[name]
        if isinstance(entry, Group):
            command = _LazyGroup(name=name, help=entry.help, no_args_is_help=True, table=entry.commands,
                                 rich_markup_mode=MARKUP, context_settings=CONTEXT)
        else:
            command = _load(entry.module, name)
        return name, command, rest


class _IlgateGroup(_LazyGroup):
    def invoke(self, ctx):  # noqa: D401 - click API
        with warnings.catch_warnings():
            # The library warns (IlgateWarning) where something needs saying but must not stop
            # the command; each is one stderr line, every time it happens.
            warnings.simplefilter("always", IlgateWarning)
            warnings.showwarning = _show_warning
            # lerobot warns, with a long FFmpeg traceback, that torchcodec cannot load, whenever
            # a command touches a LeRobotDataset (collect, dagger, freeze of a foreign dataset).
            # ilgate writes no video features, so nothing decodes video: it is noise, and a
            # traceback in the middle of `make demo` reads like a failure.
            logging.getLogger(LEROBOT_IMPORT_LOGGER).setLevel(logging.ERROR)
            try:
                return super().invoke(ctx)
            except IlgateError as exc:
                typer.echo(f"Error: {_one_line(exc)}", err=True)  # always one line
                ctx.exit(exc.exit_code)
            except OSError as exc:
                # A backstop: where the library has no better message for a path it cannot read or
                # write (a name over 255 bytes, no permission, not a folder, a full or read-only
                # disk), the path and the system's reason, still one line and exit 1.
                typer.echo(f"Error: {_one_line(_os_error(exc))}", err=True)
                ctx.exit(1)


app = typer.Typer(
    cls=_IlgateGroup,
    name="ilgate",
    help="Freeze demonstrations, train the ladder, gate checkpoints, decide promotion.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=MARKUP,
    context_settings=CONTEXT,
)

# No commands registered here: _IlgateGroup lists them from COMMANDS. The callback only makes
# Typer build a group with no registered commands.
app.callback()(lambda: None)


def main() -> None:
    app()
