"""``msplab scenario``: the thesis's closed-loop experiments on the digital twin (ch. 6-8)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from msplab.commands.common import (
    CliError,
    add_controller_set_option,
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
from msplab.platform.scenarios import BACKENDS, SCENARIOS, STROKE_AXES, ScenarioError, ScenarioResult, run_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``scenario NAME`` and ``scenario --list``."""
    parser = subparsers.add_parser(
        "scenario",
        help="run a named closed-loop experiment on the twin",
        description="Run one of the thesis's closed-loop experiments on the nonlinear digital twin "
        "and print raw and delay-aligned tracking errors and valve activity.",
    )
    parser.add_argument("name", nargs="?", metavar="NAME", help="scenario name (see --list)")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument(
        "--controller", default="slmc", choices=controller_names(), help="actuator controller (default slmc)"
    )
    parser.add_argument("--duration", type=finite_positive, metavar="S", help="run length, s (default: the scenario's)")
    parser.add_argument(
        "--no-friction-function", action="store_true", help="SLMC without the friction function (fig. 6.8)"
    )
    parser.add_argument(
        "--no-reference-monitoring", action="store_true", help="SLMC without reference monitoring (fig. 6.10)"
    )
    parser.add_argument(
        "--saturation", choices=("linear", "modified"), default="linear",
        help="SLMC saturation: (6.4) or the modified one of fig. 8.10 (default linear)",
    )
    parser.add_argument(
        "--backend", choices=BACKENDS, default="loop",
        help="loop: in-process loop (default); twin: the hardware loop over the in-process nodes; "
        "can: the hardware loop over a virtual CAN bus to the twin node",
    )
    add_params_options(parser)
    add_plant_params_option(parser)
    add_controller_set_option(parser)
    add_output_options(parser)
    parser.set_defaults(func=_scenario)


def _list(args: argparse.Namespace) -> int:
    rows = [{"name": s.name, "kind": s.kind, "duration_s": s.duration, "description": s.description}
            for s in SCENARIOS.values()]
    width = max(len(r["name"]) for r in rows)
    text = "\n".join(f"{r['name']:<{width}}  {r['kind']:<8}  {r['duration_s']:>5g} s  {r['description']}" for r in rows)
    emit(args, {"scenarios": rows}, text)
    return 0


def _options(args: argparse.Namespace) -> dict:
    options = controller_set_from_args(args)
    if args.no_friction_function:
        options["friction_function"] = False
    if args.no_reference_monitoring:
        options["reference_monitoring"] = False
    if args.saturation != "linear":
        options["saturation"] = args.saturation
    return options


def _text(summary: dict) -> str:
    lines = [
        f"scenario {summary['scenario']} ({summary['controller']}, params {summary['params']}, "
        f"plant {summary['plant_params']}, {summary['backend']} backend, "
        f"{summary['duration_s']:g} s; metrics from {summary['window_s'][0]:g} s)"
    ]
    for name, m in summary["axes"].items():
        unit = "deg" if "rms_deg" in m else "mm"
        lines.append(
            f"  {name:<5} RMS {m[f'rms_{unit}']:8.3f} {unit}  aligned {m[f'rms_aligned_{unit}']:7.3f} {unit} "
            f"at delay {m['delay_s'] * 1e3:5.0f} ms  peak {m[f'peak_{unit}']:8.3f} {unit} "
            f"(aligned {m[f'peak_aligned_{unit}']:.3f})"
        )
    for name, v in summary["valves"].items():
        lines.append(
            f"  valve {name:<3} {v['reversals_per_s']:6.2f} reversals/s, chattering {v['chatter_s']:.2f} s, "
            f"closed {100 * v['closed_fraction']:.0f} % of the time"
        )
    for name, steps in summary.get("steps", {}).items():
        parts = [
            f"{100 * s['overshoot']:.1f} % / " + ("-" if s["settling_s"] is None else f"{s['settling_s']:.2f} s")
            for s in steps
        ]
        lines.append(f"  steps {name:<5} overshoot / settling: " + ", ".join(parts))
    if summary.get("fallbacks"):
        lines.append(f"  fallbacks (samples): {summary['fallbacks']}")
    return "\n".join(lines)


def _scenario(args: argparse.Namespace) -> int:
    if args.list:
        return _list(args)
    if args.name is None:
        raise CliError(f"scenario: give a NAME or --list; names: {', '.join(SCENARIOS)}")
    params = params_from_args(args)
    progress = show_progress(args)
    try:
        result = run_scenario(
            args.name, args.controller, params, args.duration, progress,
            plant_params=plant_params_from_args(args), backend=args.backend, **_options(args),
        )
    except (ScenarioError, ControllerError) as err:
        raise CliError(str(err)) from None
    emit(args, result.summary, _text(result.summary))
    if args.plot:
        plot_result(result, args.plot)
    return 0


def plot_result(result: ScenarioResult, path: str) -> None:
    """Reference, measured output, delay-aligned error per axis and the valve commands."""
    plt = pyplot()
    names = [n for n in result.axes if n not in STROKE_AXES]  # strokes: in the JSON, not plotted
    fig, axes = plt.subplots(len(names) * 2 + 1, 1, sharex=True, figsize=(9, 2.2 * (2 * len(names) + 1)))
    t = result.loop.t
    for i, name in enumerate(names):
        y, r = result.axes[name]
        m = result.summary["axes"][name]
        angle = "rms_deg" in m
        scale, unit = (180.0 / math.pi, "deg") if angle else (1.0, "m")
        escale, eunit = (180.0 / math.pi, "deg") if angle else (1e3, "mm")
        shifted = np.interp(t - m["delay_s"], t, r)
        ax, ex = axes[2 * i], axes[2 * i + 1]
        ax.plot(t, r * scale, "k--", lw=0.8, label="reference")
        ax.plot(t, shifted * scale, c="0.6", lw=0.8, label=f"reference + {m['delay_s'] * 1e3:.0f} ms")
        ax.plot(t, y * scale, lw=1.0, label="measured")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(loc="upper right", fontsize=7)
        ex.plot(t, (shifted - y) * escale, lw=0.8)
        ex.set_ylabel(f"aligned error ({eunit})")
        ex.axvline(result.summary["window_s"][0], c="0.7", lw=0.6)
    valves = axes[-1]
    labels = ["x"] if result.loop.u_valve.shape[1] == 1 else ["p1", "p2", "p3"]
    for j, label in enumerate(labels):
        valves.step(t, result.loop.u_valve[:, j], where="post", lw=0.7, label=label)
    valves.set_ylabel("u_valve (V)")
    valves.set_xlabel("time (s)")
    valves.legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{result.summary['scenario']}: {result.scenario.description}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
