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


def params_from_text(text: str, option: str) -> Parameters:
    """A parameter set from a preset name or a JSON file path (the value of ``option``)."""
    if text in preset_names():
        return preset(text)
    if text.endswith(".json") or "/" in text:
        return load_json(text)
    raise CliError(f"{option} {text!r}: not a preset ({', '.join(preset_names())}) nor a .json file")


def add_plant_params_option(parser: argparse.ArgumentParser) -> None:
    """``--plant-params NAME|FILE``: the twin runs on this set, the controller is designed on --params."""
    parser.add_argument(
        "--plant-params", metavar="NAME|FILE",
        help="parameter set of the twin (preset or JSON; default: the design set): the controller is "
        "designed on --params/--params-file and run on this plant",
    )


def plant_params_from_args(args: argparse.Namespace) -> Parameters | None:
    """The ``--plant-params`` set, or None when not given."""
    text = getattr(args, "plant_params", None)
    return None if text is None else params_from_text(text, "--plant-params")


def add_controller_set_option(parser: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable): a controller option, e.g. ``horizon=30`` or ``phi=150``."""
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="controller_set",
        help="controller option (repeatable; VALUE as JSON: 30, 0.005, true, \"daqp\", or a bare word), "
        "e.g. --set horizon=30 --set deadline=0.005",
    )


def controller_set_from_args(args: argparse.Namespace, dotted: bool = False) -> dict[str, Any]:
    """The ``--set`` options as a dict of keyword arguments for ``make_controller``
    (``dotted``: keys are ``CONTROLLER.KEY``)."""
    options: dict[str, Any] = {}
    for item in getattr(args, "controller_set", []):
        key, sep, text = item.partition("=")
        if not sep or not all(part.isidentifier() for part in (key.split(".", 1) if dotted else [key])):
            raise CliError(f"--set {item!r}: expected KEY=VALUE with KEY a controller option name")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if isinstance(value, float) and not math.isfinite(value):
            raise CliError(f"--set {item!r}: VALUE must be finite")
        options[key] = value
    return options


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
    """``value`` in JSON's own types: arrays and numpy scalars as lists and numbers, a NaN or an
    infinity (not JSON) as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    return value


def emit(args: argparse.Namespace, result: dict[str, Any], text: str) -> None:
    """Print ``result`` as JSON with ``--json``, else the human ``text``."""
    if getattr(args, "json", False):
        json.dump(_plain(result), sys.stdout, allow_nan=False)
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
