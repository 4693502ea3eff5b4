"""Helpers shared by the subcommands: output, parameter options, plotting backend."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from msplab.models.parameters import Parameters, load_json, preset, preset_names


class CliError(Exception):
    """Bad command-line input; the CLI prints it and exits with code 2."""


def add_params_options(parser: argparse.ArgumentParser) -> None:
    """``--params NAME`` (a preset) and ``--params-file FILE`` (JSON from identification)."""
    parser.add_argument(
        "--params", default="thesis", choices=preset_names(), help="parameter preset (default thesis)"
    )
    parser.add_argument("--params-file", help="parameter set as JSON (overrides --params)")


def params_from_args(args: argparse.Namespace) -> Parameters:
    """The parameter set the options name."""
    if getattr(args, "params_file", None):
        return load_json(args.params_file)
    return preset(args.params)


def add_output_options(parser: argparse.ArgumentParser, plot: bool = True) -> None:
    """``--json`` and, where a picture helps, ``--plot FILE``."""
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    if plot:
        parser.add_argument("--plot", metavar="FILE", help="save a figure (PNG, PDF, SVG)")


def finite_positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def integer_at_least(minimum: int):
    """argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: must be >= {minimum}")
        return value

    return parse


def finite(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: must be finite")
    return value


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def emit(args: argparse.Namespace, result: dict[str, Any], text: str) -> None:
    """Print ``result`` as JSON with ``--json``, else the human ``text``."""
    if getattr(args, "json", False):
        json.dump(_plain(result), sys.stdout)
        sys.stdout.write("\n")
    else:
        print(text)


def show_progress(args: argparse.Namespace) -> bool:
    """Progress bars only on a terminal, and never with ``--json``."""
    return not getattr(args, "json", False) and sys.stderr.isatty()


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (figures go to files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
