"""``msplab observe``: the EKF against the SLMC's velocity and acceleration filters on the twin."""

from __future__ import annotations

import argparse

from msplab.commands.common import (
    CliError,
    add_output_options,
    add_params_options,
    add_plant_params_option,
    emit,
    finite_positive,
    params_from_args,
    plant_params_from_args,
    show_progress,
)
from msplab.mpc.observer_compare import QUANTITIES, ObserverCompareError, compare_observers, plot_comparison
from msplab.platform.controller import ControllerError, controller_names
from msplab.platform.scenarios import SCENARIOS, ScenarioError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``observe --scenario NAME``."""
    parser = subparsers.add_parser(
        "observe",
        help="compare the EKF with the SLMC's filter chain against the twin's true velocity",
        description="Run a single-actuator scenario closed loop on the twin, feed the same encoder "
        "readings to the EKF and to the SLMC's filter-and-differentiate chain, and score both against "
        "the twin's true velocity and acceleration: lag, raw and aligned RMS error, high-pass noise.",
    )
    single = [name for name, sc in SCENARIOS.items() if sc.kind == "single"]
    parser.add_argument("--scenario", required=True, choices=single, metavar="NAME",
                        help=f"single-actuator scenario ({', '.join(single)})")
    parser.add_argument("--controller", default="slmc", choices=controller_names(),
                        help="controller in the loop (default slmc)")
    parser.add_argument("--duration", type=finite_positive, metavar="S", help="run length, s (default: the scenario's)")
    parser.add_argument("--pressure-ekf", action="store_true",
                        help="also score the pressure-state EKF (the NMPC's observer), its chamber pressures too")
    parser.add_argument("--pressure-sensors", action="store_true",
                        help="give the pressure EKF the chamber pressures (the twin's plus sensor noise), as a log "
                        "would; implies --pressure-ekf")
    add_params_options(parser)
    add_plant_params_option(parser)
    add_output_options(parser)
    parser.set_defaults(func=_observe)


def _text(summary: dict) -> str:
    lines = [
        f"observers on {summary['scenario']} ({summary['controller']} in the loop, designed on {summary['params']}, "
        f"plant {summary['plant_params']}, window {summary['window_s'][0]:g}-{summary['window_s'][1]:g} s)",
        f"  {'observer':<13}{'quantity':<14}{'lag ms':>8}{'RMS':>10}{'aligned':>10}{'noise':>10}  unit",
    ]
    for name in summary["observers"]:
        for q, (unit, _) in QUANTITIES.items():
            s = summary["observers"][name][q]
            lines.append(f"  {name:<13}{q:<14}{s['lag_ms']:8.1f}{s['rms']:10.3f}{s['rms_aligned']:10.3f}"
                         f"{s['rms_noise']:10.3f}  {unit}")
    for name, s in summary.get("pressures", {}).items():
        lines.append(f"  pressure-ekf {name}: RMS error {s['rms_bar']:.3f} bar, mean {s['mean_bar']:+.3f} bar"
                     f" ({'with' if summary['pressure_sensors'] else 'no'} pressure sensors)")
    lines.append(f"  noise: RMS of the error above {summary['noise_cutoff_hz']:g} Hz; lag > 0: estimate late")
    return "\n".join(lines)


def _observe(args: argparse.Namespace) -> int:
    try:
        result = compare_observers(
            args.scenario, args.controller, params_from_args(args), plant_params_from_args(args), args.duration,
            progress=show_progress(args), pressure=args.pressure_ekf, pressure_sensors=args.pressure_sensors,
        )
    except (ScenarioError, ControllerError, ObserverCompareError) as err:
        raise CliError(f"observe: {err}") from None
    emit(args, result.summary, _text(result.summary))
    if args.plot:
        plot_comparison(result, args.plot)
    return 0
