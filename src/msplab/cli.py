"""The ``msplab`` command: one subcommand module per capability in :mod:`msplab.commands`.

Every subcommand prints a human summary, or with ``--json`` one JSON object on stdout.
Bad input exits with code 2 and a message on stderr naming what was wrong.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from msplab.commands.common import CliError

#: Subcommand modules under msplab.commands; each defines ``register(subparsers)``.
COMMAND_MODULES = (
    "demo", "model", "simulate", "scenario", "compare", "observe", "campaign", "kinematics", "ship", "node",
    "run", "identify", "experiment", "codegen", "monitor", "animate", "console",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own exit code is 2 as well
        self.print_usage(sys.stderr)
        raise CliError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every subcommand registered."""
    parser = _Parser(prog="msplab", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"msplab.commands.{name}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except CliError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as err:  # ParameterError, LogError, missing files: what/where/allowed
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
