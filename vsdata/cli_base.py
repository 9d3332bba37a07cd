"""What the three command lines (``vsdata``, ``vszoo``, ``vsplant``) share: a parser whose
usage errors are one line and exit 2, and one way to run a parsed subcommand.

Exit codes: 0 ok, 1 a problem was found, 2 bad usage or input (one line
``prog: error: ...``, never a traceback), 130 interrupted.

A command trains in its own process, beside a simulated or a real cell and whatever else
the machine runs: :func:`run_command` sets OpenMP's passive wait (``OMP_WAIT_POLICY``,
unless the user chose one) before the subcommand can import torch, whose OpenMP runtime
reads it once when it loads; its threads then sleep while they wait instead of spinning
on cores that others need.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from collections.abc import Callable
from typing import Any, NoReturn

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
OPENMP_WAIT = ("OMP_WAIT_POLICY", "PASSIVE")
"""The OpenMP wait policy a command runs with, unless its environment names one."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``prog: error: ...``) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_subcommands(
    parser: argparse.ArgumentParser,
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """The subcommand group of ``parser``; its parsers are :class:`Parser` too."""
    group: argparse._SubParsersAction[argparse.ArgumentParser] = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=Parser
    )
    return group


def print_json(obj: Any) -> None:
    """``obj`` as indented JSON on stdout (the only thing ``--json`` writes there)."""
    print(json.dumps(obj, indent=2))


def _subcommand_names(parser: argparse.ArgumentParser) -> list[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices)
    return []


def run_command(
    parser: argparse.ArgumentParser,
    argv: list[str] | None,
    handled: tuple[type[Exception], ...],
) -> int:
    """Parse ``argv`` and run the chosen subcommand's ``func`` default; the exit code.

    An exception of the ``handled`` types (the packages' own errors, raised for bad
    input) becomes one line on stderr and exit 2; a warning is one line
    ``prog: warning: ...``.  Sets :data:`OPENMP_WAIT` first (see the module docstring).
    """
    if "torch" not in sys.modules:  # libgomp reads the policy when torch loads it
        os.environ.setdefault(*OPENMP_WAIT)
    warnings.formatwarning = lambda message, *_, **__: f"{parser.prog}: warning: {message}\n"
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        names = ", ".join(_subcommand_names(parser))
        print(
            f"{parser.prog}: error: a command is required ({names}; see {parser.prog} --help)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        return func(args)
    except handled as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `vsdata inspect ... | head`
        return 0
