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
import os
import subprocess
import sys
import time
from pathlib import Path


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
from msplab.hardware.logs import platform_log, write_platform_log, write_run_record
from msplab.hardware.loop import CylinderControllers, run
from msplab.hardware.node import CLOCKS, TwinNode
from msplab.hardware.scores import run_metrics
from msplab.platform import controller_names, make_controller
from msplab.platform.controller import ControllerError
from msplab.platform.ship_io import read_reference

MONITOR_NICENESS = 19
"""``--monitor``: the rendering child runs this much nicer than the loop (it must not take its CPU)."""
LIVE_PERIOD = 2.0
"""``--monitor``: the live run record is rewritten about this often, s of wall time."""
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
    parser.add_argument("--record", metavar="RUN.npz",
                        help="run record: everything the loop logged (for msplab monitor and animate)")
    parser.add_argument("--monitor", metavar="PAGE",
                        help="live monitor page (.html or .png) re-rendered while the run goes; keeps a run "
                             "record (--record, default PAGE with .npz)")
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
    record = args.record or (str(Path(args.monitor).with_suffix(".npz")) if args.monitor else None)
    live = LiveMonitor(record, args.monitor, args) if args.monitor else None
    log = None
    try:
        log = run(interface, controller, reference, args.duration, progress=show_progress(args),
                  observe=live.observe if live else None)
    except HardwareError as err:
        raise CliError(str(err)) from None
    finally:
        interface.close()
        if node is not None:
            node.stop()
        if live is not None and log is None:
            live.abort()
    if record:
        write_run_record(log, record)
    if live is not None:
        live.finish()
    held = write_platform_log(log, args.log) if args.log else platform_log(log)[1]
    metrics = run_metrics(log, params, args.buffer, args.skip)
    result = {
        "backend": args.backend, "controller": args.controller, "samples": len(log.t),
        "duration_s": len(log.t) * SAMPLE_TIME, "metrics": metrics, "faults": log.faults,
        "events": [{"t_s": t, "event": e} for t, e in log.events], "log": args.log,
        "can_log": can_log, "record": record, "monitor": args.monitor,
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


class LiveMonitor:
    """``--monitor``: the run record rewritten about every :data:`LIVE_PERIOD` s of wall time
    while the run goes, and ``msplab monitor --follow`` in a child process re-rendering the page.

    Rendering a figure takes a few hundred ms; in a child process it does not hold up the
    100 Hz loop (the record is written in a few ms, atomically), and it runs at a lower
    priority (:data:`MONITOR_NICENESS`).
    """

    def __init__(self, record: str, page: str, args: argparse.Namespace) -> None:
        from msplab.views.monitor import FORMATS

        if Path(page).suffix.lower() not in FORMATS:
            raise CliError(f"--monitor {page}: the page is {', '.join(FORMATS)}")
        if Path(record).suffix != ".npz":
            raise CliError(f"--record {record}: a run record is a .npz file")
        self.record, self.page, self.last = record, page, time.monotonic()
        params = ["--params-file", args.params_file] if args.params_file else ["--params", args.params]
        Path(record).unlink(missing_ok=True)
        self.child = subprocess.Popen(
            [sys.executable, "-m", "msplab.cli", "monitor", record, "--out", page, "--follow", *params],
            stdout=subprocess.DEVNULL, preexec_fn=lambda: os.nice(MONITOR_NICENESS),
        )

    def observe(self, k: int, log) -> None:
        """The loop's hook: rewrite the record if :data:`LIVE_PERIOD` s have passed."""
        if time.monotonic() - self.last >= LIVE_PERIOD and k >= 1:
            write_run_record(log.trimmed(k + 1), self.record, finished=False)
            self.last = time.monotonic()

    def abort(self) -> None:
        """The run failed: end the child."""
        self.child.kill()
        self.child.wait()

    def finish(self) -> None:
        """Wait for the child's last render (the finished record is written)."""
        try:
            self.child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.child.kill()
            raise CliError(f"--monitor {self.page}: the monitor process did not finish within 60 s") from None
        if self.child.returncode != 0:
            raise CliError(f"--monitor {self.page}: the monitor process exited with {self.child.returncode}")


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
