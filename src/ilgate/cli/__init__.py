"""The `ilgate` command line. Each command is a few lines over a library function.

Library code raises :class:`ilgate.errors.IlgateError`; this module alone turns it into a
one-line ``Error: …`` on stderr and the exit code documented in the README.
"""

from __future__ import annotations

import typer
from typer.core import TyperGroup

from ilgate.errors import IlgateError


class _IlgateGroup(TyperGroup):
    def invoke(self, ctx):  # noqa: D401 - click API
        try:
            return super().invoke(ctx)
        except IlgateError as exc:
            message = " ".join(str(exc).split())  # always one line
            typer.echo(f"Error: {message}", err=True)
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
from ilgate.cli import data as _data  # noqa: E402
from ilgate.cli import train as _train  # noqa: E402
from ilgate.cli import gates as _gates  # noqa: E402
from ilgate.cli import ladder as _ladder  # noqa: E402

_collect.register(app)
_data.register(app)
_train.register(app)
_gates.register(app)
_ladder.register(app)


def main() -> None:
    app()
