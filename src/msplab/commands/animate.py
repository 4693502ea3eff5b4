"""``msplab animate``: the ship's deck beside the platform from a run record (thesis fig. 8.6)."""

from __future__ import annotations

import argparse

from msplab.commands.common import add_params_options, emit, finite, finite_positive, params_from_args, show_progress
from msplab.hardware.logs import read_run_record
from msplab.views import animation


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``animate``."""
    parser = subparsers.add_parser("animate", help="3-D animation (GIF or MP4) of a run record")
    parser.add_argument("record", metavar="RUN.npz", help="run record (msplab run --record)")
    parser.add_argument("--out", required=True, metavar="FILE", help=f"animation to write ({', '.join(animation.FORMATS)})")
    parser.add_argument("--fps", type=finite_positive, default=10.0, help="frames per second of run time (default 10)")
    parser.add_argument("--start", type=finite, default=0.0, help="first second shown (default 0)")
    parser.add_argument("--duration", type=finite_positive, help="seconds shown (default: to the end)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_params_options(parser)
    parser.set_defaults(func=_animate)


def _animate(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    run, _ = read_run_record(args.record)
    frames = animation.animate(run, args.out, params.geometry, fps=args.fps, start=args.start,
                               duration=args.duration, progress=show_progress(args))
    emit(args, {"out": args.out, "frames": frames, "fps": args.fps}, f"wrote {args.out}: {frames} frames at {args.fps:g} fps")
    return 0
