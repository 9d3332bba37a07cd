"""Subcommands of ``vsplant``, one module each."""
