"""The command lines' shared runner: the OpenMP wait policy a command's process gets."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

COMMAND = """
import os, sys
from vsdata.cli_base import Parser, add_subcommands, run_command

parser = Parser(prog="probe")
def go(args):
    import torch  # libgomp reads the policy now, as it loads
    torch.ones(1)
    print(os.environ.get("OMP_WAIT_POLICY"), "torch" in sys.modules)
    return 0
add_subcommands(parser).add_parser("go").set_defaults(func=go)
sys.exit(run_command(parser, ["go"], ()))
"""


@pytest.mark.parametrize(("given", "seen"), [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")])
def test_a_command_waits_passively_unless_told(given: str | None, seen: str) -> None:
    """Set before the command imports torch; a policy the user chose is kept."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if given:
        env["OMP_WAIT_POLICY"] = given
    out = subprocess.run(
        [sys.executable, "-c", COMMAND], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [seen, "True"]
