"""``msplab node``: the digital-twin master node (and its slaves) serving a python-can bus.

Run it behind a serial link as the rig's master node would sit behind the PC's RS-232 or
Bluetooth link (``--interface serial --channel /dev/pts/N``), or on any other python-can
bus; ``--onboard DIR`` makes its reference mode run a generated SLMC (compiled C) instead of
the Python one. It prints ``ready`` on stderr once the bus is open, serves until SIGTERM, SIGINT or
``--duration``, then prints a summary (``--json``: one object).

Before serving, the set-up's objects (the imported libraries, the twin, the controllers:
some 88 000 the collector tracks) are moved out of the collected generations
(``gc.freeze``), as real-time Python does: a full collection then walks only what the
loop itself made, instead of stopping the node for tens of milliseconds of CPU (hundreds
of wall-clock milliseconds on a loaded machine, most of the reference buffer).
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys

from msplab.commands.common import CliError, add_params_options, emit, finite_positive, params_from_args
from msplab.hardware.can_platform import BusConfig
from msplab.hardware.firmware import TwinRig
from msplab.hardware.interface import HardwareError
from msplab.hardware.node import CLOCKS, TwinNode


def add_bus_options(parser: argparse.ArgumentParser, interface: str | None = None, channel: str | None = None) -> None:
    """``--interface``, ``--channel``, ``--bitrate`` and ``--bus-option KEY=VALUE`` (python-can)."""
    parser.add_argument("--interface", default=interface, help="python-can interface (virtual, serial, socketcan, ...)")
    parser.add_argument("--channel", default=channel,
                        help="python-can channel (virtual channel name, serial device, can0, ...)")
    parser.add_argument("--bitrate", type=int, help="bit rate, bit/s (serial: baud rate)")
    parser.add_argument(
        "--bus-option", action="append", default=[], metavar="KEY=VALUE",
        help="extra keyword argument for can.Bus (repeatable), e.g. timeout=0.01 for serial",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The :class:`BusConfig` the bus options name; errors name the missing option."""
    if not args.interface or not args.channel:
        raise CliError("--interface and --channel are required for a bus (e.g. --interface serial --channel /dev/pts/3)")
    try:
        options = BusConfig.parse_options(args.bus_option)
    except ValueError as err:
        raise CliError(str(err)) from None
    return BusConfig(args.interface, args.channel, args.bitrate, options)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``node``."""
    parser = subparsers.add_parser("node", help="digital-twin master node on a python-can bus")
    add_bus_options(parser)
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="realtime (10 ms wall clock, default) or lockstep (the PC's TwinClock frames)")
    parser.add_argument("--cylinders", type=int, choices=(1, 3), default=3, help="3 (platform) or 1 (master only)")
    parser.add_argument("--silent", type=int, action="append", default=[], metavar="NODE",
                        help="a slave node that never answers the probe (repeatable)")
    parser.add_argument("--x0", type=float, default=0.6, help="initial piston positions, m (default 0.6)")
    parser.add_argument("--duration", type=finite_positive, help="serve this long, s (default: until stopped)")
    parser.add_argument("--can-log", metavar="FILE", help="CAN log of the node's side (.asc, .blf)")
    parser.add_argument("--onboard", metavar="DIR",
                        help="reference mode runs this built generated SLMC (msplab codegen slmc --build) "
                             "or onboard MPC set (msplab codegen onboard-mpc --build; needs the reference "
                             "buffer) instead of the Python SLMC")
    add_params_options(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.set_defaults(func=_node)


def _node(args: argparse.Namespace) -> int:
    config = bus_config_from_args(args)
    rig = TwinRig(params_from_args(args), args.cylinders, silent=args.silent, x0=args.x0, onboard=args.onboard)
    try:
        node = TwinNode(config, rig, clock=args.clock, can_log=args.can_log)
    except HardwareError as err:
        raise CliError(str(err)) from None
    previous = signal.signal(signal.SIGTERM, lambda *_: node.request_stop())
    gc.collect()
    gc.freeze()
    controller = f"{type(rig.nodes[0].controller).__name__} from {args.onboard}" if args.onboard else "Python SLMC"
    print(f"ready: twin node on {config.interface} {config.channel} ({args.clock}), nodes {list(rig.present)}, "
          f"onboard {controller}",
          file=sys.stderr, flush=True)
    try:
        node.serve(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        node.stop()
    counters = {f"node{n.node}": dict(n.counters) for n in rig.nodes}
    result = {"samples": rig.tick + 1, "present": list(rig.present), "onboard": args.onboard or "python",
              "rig": dict(rig.counters), "max_lag_s": node.max_lag, **counters}
    emit(args, result, f"twin node served {rig.tick + 1} samples; nodes {list(rig.present)}; {result}")
    return 0
