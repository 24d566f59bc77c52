"""The command lines: `pepper-grasp` and its subcommands (main), the session store's (sessions), and one grasp
session run from a terminal (operator_console)."""

from backend.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
