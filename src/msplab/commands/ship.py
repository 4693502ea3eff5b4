"""``msplab ship``: synthetic ship motion and the fig. 8.3 pipeline to a platform reference."""

from __future__ import annotations

import argparse
import math

from msplab.commands.common import CliError, add_output_options, emit, finite, finite_positive
from msplab.platform import ship_io, ship_pipeline, ship_synth


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ship synth`` and ``ship prepare``."""
    parser = subparsers.add_parser("ship", help="ship motion: synthesise, prepare a platform reference")
    kinds = parser.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True

    syn = kinds.add_parser("synth", help="JONSWAP sea through a corvette's response, 100 Hz ship CSV")
    syn.add_argument("--sea-state", choices=list(ship_synth.SEA_STATES), help="preset Hs and Tp (calm..phenomenal)")
    syn.add_argument("--hs", type=finite_positive, help="significant wave height, m (overrides the preset)")
    syn.add_argument("--tp", type=finite_positive, help="peak period, s (overrides the preset)")
    syn.add_argument("--duration", type=finite_positive, default=600.0, help="s (default 600)")
    syn.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    syn.add_argument("--wave-heading", type=finite, default=150.0,
                     help="deg, 180 head sea .. 90 beam sea (default 150)")
    syn.add_argument("--speed", type=finite, default=10.0, help="ship speed, kn (default 10)")
    syn.add_argument("--quantise", action="store_true", help="round heave to the INS's 31.25 mm")
    syn.add_argument("--out", required=True, metavar="FILE", help="ship motion CSV to write")
    add_output_options(syn, plot=False)
    syn.set_defaults(func=_synth)

    prep = kinds.add_parser("prepare", help="ship motion -> platform reference CSV (fig. 8.3)")
    prep.add_argument("file", metavar="FILE", help="ship motion CSV or NMEA 0183 log ($PSXN,23)")
    prep.add_argument("--format", choices=("auto", "csv", "nmea"), default="auto", help="default: by content")
    prep.add_argument("--offsets", type=finite, nargs=3, metavar=("X", "Y", "Z"),
                      help="flight deck relative to the recording point, m, x aft, y starboard, z up "
                           "(default Table C.1/C.2: 58.35 -0.525 7.775; 0 0 0 for no transform)")
    prep.add_argument("--out", required=True, metavar="REF.csv", help="platform reference CSV to write")
    add_output_options(prep)
    prep.set_defaults(func=_prepare)


def _synth(args: argparse.Namespace) -> int:
    hs, tp = ship_synth.SEA_STATES[args.sea_state] if args.sea_state else (None, None)
    hs, tp = args.hs or hs, args.tp or tp
    if hs is None or tp is None:
        raise CliError("ship synth: give --sea-state, or both --hs and --tp")
    ship = ship_synth.ShipParticulars(wave_heading=math.radians(args.wave_heading), speed=args.speed * 1852 / 3600)
    motion = ship_synth.synthesise(hs, tp, args.duration, seed=args.seed, ship=ship, quantise=args.quantise)
    ship_io.write_ship_csv(motion, args.out, comments=[motion.source, "ship frame: Table C.1 (x aft, y starboard, z up)"])
    out = {
        "out": args.out, "hs_m": hs, "tp_s": tp, "seed": args.seed, "samples": int(motion.time.size),
        "heave_std_m": float(motion.heave.std()), "pitch_std_deg": math.degrees(motion.pitch.std()),
        "roll_std_deg": math.degrees(motion.roll.std()),
    }
    emit(args, out, f"wrote {args.out}: {out['samples']} samples at 100 Hz, Hs {hs:g} m, Tp {tp:g} s; "
                    f"heave std {out['heave_std_m']:.3f} m, pitch {out['pitch_std_deg']:.2f} deg, "
                    f"roll {out['roll_std_deg']:.2f} deg")
    return 0


def _prepare(args: argparse.Namespace) -> int:
    motion, report = ship_io.read_ship_motion(args.file, args.format)
    settings = ship_pipeline.PipelineSettings()
    if args.offsets is not None:
        settings = ship_pipeline.PipelineSettings(offset=ship_pipeline.RecordPointOffset(*args.offsets))
    prep = ship_pipeline.prepare(motion, settings)
    out = prep.summary()
    ship_io.write_reference(prep.reference, args.out, comments={
        "source": out["source"], "heave_scale": f"{out['heave_scale']:.6f}",
        "group_delay_s": f"{out['group_delay_s']:.2f}", "highpass_pass_hz": f"{out['highpass_pass_hz']:.4f}",
        "heave_mid_m": f"{out['heave_mid_m']:.6f}",
    })
    out["out"] = args.out
    if report is not None:
        out["nmea"] = report.as_dict()
    if args.plot:
        from msplab.platform import ship_plots

        ship_plots.plot_preparation(prep, args.plot)
    limits = ", ".join(f"{k} {100 * v:.2f}%" for k, v in out["beyond_limits"].items() if v)
    text = (
        f"wrote {args.out}: {out['samples']} samples ({out['duration_s']:.0f} s); heave scale "
        f"{out['heave_scale']:.3f} (high-pass {out['highpass_pass_hz']:.3f} Hz, gain {out['heave_gain']:.3f}), "
        f"group delay {out['group_delay_s']:.2f} s, {100 * out['limited_share']:.1f}% of heave limited; "
        f"strokes " + ", ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in out["stroke_range_m"]) + " m"
        + (f"; beyond Table 2.1: {limits}" if limits else "")
    )
    if out["highpass_lowest_hz"] > settings.highpass_band[0]:
        text += (f"; record short for the {settings.highpass_band[0]:g} Hz high-pass: pass edges from "
                 f"{out['highpass_lowest_hz']:.3f} Hz searched (ship motion below that is not reproduced)")
    if report is not None:
        text += f"; NMEA: {report.psxn23} $PSXN,23 records, {report.bad} bad lines"
    emit(args, out, text)
    return 0
