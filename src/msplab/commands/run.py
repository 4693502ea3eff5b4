"""``msplab run``: a controller on the platform (digital twin or CAN) along a platform reference.

``--backend twin`` runs the in-process twin (simulated time). ``--backend can`` goes over a
python-can bus; with ``--interface virtual`` the twin node is started in a thread on the same
virtual channel (lockstep by default), so the whole CAN path runs in one command. Writes the
decoded platform log (``--log``, identification format) and, over CAN, the CAN log
(``--can-log``, default the ``--log`` path with ``.asc``). The JSON gives the tracking
metrics per stroke (mm, raw and delay-aligned as the thesis reads fig. 6.9) and the counts
of faults seen.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from msplab.commands.common import (
    CliError,
    add_controller_set_option,
    add_output_options,
    add_params_options,
    controller_set_from_args,
    emit,
    finite_positive,
    params_from_args,
    pyplot,
    show_progress,
)
from msplab.commands.node import add_bus_options, bus_config_from_args
from msplab.hardware.can_platform import CanPlatform
from msplab.hardware.firmware import SAMPLE_TIME, TwinRig
from msplab.hardware.interface import HardwareError, TwinPlatform
from msplab.hardware.logs import platform_log, write_platform_log
from msplab.hardware.loop import CylinderControllers, run
from msplab.hardware.node import CLOCKS, TwinNode
from msplab.platform import controller_names, make_controller
from msplab.platform.controller import ControllerError
from msplab.models import kinematics
from msplab.platform.scenarios import MAX_DELAY, axis_summary
from msplab.platform.ship_io import read_reference

ONBOARD = "onboard"
"""``--controller`` value for the nodes' own SLMC (reference-position mode)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run``."""
    parser = subparsers.add_parser("run", help="run a controller on the twin or over CAN")
    parser.add_argument("--backend", choices=("twin", "can"), default="twin", help="twin (in-process) or can")
    add_bus_options(parser, interface="virtual", channel="msplab")
    parser.add_argument("--clock", choices=CLOCKS, help="lockstep or realtime (default: lockstep with "
                        "--interface virtual, realtime otherwise)")
    parser.add_argument("--controller", default="slmc",
                        help=f"cylinder controller ({', '.join(controller_names())}) or {ONBOARD} (the nodes' SLMC)")
    parser.add_argument("--reference", required=True, metavar="REF.csv",
                        help="platform reference CSV (time_s,heave_m,pitch_rad,roll_rad,p1_m,p2_m,p3_m)")
    parser.add_argument("--duration", type=finite_positive, help="s (default: the whole reference)")
    parser.add_argument("--buffer", type=float, default=0.0, help="reference buffer, s (onboard only; 0.5 for Bluetooth)")
    parser.add_argument("--skip", type=float, default=3.0, help="s at the start left out of the metrics (default 3)")
    parser.add_argument("--log", metavar="FILE", help="decoded platform log (.csv or .npz)")
    parser.add_argument("--can-log", metavar="FILE", help="CAN log (.asc or .blf; default --log with .asc)")
    add_controller_set_option(parser)
    add_params_options(parser)
    add_output_options(parser)
    parser.set_defaults(func=_run)


def _interface(args, params, mode, can_log):
    """The interface the options ask for, and the twin node thread it needs (or None)."""
    if args.backend == "twin":
        return TwinPlatform(params, mode=mode, buffer=args.buffer), None
    config = bus_config_from_args(args)
    lockstep = (args.clock or ("lockstep" if config.interface == "virtual" else "realtime")) == "lockstep"
    node = None
    if config.interface == "virtual":
        node = TwinNode(config, TwinRig(params), clock="lockstep" if lockstep else "realtime").start()
    return CanPlatform(config, params, mode=mode, buffer=args.buffer, lockstep=lockstep, can_log=can_log), node


def _run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    reference = read_reference(args.reference).strokes
    onboard = args.controller == ONBOARD
    if onboard:
        controller = None
    else:
        if args.buffer:
            raise CliError("--buffer is for --controller onboard (the reference buffer is the nodes')")
        options = controller_set_from_args(args)
        try:
            controller = CylinderControllers(
                [make_controller(args.controller, params, cylinder=i, **options) for i in range(3)]
            )
        except ControllerError as err:
            raise CliError(str(err)) from None
    can_log = None
    if args.backend == "can":
        can_log = args.can_log or (str(Path(args.log).with_suffix(".asc")) if args.log else None)
    try:
        interface, node = _interface(args, params, "reference" if onboard else "valve", can_log)
    except HardwareError as err:
        raise CliError(str(err)) from None
    try:
        log = run(interface, controller, reference, args.duration, progress=show_progress(args))
    except HardwareError as err:
        raise CliError(str(err)) from None
    finally:
        interface.close()
        if node is not None:
            node.stop()
    held = write_platform_log(log, args.log) if args.log else platform_log(log)[1]
    metrics = _metrics(log, params, args.buffer, args.skip)
    result = {
        "backend": args.backend, "controller": args.controller, "samples": len(log.t),
        "duration_s": len(log.t) * SAMPLE_TIME, "metrics": metrics, "faults": log.faults,
        "events": [{"t_s": t, "event": e} for t, e in log.events], "log": args.log,
        "can_log": can_log,
        "held_cells": held,
    }
    if args.plot:
        _plot(log, args.plot)
    lines = [f"{len(log.t)} samples on {args.backend} ({args.controller})"]
    for axis, m in metrics.items():
        unit = "deg" if "rms_deg" in m else "mm"
        lines.append(f"  {axis}: rms {m[f'rms_{unit}']:.2f} {unit}, aligned {m[f'rms_aligned_{unit}']:.2f} {unit} "
                     f"at {m['delay_s']:.3f} s")
    lines.append(f"  faults: {log.faults}")
    emit(args, result, "\n".join(lines))
    return 0


def _metrics(log, params, buffer: float, skip: float) -> dict:
    """Tracking metrics per stroke, and per heave/pitch/roll when all three cylinders ran.

    The attitude reference is the forward kinematics of the stroke references the platform
    was given (what those strokes show), not the file's own heave/pitch/roll columns, which
    nothing forces to agree with its strokes.

    A reference buffer runs the platform ``buffer`` s behind the file; the reference is
    delayed by as much before scoring. Metrics start ``skip`` s in (the move from where the
    platform stood to the reference's start is not tracking) when the run is long enough.
    """
    lag = int(round(buffer / SAMPLE_TIME))
    y = platform_log(log)[0].x
    n = len(y)

    def delayed(r):
        r = np.asarray(r, float)[:n]
        return np.concatenate([np.full(lag, r[0]), r[: n - lag]]) if lag else r

    # Scenario-length runs skip the start; runs too short for it plus the delay search do not.
    start = int(round(skip / SAMPLE_TIME)) if n * SAMPLE_TIME >= skip + MAX_DELAY + 1.0 else 0
    out = {f"p{c}": axis_summary(f"p{c}", y[:, i], delayed(log.r[-n:, i]), start) for i, c in enumerate(log.cylinders)}
    if tuple(log.cylinders) == (1, 2, 3):
        shown = kinematics.forward(*y.T, geometry=params.geometry)
        wanted = kinematics.forward(*np.asarray(log.r[-n:], float).T, geometry=params.geometry)
        for axis in ("heave", "pitch", "roll"):
            out[axis] = axis_summary(axis, getattr(shown, axis), delayed(getattr(wanted, axis)), start)
    return out


def _plot(log, path: str) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for i, c in enumerate(log.cylinders):
        axes[0].plot(log.t, log.r[:, i], "--", lw=0.8, label=f"p{c} reference")
        axes[0].plot(log.t, log.y[:, i], lw=1.0, label=f"p{c} measured")
        axes[1].plot(log.t, log.u_applied[:, i], lw=0.8, label=f"valve {c}")
    axes[0].set_ylabel("stroke [m]")
    axes[1].set_ylabel("valve [V]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
