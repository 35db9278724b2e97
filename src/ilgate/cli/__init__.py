"""The `ilgate` command line. Each command is a few lines over a library function.

Library code raises :class:`ilgate.errors.IlgateError`; this module alone turns it into a
one-line ``Error: …`` on stderr and the exit code documented in the README.
"""

from __future__ import annotations

import logging
import warnings

import typer
from typer.core import TyperGroup

from ilgate.errors import IlgateError, IlgateWarning


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    if issubclass(category, IlgateWarning):
        typer.echo(f"Warning: {_one_line(message)}", err=True)
    else:
        _python_showwarning(message, category, filename, lineno, file, line)


_python_showwarning = warnings.showwarning


LEROBOT_IMPORT_LOGGER = "lerobot.utils.import_utils"


class _IlgateGroup(TyperGroup):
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


app = typer.Typer(
    cls=_IlgateGroup,
    name="ilgate",
    help="Freeze demonstrations, train the ladder, gate checkpoints, decide promotion.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Registered in one place so the command set is visible at a glance.
from ilgate.cli import collect as _collect  # noqa: E402
from ilgate.cli import dagger as _dagger  # noqa: E402
from ilgate.cli import data as _data  # noqa: E402
from ilgate.cli import train as _train  # noqa: E402
from ilgate.cli import gates as _gates  # noqa: E402
from ilgate.cli import keys as _keys  # noqa: E402
from ilgate.cli import ladder as _ladder  # noqa: E402

_collect.register(app)
_dagger.register(app)
_data.register(app)
_train.register(app)
_gates.register(app)
_ladder.register(app)
_keys.register(app)


def main() -> None:
    app()
