"""``msplab campaign``: robustness campaigns on Dask (run, report, rerun)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from msplab.campaign.variables import VARIABLES, CampaignError
from msplab.commands.common import CliError, add_output_options, emit, finite_positive, integer_at_least, show_progress
from msplab.platform.controller import ControllerError
from msplab.platform.scenarios import ScenarioError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``campaign run``, ``campaign report`` and ``campaign rerun``."""
    parser = subparsers.add_parser(
        "campaign",
        help="robustness campaigns: many varied runs on Dask, Parquet results, report",
        description="Run a scenario across varied plants (mass, friction, supply, valve, encoder, lost "
        "frames) for one or more controllers on Dask, and report the distributions.",
    )
    actions = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=type(parser))
    actions.required = True

    run = actions.add_parser("run", help="run a campaign into a Parquet file",
                             description="Run a campaign (a TOML file, flags, or both: flags win).")
    run.add_argument("spec", nargs="?", metavar="SPEC.toml", help="campaign file (TOML)")
    run.add_argument("--scenario", metavar="NAME", help="scenario (see msplab scenario --list)")
    run.add_argument("--controller", metavar="NAME[,NAME]", help="controllers, comma separated (default slmc)")
    run.add_argument("--cases", type=integer_at_least(1), metavar="N", help="random draws per grid point (default 100)")
    run.add_argument("--vary", action="append", default=[], metavar="NAME=LOW:HIGH",
                     help="vary NAME uniformly on [LOW, HIGH] in SI units (repeatable; see --list-parameters)")
    run.add_argument("--duration", type=finite_positive, metavar="S", help="run length, s (default: the scenario's)")
    run.add_argument("--seed", type=integer_at_least(0), metavar="N", help="campaign seed (default 0)")
    run.add_argument("--workers", type=integer_at_least(1), metavar="N", help="LocalCluster worker processes (default: one per core)")
    run.add_argument("--scheduler", metavar="ADDRESS", help="use a running Dask scheduler (tcp://host:port)")
    run.add_argument("--out", metavar="FILE.parquet", help="result file")
    run.add_argument("--resume", action="store_true", help="skip the cases already in --out")
    run.add_argument("--list-parameters", action="store_true", help="list what can be varied and exit")
    add_output_options(run, plot=False)
    run.set_defaults(func=_run)

    report = actions.add_parser("report", help="percentiles, worst cases, sensitivities, figures")
    report.add_argument("file", metavar="FILE", help="result file of campaign run")
    report.add_argument("--plot", metavar="DIR", help="write distributions.png and sensitivity.png to DIR")
    add_output_options(report, plot=False)
    report.set_defaults(func=_report)

    rerun = actions.add_parser("rerun", help="run one case again and compare it with its row")
    rerun.add_argument("file", metavar="FILE", help="result file of campaign run")
    rerun.add_argument("case", type=integer_at_least(0), metavar="CASE", help="case number")
    add_output_options(rerun, plot=False)
    rerun.set_defaults(func=_rerun)


def _list_parameters(args: argparse.Namespace) -> int:
    rows = [{"name": v.name, "unit": v.unit, "description": v.description,
             "per_cylinder": v.per_cylinder is not None,
             "allowed": [v.low, v.high if math.isfinite(v.high) else None]} for v in VARIABLES.values()]
    width = max(len(r["name"]) for r in rows)
    text = "\n".join(
        f"{r['name']:<{width}}  {r['unit']:<6}  {r['description']}" + ("  [per cylinder]" if r["per_cylinder"] else "")
        for r in rows
    )
    emit(args, {"parameters": rows}, text)
    return 0


def _run(args: argparse.Namespace) -> int:
    from msplab.campaign import spec as specs
    from msplab.campaign.execute import run_campaign

    if args.list_parameters:
        return _list_parameters(args)
    if args.out is None:
        raise CliError("campaign run: --out FILE.parquet is required")
    if args.workers is not None and args.scheduler is not None:
        raise CliError("campaign run: --workers sizes the LocalCluster; an existing --scheduler brings its own workers")
    try:
        base = specs.from_toml(args.spec) if args.spec else None
        controllers = [c.strip() for c in args.controller.split(",")] if args.controller else None
        spec = specs.from_flags(base, args.scenario, controllers, args.cases, args.vary, args.duration, args.seed)
        summary = run_campaign(spec, Path(args.out), args.workers, args.scheduler, args.resume, show_progress(args))
    except (CampaignError, ScenarioError, ControllerError) as err:
        raise CliError(str(err)) from None
    text = (f"{summary['run']} cases run ({summary['skipped']} already in the file), {summary['failed']} with a "
            f"failed controller; {summary['rows']} rows in {summary['out']}; {summary['wall_s']:.1f} s"
            + (f", {summary['cases_per_s']:.2f} cases/s on {summary['workers']} workers" if summary["cases_per_s"] else ""))
    emit(args, summary, text)
    return 0


def _report(args: argparse.Namespace) -> int:
    from msplab.campaign import report
    from msplab.campaign.results import read

    try:
        table, spec = read(args.file)
    except CampaignError as err:
        raise CliError(str(err)) from None
    result = report.summarise(table, spec)
    if args.plot:
        result["figures"] = [str(p) for p in report.plot(table, spec, result, args.plot)]
    emit(args, result, report.text(result))
    return 0


def _rerun(args: argparse.Namespace) -> int:
    from msplab.campaign.execute import rerun

    try:
        result = rerun(args.file, args.case)
    except CampaignError as err:
        raise CliError(str(err)) from None
    lines = [f"case {result['case']} (seed {result['seed']}, {result['scenario']}): "
             + ("same numbers as the file" if result["same"] else f"{len(result['differences'])} columns DIFFER")]
    lines += [f"  {name}: file {d['file']!r}, rerun {d['rerun']!r}" for name, d in result["differences"].items()]
    emit(args, result, "\n".join(lines))
    return 0 if result["same"] else 1
