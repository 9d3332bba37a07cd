"""The ``vsplant`` command line: the simulated plant, controllers, FMU, bags and experiments.

Each subcommand lives in its own module under :mod:`plant.cli` exposing
``register(subparsers)``, which adds a parser whose ``func`` default runs it
and returns the exit code.  Errors of pegvs become one line and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from vsdata.cli_base import Parser, add_subcommands, run_command

# One entry per subcommand module; each adds its own parser(s).
COMMAND_MODULES: tuple[str, ...] = (
    "plant.cli.configure",
    "plant.cli.experiment",
    "plant.cli.show",
    "plant.cli.cameras",
    "plant.cli.fmu",
    "plant.cli.bags",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vsplant`` with every registered subcommand."""
    parser = Parser(prog="vsplant", description="The simulated PCB insertion cell of pegvs.")
    subparsers = add_subcommands(parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``vsplant``; returns the exit code (0 ok, 1 failure found, 2 bad input)."""
    from models.errors import ModelsError
    from plant.errors import PlantError
    from vsdata.errors import VsdataError

    return run_command(build_parser(), argv, (PlantError, VsdataError, ModelsError))


if __name__ == "__main__":
    sys.exit(main())
