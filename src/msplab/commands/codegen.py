"""``msplab codegen``: C source, header, Makefile and example loop of a controller (CasADi codegen).

``msplab codegen slmc|mpc|ekf --out DIR [--float] [--cylinder N] [--build]`` writes the
SLMC's sample (:mod:`msplab.codegen.slmc`), the MPC's QP step or its EKF's step
(:mod:`msplab.codegen.mpc`) as a package (:mod:`msplab.codegen.package`); ``--horizon``
and ``--solver`` set the MPC's (``mpc --float``: daqp only, the rescaled QP with DAQP compiled
in single precision, :mod:`msplab.codegen.mpc`). With ``--build`` it runs ``make`` and replays a closed loop
of the Python controller on the twin through the example loop (1e-9 in double, 1e-3 V in
float); a failed check exits with code 1. ``msplab codegen onboard-mpc --out DIR [--horizon N]
[--build]`` writes the MPC and EKF packages every node of the platform runs on board
(:mod:`msplab.codegen.onboard_mpc`, ``msplab node --onboard DIR``).
"""

from __future__ import annotations

import argparse

from msplab.codegen.package import build
from msplab.commands.common import CliError, add_params_options, emit, params_from_args

TARGETS = ("slmc", "mpc", "ekf", "onboard-mpc")
"""Controllers ``msplab codegen`` generates."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``codegen``."""
    parser = subparsers.add_parser("codegen", help="generate C code of a controller (CasADi)")
    parser.add_argument("target", choices=TARGETS,
                        help="slmc, mpc (its QP step), ekf (its observer step) or onboard-mpc (the MPC and EKF "
                             "packages of every cylinder, for msplab node --onboard; --build builds, the tests check)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--float", action="store_true", help="single precision (casadi_real = float), as on a dsPIC")
    parser.add_argument("--cylinder", type=int, metavar="N",
                        help="platform cylinder 1-3 (Table 7.1 values); default the single actuator of chapter 6")
    parser.add_argument("--horizon", type=int, help="MPC horizon, samples (default the MPC's)")
    parser.add_argument("--solver", help="MPC QP plugin that generates C: daqp (default) or qrqp (double only)")
    parser.add_argument("--build", action="store_true",
                        help="run make (gcc) and check the example loop against the Python controller")
    add_params_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=_codegen)


def _codegen(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    if args.cylinder is not None and not 1 <= args.cylinder <= len(params.cylinders):
        raise CliError(f"--cylinder {args.cylinder}: allowed 1 to {len(params.cylinders)} (or omit it for the single actuator)")
    cylinder = None if args.cylinder is None else args.cylinder - 1
    if args.target == "slmc" and (args.horizon is not None or args.solver is not None):
        raise CliError("--horizon and --solver are MPC options (codegen mpc or ekf)")
    precision = "float" if args.float else "double"
    if args.target == "onboard-mpc":
        return _onboard_set(args, params)
    if args.target == "slmc":
        from msplab.codegen.slmc import check_package, write_slmc_package
        from msplab.platform.slmc import SLMC

        settings = SLMC.from_params(params, cylinder=cylinder).settings
        package = write_slmc_package(settings, args.out, precision)
        check = lambda: check_package(package, settings, params)  # noqa: E731
    else:
        from msplab.codegen import mpc as generated
        from msplab.platform import make_controller

        options = {k: v for k, v in (("horizon", args.horizon), ("solver", args.solver)) if v is not None}
        # the check compares what the QP decides: no reference monitoring, no deadline fallback
        mpc = make_controller("mpc", params, cylinder=cylinder, reference_monitoring=False, deadline=float("inf"),
                              **options)
        if args.target == "mpc":
            package = generated.write_mpc_package(mpc, args.out, precision)
            check = lambda: generated.check_mpc_package(package, mpc, params)  # noqa: E731
        else:
            package = generated.write_ekf_package(mpc.observer, args.out, precision)
            check = lambda: generated.check_ekf_package(package, mpc, params)  # noqa: E731
    result = {"target": args.target, "function": package.name, "precision": package.precision,
              "directory": str(package.directory)}
    if args.target == "slmc":
        result["gains"] = package.manifest["meta"]["gains"]
    text = f"wrote {package.name} ({package.precision}) to {package.directory}"
    code = 0
    if args.build:
        result["build_s"] = build(package)
        result["check"] = outcome = check()
        worst = outcome.get("max_abs_du", outcome.get("max_abs_dz"))
        text += (f"; built in {result['build_s']:.2f} s; closed-loop check over {outcome['samples']} samples: "
                 f"max difference {worst} (tolerance {outcome['tolerance']}) "
                 f"{'passed' if outcome['passed'] else 'FAILED'}; C step median {outcome['timing']['median_ns']} ns, "
                 f"p99 {outcome['timing']['p99_ns']} ns")
        code = 0 if outcome["passed"] else 1
    result["files"] = package.files()
    emit(args, result, text)
    return code


def _onboard_set(args: argparse.Namespace, params) -> int:
    from msplab.codegen.onboard_mpc import build_set, write_onboard_mpc

    if args.float or args.cylinder is not None:
        raise CliError("onboard-mpc: the nodes load double packages (casadi.external) for every cylinder; "
                       "--float and --cylinder do not apply")
    options = {k: v for k, v in (("horizon", args.horizon), ("solver", args.solver)) if v is not None}
    packages = write_onboard_mpc(params, args.out, len(params.cylinders), **options)
    result = {"target": args.target, "directory": args.out, "packages": [p.directory.name for p in packages]}
    text = f"wrote the onboard MPC set ({', '.join(result['packages'])}) to {args.out}"
    if args.build:
        result["build_s"] = build_set(packages)
        text += f"; built in {result['build_s']:.2f} s"
    emit(args, result, text)
    return 0
