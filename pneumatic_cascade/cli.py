"""``pneumatic-cascade``: the command-line tool (console script).

Subcommands are registered by the modules that own them (each has ``register(subparsers)`` adding
its parser with ``set_defaults(func=...)``); ``func(args)`` returns the exit code. A user mistake
(bad config, bad option, infeasible trajectory, unreadable bag) is a :class:`UserError` or a
``ValueError`` subclass of ours and prints one line ``pneumatic-cascade: error: ...`` with exit code
2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import List, Optional

#: Modules that contribute subcommands, in help order.
COMMAND_MODULES = (
    "pneumatic_cascade.commands_sim",   # simulate, sweep
    "pneumatic_cascade.runner",         # up
    "pneumatic_cascade.commands_demo",  # demo
    "pneumatic_cascade.commands_bag",   # analyze, replay, play, bag
)


class UserError(Exception):
    """An error caused by the user's input; printed without a traceback."""


def _user_errors():
    from .config import ConfigError
    from .trajectory import TrajectoryError

    errs = [UserError, ConfigError, TrajectoryError, FileNotFoundError, PermissionError]
    try:
        from .bag import BagError  # noqa: F401

        errs.append(BagError)
    except Exception:  # noqa: BLE001 - bag support is optional for the offline commands
        pass
    return tuple(errs)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pneumatic-cascade",
        description="Servo-pneumatic axis with the variable-structure cascade controller.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # subcommand not built yet
            raise
        mod.register(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except _user_errors() as exc:
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else f"{exc.strerror}: {exc.filename}"
        print(f"pneumatic-cascade: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pneumatic-cascade: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: subcommand modules raise
    # pneumatic_cascade.cli.UserError, which is a different class from __main__.UserError.
    from pneumatic_cascade.cli import main as _main

    sys.exit(_main())
