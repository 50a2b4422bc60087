"""The user's mistakes: printed as one line with exit code 2, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback."""


def user_errors() -> tuple:
    """The exception classes that are user mistakes."""
    from ..core.config import ConfigError
    from ..core.trajectory import TrajectoryError

    errs = [UserError, ConfigError, TrajectoryError, FileNotFoundError, PermissionError]
    try:
        from ..bag import BagError

        errs.append(BagError)
    except Exception:  # noqa: BLE001 - bag support is optional for the offline commands
        pass
    return tuple(errs)
