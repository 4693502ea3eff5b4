"""``msplab codegen``: C source, header, Makefile and example loop of a controller (CasADi codegen).

``msplab codegen slmc --out DIR [--float] [--cylinder N] [--build]`` writes the SLMC's
sample (:mod:`msplab.codegen.slmc`) as a package (:mod:`msplab.codegen.package`). With
``--build`` it runs ``make`` and checks the example loop against the Python controller
along a closed loop on the twin (1e-9 V in double, 1e-3 V in float); a failed check
exits with code 1.
"""

from __future__ import annotations

import argparse

from msplab.codegen.package import build
from msplab.codegen.slmc import check_package, write_slmc_package
from msplab.commands.common import CliError, add_params_options, emit, params_from_args
from msplab.platform.slmc import SLMC

TARGETS = ("slmc",)
"""Controllers ``msplab codegen`` generates."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``codegen``."""
    parser = subparsers.add_parser("codegen", help="generate C code of a controller (CasADi)")
    parser.add_argument("target", choices=TARGETS, help="controller to generate")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--float", action="store_true", help="single precision (casadi_real = float), as on a dsPIC")
    parser.add_argument("--cylinder", type=int, metavar="N",
                        help="platform cylinder 1-3 (Table 7.1 gains); default the single actuator of chapter 6")
    parser.add_argument("--build", action="store_true",
                        help="run make (gcc) and check the example loop against the Python controller")
    add_params_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=_codegen)


def _codegen(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    if args.cylinder is not None and not 1 <= args.cylinder <= len(params.cylinders):
        raise CliError(f"--cylinder {args.cylinder}: allowed 1 to {len(params.cylinders)} (or omit it for the single actuator)")
    settings = SLMC.from_params(params, cylinder=None if args.cylinder is None else args.cylinder - 1).settings
    package = write_slmc_package(settings, args.out, "float" if args.float else "double")
    result = {"target": args.target, "function": package.name, "precision": package.precision,
              "directory": str(package.directory), "gains": package.manifest["meta"]["gains"]}
    text = f"wrote {package.name} ({package.precision}) to {package.directory}"
    code = 0
    if args.build:
        result["build_s"] = build(package)
        result["check"] = check_package(package, settings, params)
        check = result["check"]
        text += (f"; built in {result['build_s']:.2f} s; closed-loop check over {check['samples']} samples: "
                 f"max |du| = {check['max_abs_du']:.3g} V (tolerance {check['tolerance']:g} V) "
                 f"{'passed' if check['passed'] else 'FAILED'}; "
                 f"C step median {check['timing']['median_ns']} ns, p99 {check['timing']['p99_ns']} ns")
        code = 0 if check["passed"] else 1
    result["files"] = package.files()
    emit(args, result, text)
    return code
