"""``msplab identify``: fit a model to a log (or to one of the real data sets)."""

from __future__ import annotations

import argparse
import dataclasses
import glob
from pathlib import Path

import numpy as np

from msplab.commands.common import (
    CliError, add_output_options, add_params_options, emit, finite_positive, integer_at_least, params_from_args, pyplot,
)
from msplab.identification import idim, linearfit, load, nonlinear, openloop, pipeline, realdata, steps
from msplab.hardware.logs import read_can_log
from msplab.identification.logs import read_log
from msplab.models.parameters import save_json
from msplab.models.piston import FRICTION_MODELS

CAN_LOG_SUFFIXES = (".asc", ".blf")
"""CAN logs that ``msplab run`` writes; decoded through the DBC into the log format."""

METHODS = ("auto", "step", "ramp", "linear", "nonlinear", "load")

NOT_IDENTIFIED = 3
"""Exit code of a fit that cannot be trusted (``"identified": false`` and its reasons in --json)."""

PRESET_PRIOR = (
    "the nonlinear fit held the {name} preset's areas, volumes, masses and load fixed; if they are not the "
    "rig's, its other estimates make up for them (the LuGre rig of the tests on the thesis preset: identified, "
    "supply 7.1 bar against 5): give the rig's with --params-file"
)
"""Warning of a nonlinear fit whose fixed physical values came from a preset, not from the user."""


def _with_prior_warning(args: argparse.Namespace, ran_nonlinear: bool, out: dict, text: str) -> str:
    """``text`` and ``out["warnings"]`` (appended to, in place) with :data:`PRESET_PRIOR` when a
    nonlinear fit ran without ``--params-file``; the text returned."""
    if not ran_nonlinear or args.params_file:
        return text
    warning = PRESET_PRIOR.format(name=args.params)
    out["warnings"] = [*out.get("warnings", []), warning]
    return f"{text}\nwarning: {warning}"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``identify``."""
    parser = subparsers.add_parser(
        "identify",
        help="fit K_v, offsets, the linear or nonlinear model, or the load dynamics to a log",
        description=(
            "LOG is a CSV/NPZ log (msplab.identification.logs), a CAN log (.asc, .blf) that msplab "
            "run wrote (decoded through the DBC), or for --method load also an EMPS "
            ".mat file (fit on it; DATA_EMPS_PULSES.mat beside it validates by closed-loop "
            "simulation) or a Zillen friction file (all files of that seal in its folder). "
            "--method auto runs the thesis's sequence on what the log supports (ramps -> offsets, "
            "steps -> K_v, linear model, nonlinear model). Exit code 3: the fit is not identified "
            "(validation under 50 %, solver stopped at a limit, or an estimate on its bound)."
        ),
    )
    parser.add_argument("log", metavar="LOG")
    parser.add_argument("--method", choices=METHODS, required=True)
    parser.add_argument(
        "--cylinder", type=_cylinder, default=1,
        help="cylinder of a three-cylinder log, 1-3, or 'all' (--method auto: each cylinder in turn; "
        "--save-params writes each one's offsets into its entry of cylinders) (default 1)",
    )
    parser.add_argument("--save-params", metavar="FILE", help="write the fitted parameter set as JSON")
    parser.add_argument(
        "--offsets", type=float, nargs=2, metavar=("V_HI", "V_LOW"),
        help="valve offsets, V, from a ramp log of the same rig (--method step and auto; default: "
        "read off the steps by the 2.5 cm/s rule, which needs a step near that speed)",
    )
    parser.add_argument(
        "--friction", choices=FRICTION_MODELS, default="stick-slip",
        help="friction law of the nonlinear model (default stick-slip, the twin's, with a Stribeck fall)",
    )
    parser.add_argument(
        "--supply", type=finite_positive, metavar="PA",
        help="supply pressure, Pa absolute, if known (default: the log's ps_Pa column, else fitted)",
    )
    parser.add_argument(
        "--fit-dead-band", action="store_true",
        help="--method nonlinear: also fit the valve's dead band (overlap, null, edge; --method auto always does)",
    )
    parser.add_argument(
        "--no-nonlinear", action="store_true",
        help="--method auto: stop after the linear model (its offsets, K_v, w_n and zeta are what the "
        "SLMC is designed from; the nonlinear stage takes about a minute on a 60 s log)",
    )
    parser.add_argument(
        "--substeps", type=integer_at_least(1), default=5,
        help="implicit-Euler steps per 10 ms sample of the nonlinear fit (default 5, as the twin; 2 runs "
        "about three times faster, as benchmarks/bench_identification.py does)",
    )
    parser.add_argument(
        "--budget", type=finite_positive, default=120.0,
        help="wall-time budget of the nonlinear fit, s (default 120; past it the fit stops, not identified)",
    )
    add_params_options(parser)
    add_output_options(parser)
    parser.set_defaults(func=_identify)


def _identify(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    path = Path(args.log)
    if not path.is_file():
        raise CliError(f"{path}: no such file")
    if args.method == "load" and path.suffix == ".mat":
        return _emps(args, path)
    if args.method == "load" and realdata.is_zillen(path):
        return _zillen(args, path)
    if args.no_nonlinear and args.method != "auto":
        raise CliError(f"--no-nonlinear: only with --method auto (got --method {args.method})")
    log = read_can_log(path) if path.suffix.lower() in CAN_LOG_SUFFIXES else read_log(path, params.actuator.stroke)
    if args.cylinder == "all":
        if args.method != "auto":
            raise CliError(f"--cylinder all: only with --method auto (got --method {args.method})")
        return _auto(args, path, log, params, range(log.n))
    if not 1 <= args.cylinder <= log.n:
        raise CliError(f"--cylinder {args.cylinder}: the log has {log.n} cylinder(s)")
    if args.method == "auto":
        return _auto(args, path, log, params, [args.cylinder - 1])
    log = log.cylinder(args.cylinder - 1)
    if args.method == "step":
        report = steps.fit_steps(log, *(_offsets(args) or (None, None)), stroke=params.actuator.stroke)
    elif args.method == "ramp":
        report = openloop.fit_ramps(log)
        report.params = openloop.with_offsets(params, report.estimates.get("V_hi"), report.estimates.get("V_low"))
    elif args.method == "linear":
        report = linearfit.fit_linear(log, params)
    elif args.method == "nonlinear":
        report = nonlinear.fit_nonlinear(
            log, params, budget=args.budget, valve=args.fit_dead_band, friction=args.friction, supply=args.supply,
            substeps=args.substeps,
        )
    else:
        report = load.fit_load_log(log, params.actuator)
    if args.save_params:
        if report.params is None:
            raise CliError(f"--save-params: the {args.method} fit gives no parameter set")
        save_json(report.params, args.save_params)
    out = {"log": str(path), "cylinder": args.cylinder, **report.to_dict()}
    emit(args, out, _with_prior_warning(args, args.method == "nonlinear", out, report.summary()))
    if args.plot:
        _plot_log(args.plot, log, report)
    return 0 if report.identified else NOT_IDENTIFIED


def _cylinder(text: str) -> int | str:
    """``--cylinder``: 1, 2, 3 or ``all``."""
    if text == "all":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed are 1, 2, 3 and 'all'") from None


def _auto(args: argparse.Namespace, path: Path, log, params, cylinders) -> int:
    """``--method auto`` on each of ``cylinders`` (0-based); one parameter set for all of them.

    The set is the first cylinder's (its ``linear``, ``control`` and ``actuator``), with every
    identified cylinder's offsets in its entry of ``cylinders`` (the parameter set has one
    linear model; each cylinder's K_v, w_n and zeta are in the report).
    """
    results = []
    for i in cylinders:
        results.append(pipeline.identify(
            log.cylinder(i), params, cylinder=i, nonlinear_budget=args.budget, friction=args.friction,
            supply=args.supply, offsets=_offsets(args), run_nonlinear=not args.no_nonlinear, substeps=args.substeps,
        ))
    merged = results[0].params
    table = list(merged.cylinders)
    for i, result in zip(cylinders, results):
        table[i] = result.params.cylinders[i]
    merged = dataclasses.replace(merged, cylinders=tuple(table))
    if args.save_params:
        save_json(merged, args.save_params)
    identified = all(r.identified for r in results)
    if len(results) == 1:
        out = {"log": str(path), "cylinder": cylinders[0] + 1, **results[0].to_dict()}
        text = results[0].summary()
    else:
        out = {
            "log": str(path), "method": "auto", "identified": identified,
            "reasons": [f"cylinder {i + 1}: {x}" for i, r in zip(cylinders, results) for x in r.to_dict()["reasons"]],
            "cylinders": [{"cylinder": i + 1, **r.to_dict()} for i, r in zip(cylinders, results)],
        }
        text = "\n".join(f"cylinder {i + 1}\n{r.summary()}" for i, r in zip(cylinders, results))
    ran_nonlinear = any(s.method == "nonlinear" for r in results for s in r.stages)
    emit(args, out, _with_prior_warning(args, ran_nonlinear, out, text))
    if args.plot:
        _plot_log(args.plot, log.cylinder(cylinders[0]), results[0].stages[-1])
    return 0 if identified else NOT_IDENTIFIED


def _offsets(args: argparse.Namespace) -> tuple[float, float] | None:
    """``--offsets`` checked: each in [0, 5) V."""
    if args.offsets is None:
        return None
    for name, value in zip(("V_HI", "V_LOW"), args.offsets):
        if not 0.0 <= value < 5.0:
            raise CliError(f"--offsets {name} = {value!r} V: must be in [0, 5) V")
    return float(args.offsets[0]), float(args.offsets[1])


def _emps(args: argparse.Namespace, path: Path) -> int:
    data = realdata.read_emps(path)
    report = load.fit_emps(data)
    benchmark = idim.idim_ls(data)
    out = {"log": str(path), **report.to_dict(), "idim_ls": benchmark.to_dict()}
    text = report.summary() + "\n" + benchmark.summary()
    text += (
        f"\n  relative error {benchmark.extra['relative_error_percent']:.2f} %, "
        f"condition number {benchmark.extra['condition_number']:.2f}"
    )
    pulses = path.with_name("DATA_EMPS_PULSES.mat")
    if pulses.is_file() and pulses != path:
        from msplab.identification.fitting import fit_percent

        val = realdata.read_emps(pulses)
        theta = np.array([benchmark.estimates[name] for name in idim.NAMES])
        out["idim_ls"]["validation_relative_error_percent"] = idim.relative_error(val, theta)
        text += (
            f"\n  IDIM-LS cross-test on {pulses.name}: relative error "
            f"{out['idim_ls']['validation_relative_error_percent']:.2f} %"
        )
        q, vir = load.simulate_emps(val, report.estimates)
        out["validation"] = {
            "file": str(pulses),
            "position_fit_percent": fit_percent(val.q, q),
            "force_fit_percent": fit_percent(val.vir, vir),
        }
        out["fit_percent_validation"] = out["validation"]["force_fit_percent"]
        text += (
            f"\n  closed-loop simulation of {pulses.name}: position fit "
            f"{out['validation']['position_fit_percent']:.2f} %, drive command fit "
            f"{out['validation']['force_fit_percent']:.1f} %"
        )
        if args.plot:
            plt = pyplot()
            fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
            axes[0].plot(val.t, val.q, label="measured")
            axes[0].plot(val.t, q, "--", label="simulated")
            axes[0].set_ylabel("position (m)")
            axes[0].legend()
            axes[1].plot(val.t, val.vir, lw=0.6, label="measured")
            axes[1].plot(val.t, vir, lw=0.6, label="simulated")
            axes[1].set_ylabel("drive command vir (V)")
            axes[1].set_xlabel("time (s)")
            axes[0].set_title(f"EMPS: load model from {path.name}, validated on {pulses.name}")
            fig.tight_layout()
            fig.savefig(args.plot, dpi=120)
            plt.close(fig)
    emit(args, out, text)
    return 0


def _zillen(args: argparse.Namespace, path: Path) -> int:
    seal = path.name.split("_")[0]
    files = sorted(glob.glob(str(path.with_name(f"{seal}_*bar.csv")))) or [str(path)]
    result = load.seal_friction([realdata.read_zillen(f) for f in files])
    lines = [f"seal friction of {seal} ({len(files)} tests): F = F_c sgn(v) + viscous v + offset"]
    for row in result["tests"]:
        lines.append(
            f"  {row['pressure_Pa'] / 1e5:4.2f} bar: F_c = {row['F_coulomb']:.2f} +- {row['F_coulomb_std']:.2f} N, "
            f"viscous = {row['viscous']:.0f} N s/m, offset = {row['offset']:.2f} N, fit {row['fit_percent']:.1f} %"
        )
    if "k_p" in result:
        lines.append(f"  F_c = {result['F_c0']:.2f} N + {result['k_p'] * 1e5:.3f} N/bar * p")
    emit(args, {"log": str(path), "method": "load", **result}, "\n".join(lines))
    if args.plot:
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for f in files:
            test = realdata.read_zillen(f)
            t, dt, xf, v, a, ff = load.derivatives(test.t, test.x, test.friction_force, 5.0)
            ax.plot(v * 1e3, ff, ".", ms=1, label=f"{np.mean(test.p) / 1e5:.0f} bar")
        ax.set_xlabel("velocity (mm/s)")
        ax.set_ylabel("friction Force - p A (N)")
        ax.set_title(f"{seal}: seal friction against velocity and pressure")
        ax.legend(markerscale=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        plt.close(fig)
    return 0


def _plot_log(path: str, log, report) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    axes[0].plot(log.t, log.x[:, 0], lw=0.8)
    axes[0].set_ylabel("position x (m)")
    axes[0].set_title(f"{report.method} fit of {Path(log.source).name}")
    axes[1].step(log.t, log.u_valve[:, 0], where="post", lw=0.8)
    axes[1].set_ylabel("u_valve (V)")
    axes[1].set_xlabel("time (s)")
    text = ", ".join(f"{k} = {v:.4g}" for k, v in report.estimates.items())
    axes[0].text(0.01, 0.02, text, transform=axes[0].transAxes, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
