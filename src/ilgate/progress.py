"""How the library reports progress: ``progress(description, total)`` -> a context manager
yielding ``advance(n=1)``.

The command line passes rich progress bars (ilgate.cli.common); tests and --json runs pass the
silent default. In the lowest layer so that the command line can name the default without
importing the gates that take it.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

Advance = Callable[[int], None]
ProgressFactory = Callable[[str, int], AbstractContextManager[Advance]]


def no_progress(description: str, total: int) -> AbstractContextManager[Advance]:
    return nullcontext(lambda n=1: None)
