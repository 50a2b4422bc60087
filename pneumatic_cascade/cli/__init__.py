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

from .errors import UserError, user_errors

__all__ = ["UserError", "build_parser", "main"]

#: Modules that contribute subcommands, in help order.
COMMAND_MODULES = (
    "pneumatic_cascade.cli.sim",  # simulate, sweep
    "pneumatic_cascade.cli.up",  # up
    "pneumatic_cascade.cli.demo",  # demo
    "pneumatic_cascade.cli.bag",  # analyze, replay, play, bag
    "pneumatic_cascade.cli.emulate",  # emulate
    "pneumatic_cascade.cli.calibrate",  # calibrate
    "pneumatic_cascade.cli.experiment",  # experiment
    "pneumatic_cascade.cli.identify",  # identify
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pneumatic-cascade",
        description="Servo-pneumatic axis with the variable-structure cascade controller.",
    )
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
    except user_errors() as exc:
        msg = (
            str(exc)
            if not isinstance(exc, OSError) or not exc.filename
            else f"{exc.strerror}: {exc.filename}"
        )
        print(f"pneumatic-cascade: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pneumatic-cascade: interrupted", file=sys.stderr)
        return 130
