"""``msplab monitor``: the monitor page of a run (thesis fig. 4.9) from its run record."""

from __future__ import annotations

import argparse

from msplab.commands.common import add_params_options, emit, finite_positive, params_from_args
from msplab.hardware.logs import read_run_record
from msplab.views import monitor


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``monitor``."""
    parser = subparsers.add_parser("monitor", help="monitor page (PNG or HTML) of a run record")
    parser.add_argument("record", metavar="RUN.npz", help="run record (msplab run --record)")
    parser.add_argument("--out", required=True, metavar="FILE", help=f"page to write ({', '.join(monitor.FORMATS)})")
    parser.add_argument("--follow", action="store_true",
                        help="keep re-rendering while the run writes the record, until it finishes")
    parser.add_argument("--timeout", type=finite_positive, default=30.0,
                        help="--follow: give up after this long without a change, s (default 30)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_params_options(parser)
    parser.set_defaults(func=_monitor)


def _monitor(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    if args.follow:
        renders = monitor.follow(args.record, args.out, params, timeout=args.timeout)
        emit(args, {"out": args.out, "renders": renders}, f"wrote {args.out} {renders} times")
        return 0
    run, finished = read_run_record(args.record)
    monitor.write_monitor(run, args.out, params, finished=finished)
    n = int(len(run.t))
    emit(args, {"out": args.out, "samples": n, "finished": finished},
         f"wrote {args.out}: {n} samples" + ("" if finished else " (the run had not finished)"))
    return 0
