"""ilgate's exceptions. The library raises these; only the CLI turns them into exit codes.

Exit codes (README): 0 ok, 1 error (for `gate check`: altered, unreadable or unauthenticated where
signatures are required), 2 usage, 3 a gate failed, or a decision is intact but refused (reject).
"""


class IlgateError(Exception):
    """Base class: something is wrong with the input or the workspace (exit 1)."""

    exit_code = 1


class UsageError(IlgateError):
    """The command line itself is wrong: bad option combination or value (exit 2)."""

    exit_code = 2


class WorkspaceError(IlgateError):
    """No workspace here, or the workspace/store is missing a part."""


class DatasetError(IlgateError):
    """A dataset on disk is not a valid LeRobotDataset, or fails a validity rule."""


class SplitError(IlgateError):
    """A split leaks a group value across splits, or leaves a required split empty."""


class IntegrityError(IlgateError):
    """A hashed artifact no longer matches its manifest (tampered, missing or extra files)."""


class NotFoundError(IlgateError):
    """A release, processor, checkpoint or report id that the workspace does not hold."""


class ConfigError(IlgateError):
    """A config or gate file is malformed or names unknown fields."""


class GateFailed(IlgateError):
    """A gate failed, or a decision is intact but refused: reject, a first approval under
    ``--require-baseline``, another gate file than ``--policy`` (exit 3)."""

    exit_code = 3


class IlgateWarning(UserWarning):
    """Something the user must hear about that does not stop the command (e.g. a torn ledger
    line set aside). The CLI prints each as one line ``Warning: …`` on stderr."""
