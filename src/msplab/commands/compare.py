"""``msplab compare``: controllers side by side on one scenario, through the hardware interface."""

from __future__ import annotations

import argparse
import math

import numpy as np

from msplab.commands.common import (
    CliError,
    add_output_options,
    add_params_options,
    add_plant_params_option,
    controller_set_from_args,
    emit,
    finite_positive,
    params_from_args,
    plant_params_from_args,
    pyplot,
    show_progress,
)
from msplab.platform.controller import ControllerError, controller_names
from msplab.platform.scenarios import SCENARIOS, STROKE_AXES, ScenarioError, ScenarioResult, run_scenario

COMPARED_FIELDS = ("axes", "valves", "fallbacks", "lockdowns", "steps")
"""Scenario summary fields reported per controller."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``compare --scenario NAME``."""
    parser = subparsers.add_parser(
        "compare",
        help="run controllers side by side on a scenario through the hardware interface",
        description="Run each controller on the same scenario through the hardware loop and the "
        "PlatformInterface (the in-process nodes, or a virtual CAN bus to the twin node) and report "
        "the scenario's metrics per controller.",
    )
    parser.add_argument("--scenario", required=True, choices=list(SCENARIOS), metavar="NAME", help="scenario name")
    parser.add_argument(
        "--controllers", default="slmc,mpc", metavar="NAME[,NAME]",
        help=f"comma-separated controller names (default slmc,mpc; known: {', '.join(controller_names())})",
    )
    parser.add_argument("--backend", choices=("twin", "can"), default="twin", help="interface (default twin)")
    parser.add_argument("--duration", type=finite_positive, metavar="S", help="run length, s (default: the scenario's)")
    add_params_options(parser)
    add_plant_params_option(parser)
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="controller_set",
        help="option of one controller, as CONTROLLER.KEY=VALUE (repeatable; VALUE as JSON), e.g. --set mpc.horizon=30",
    )
    add_output_options(parser)
    parser.set_defaults(func=_compare)


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    known = controller_names()
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise CliError(f"--controllers {text!r}: unknown {bad or 'empty list'}; allowed: {', '.join(known)}")
    if len(set(names)) != len(names):
        raise CliError(f"--controllers {text!r}: a controller is named twice")
    return names


def _text(result: dict) -> str:
    names = list(result["controllers"])
    first = result["controllers"][names[0]]
    lines = [
        f"compare on {result['scenario']} ({result['backend']} backend, designed on {result['params']}, "
        f"plant {result['plant_params']}, {result['duration_s']:g} s)",
        f"  {'axis':<6} {'metric':<16}" + "".join(f"{n:>14}" for n in names),
    ]
    for axis, m in first["axes"].items():
        unit = "deg" if "rms_deg" in m else "mm"
        for key, label in ((f"rms_{unit}", f"RMS {unit}"), (f"rms_aligned_{unit}", f"aligned {unit}"),
                           ("delay_s", "delay ms"), (f"peak_{unit}", f"peak {unit}")):
            scale = 1e3 if key == "delay_s" else 1.0
            values = "".join(f"{result['controllers'][n]['axes'][axis][key] * scale:14.3f}" for n in names)
            lines.append(f"  {axis:<6} {label:<16}{values}")
    for valve in first["valves"]:
        values = "".join(f"{result['controllers'][n]['valves'][valve]['reversals_per_s']:14.2f}" for n in names)
        lines.append(f"  {valve:<6} {'reversals /s':<16}{values}")
    fallbacks = "".join(f"{sum(result['controllers'][n]['fallbacks'].values()):14d}" for n in names)
    lines.append(f"  {'all':<6} {'fallbacks':<16}{fallbacks}")
    return "\n".join(lines)


def _compare(args: argparse.Namespace) -> int:
    names = _names(args.controllers)
    params = params_from_args(args)
    plant = plant_params_from_args(args)
    options: dict[str, dict] = {name: {} for name in names}
    for key, value in controller_set_from_args(args, dotted=True).items():
        owner, _, option = key.partition(".")
        if owner not in options or not option:
            raise CliError(f"--set {key}=...: expected CONTROLLER.KEY with CONTROLLER one of {', '.join(names)}")
        options[owner][option] = value
    runs: dict[str, ScenarioResult] = {}
    for name in names:
        try:
            runs[name] = run_scenario(
                args.scenario, name, params, args.duration, show_progress(args), plant_params=plant,
                backend=args.backend, **options[name],
            )
        except (ScenarioError, ControllerError) as err:
            raise CliError(f"compare, controller {name}: {err}") from None
    summary = next(iter(runs.values())).summary
    result = {
        "scenario": args.scenario,
        "backend": args.backend,
        "params": summary["params"],
        "plant_params": summary["plant_params"],
        "duration_s": summary["duration_s"],
        "window_s": summary["window_s"],
        "controllers": {
            name: {key: run.summary[key] for key in COMPARED_FIELDS if key in run.summary} for name, run in runs.items()
        },
    }
    emit(args, result, _text(result))
    if args.plot:
        plot_comparison(runs, args.plot)
    return 0


def plot_comparison(runs: dict[str, ScenarioResult], path: str) -> None:
    """Per axis (heave/pitch/roll or x): reference and each controller's output, then their errors."""
    plt = pyplot()
    first = next(iter(runs.values()))
    names = [n for n in first.axes if n not in STROKE_AXES]
    fig, axes = plt.subplots(2 * len(names), 1, sharex=True, figsize=(9, 2.3 * 2 * len(names)))
    axes = np.atleast_1d(axes)
    t = first.loop.t
    for i, axis in enumerate(names):
        angle = "rms_deg" in first.summary["axes"][axis]
        scale, unit, escale, eunit = (180 / math.pi, "deg", 180 / math.pi, "deg") if angle else (1.0, "m", 1e3, "mm")
        ax, ex = axes[2 * i], axes[2 * i + 1]
        ax.plot(t, first.axes[axis][1] * scale, "k--", lw=0.8, label="reference")
        for name, run in runs.items():
            y, r = run.axes[axis]
            rms = run.summary["axes"][axis][f"rms_{'deg' if angle else 'mm'}"]
            ax.plot(t, y * scale, lw=0.9, label=f"{name}")
            ex.plot(t, (r - y) * escale, lw=0.7, label=f"{name}: raw RMS {rms:.3g} {eunit}")
        ax.set_ylabel(f"{axis} ({unit})")
        ex.set_ylabel(f"error ({eunit})")
        ax.legend(loc="upper right", fontsize=7)
        ex.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"{first.summary['scenario']}: {', '.join(runs)} on the {first.summary['backend']} backend")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
