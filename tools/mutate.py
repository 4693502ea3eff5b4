"""Mutation testing of msplab's modules with mutmut 3, one module at a time.

``make mutate MODULES="hardware/firmware.py platform/slmc.py"`` (or ``python tools/mutate.py
MODULE ...``; no module: every target below) runs mutmut on each module with only the test
files that cover it, then prints the summary (killed, survived, timed out, % killed, per
module) and writes it to ``out/mutate/summary.json``. ``--summary`` prints the summary of
the last runs without running anything; ``--only GLOB ...`` (one module) runs just the mutants
whose names match, e.g. a changed function's, before a full run.

mutmut 3 reads its configuration only from ``[tool.mutmut]`` of the working directory's
``pyproject.toml`` and copies ``src/`` and ``tests/`` into a ``mutants/`` directory whose
``src`` it puts first on ``sys.path`` (removing ``./src``, which is where the editable
install points). So each module runs in its own directory ``out/mutate/<module>/``: links
to ``src/`` and ``tests/`` and a ``pyproject.toml`` made of the project's pytest settings,
its shared ``[tool.mutmut]`` settings and the module's ``only_mutate`` and test files.
Modules can be re-run (mutmut resumes) and their directories deleted at will.

The percentage counts timeouts as killed (a mutant that hangs the tests is caught) and
leaves out mutants that no test reaches (``no tests``) and those a stopped run did not get
to (``not run``), which are listed separately: the target is that every mutant is judged
and every survivor is killed by a test or listed in ``tests/EQUIVALENT_MUTANTS.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "mutate"


def _hardware(*rules: str) -> tuple[str, ...]:
    """The test files of a hardware module: its own rule tests, then the bus checker's runs.

    Left out to keep a module's run within the hour on two shared cores (each would be run
    for nearly every mutant): test_hw_interface.py's closed-loop runs (8 s) and the fault
    runs of test_hw_faults.py (20 s), which check the same rules end to end.
    """
    return (*rules, "tests/test_bus_safety.py")


TARGETS: dict[str, tuple[str, ...]] = {
    "hardware/firmware.py": _hardware("tests/test_firmware_rules.py"),
    "hardware/interface.py": _hardware("tests/test_interface_rules.py"),
    "hardware/loop.py": _hardware("tests/test_loop_rules.py"),
    "platform/slmc.py": ("tests/test_slmc.py",),
    "platform/platform_controller.py": ("tests/test_platform_controller.py",),
    "models/valve.py": ("tests/test_valve.py",),
    # the synthesis tests of test_ship.py (the readers' and the fig. 8.3 pipeline's do not judge it)
    "platform/ship_synth.py": (
        "tests/test_ship.py", "-k",
        "synthesis or jonswap or variance or response or quantisation or hs_measured or sea_ or particulars or synthesise",
    ),
    # the compiled sample and its cache (msplab.compiled) are the twin's own path
    "twin.py": ("tests/test_twin.py", "tests/test_twin_rules.py", "tests/test_twin_setup.py", "tests/test_compiled.py"),
    # identification/*: fast covering sets (seconds per mutant); the long fits stay in the suite.
    "identification/logs.py": ("tests/test_ident_logs.py", "tests/test_ident_mutation_logs.py"),
    "identification/experiments.py": ("tests/test_ident_mutation_experiments.py",),
    "identification/realdata.py": ("tests/test_ident_mutation_realdata.py",),
    "identification/idim.py": ("tests/test_ident_mutation_realdata.py",),
    "identification/openloop.py": ("tests/test_ident_mutation_openloop.py",),
    "identification/load.py": ("tests/test_ident_mutation_load.py",),
    # with one four-state fit that stalls (the stop status, the covariance of a vector z_0)
    # and the Hessian switch's cycle rule and wiring (its heavy 60 s fit is deselected)
    "identification/fitting.py": (
        "tests/test_ident_mutation_fitting.py", "tests/test_ident_fits.py::test_stalled_objective_stops_the_fit",
        "tests/test_ident_mutation_nonlinear.py::test_recovers_the_twin_within_its_errors",
        "tests/test_ident_hessian_switch.py",
    ),
    "identification/startup.py": ("tests/test_ident_mutation_startup.py",),
    # with unit_response against scipy.signal's step response (distinct, double and triple poles)
    "identification/steps.py": (
        "tests/test_ident_mutation_steps.py",
        "tests/test_ident_steps.py::test_unit_response_is_the_step_response_of_its_transfer_function",
    ),
    "identification/linearfit.py": ("tests/test_ident_mutation_linearfit.py",),
    "identification/pipeline.py": ("tests/test_ident_mutation_pipeline.py",),
    "identification/steady.py": ("tests/test_ident_steady.py",),
    # with the check that the fit hands shooting_fit its Hessian and tolerance (one 3 s fit)
    "identification/nonlinear.py": (
        "tests/test_ident_mutation_nonlinear.py", "tests/test_ident_residual_correlation.py",
        "tests/test_ident_hessian_switch.py::test_the_nonlinear_fit_uses_the_switch_and_its_tolerance",
    ),
}
"""Module (under ``src/msplab``) -> the test files that cover it (pytest arguments)."""

SETTINGS: dict[str, dict] = {
    # The twin keeps the sample Functions it built (twin._SAMPLES). mutmut's default "fork"
    # forks every mutant from the process that ran the clean tests, whose memo holds the
    # unmutated Functions, so a mutant of the model's construction would never be built.
    # The fork server forks mutants from a process that only collected the tests.
    "twin.py": {"process_isolation": "forkserver"},
}
"""Module -> ``[tool.mutmut]`` settings of its own, over the shared ones."""

STATUSES = ("killed", "survived", "timeout", "no_tests", "suspicious", "skipped", "segfault", "not_checked")
"""mutmut's verdicts as written to ``mutmut-cicd-stats.json``."""


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML here")


def _table(name: str, values: dict) -> str:
    return f"[{name}]\n" + "".join(f"{key} = {_toml_value(v)}\n" for key, v in values.items())


def rundir(module: str) -> Path:
    """The directory of ``module``'s runs, ``out/mutate/<module>``."""
    return OUT / module.replace("/", "__").removesuffix(".py")


def workdir(module: str) -> Path:
    """The run directory of ``module`` (created with its links and pyproject.toml)."""
    if module not in TARGETS:
        raise SystemExit(f"mutate: unknown module {module!r}; allowed: {', '.join(TARGETS)}")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    pytest_options = dict(project["tool"]["pytest"]["ini_options"])
    mutmut = dict(project["tool"]["mutmut"])
    mutmut["only_mutate"] = [f"src/msplab/{module}"]
    mutmut["pytest_add_cli_args_test_selection"] = list(TARGETS[module])
    mutmut.update(SETTINGS.get(module, {}))
    where = rundir(module)
    where.mkdir(parents=True, exist_ok=True)
    for name in ("src", "tests"):
        link = where / name
        if not link.exists():
            link.symlink_to(ROOT / name)
    (where / "pyproject.toml").write_text(_table("tool.pytest.ini_options", pytest_options) + "\n" + _table("tool.mutmut", mutmut))
    return where


def run(module: str, max_children: int, only: tuple[str, ...] = ()) -> None:
    """Run mutmut on ``module`` in its directory (niced: the machine is shared).

    ``only``: mutmut's mutant-name globs (e.g. ``msplab.identification.fitting.x_shooting_fit*``)
    to run just those mutants; the others keep their last verdicts or stay not run.
    """
    where = workdir(module)
    mutmut = Path(sys.executable).parent / "mutmut"
    # compiled CasADi libraries of the mutants (msplab.compiled) kept in the run directory
    env = {**os.environ, "MPLBACKEND": "Agg", "MSPLAB_CACHE": str(where / "casadi-cache")}
    print(f"mutate: mutmut on {module} with {' '.join(TARGETS[module])} (log: {where / 'mutmut.log'})", flush=True)
    with open(where / "mutmut.log", "w") as log:
        subprocess.run(
            ["nice", "-n", "15", str(mutmut), "run", "--max-children", str(max_children), *only],
            cwd=where, env=env, stdout=log, stderr=subprocess.STDOUT, check=False,
        )


def summary(module: str) -> dict | None:
    """``{status: count, ..., "percent_killed": ...}`` of the last run on ``module`` (None: never run)."""
    where = rundir(module)
    if not (where / "mutants").is_dir():
        return None
    mutmut = Path(sys.executable).parent / "mutmut"
    subprocess.run([str(mutmut), "export-cicd-stats"], cwd=where, check=True, capture_output=True)
    stats = json.loads((where / "mutants" / "mutmut-cicd-stats.json").read_text())
    counts = {status: int(stats.get(status, 0)) for status in STATUSES}
    judged = counts["killed"] + counts["timeout"] + counts["survived"] + counts["suspicious"]
    counts["total"] = int(stats.get("total", sum(counts.values())))
    counts["not_checked"] = counts["total"] - sum(counts[s] for s in STATUSES if s != "not_checked")
    counts["percent_killed"] = round(100.0 * (counts["killed"] + counts["timeout"]) / judged, 1) if judged else None
    survivors = subprocess.run([str(mutmut), "results"], cwd=where, check=True, capture_output=True, text=True).stdout
    counts["not_killed"] = [line.strip() for line in survivors.splitlines() if line.strip()]
    return counts


def check(module: str, names: list[str], pytest_args: list[str]) -> int:
    """Run the module's current test files (or ``pytest_args``) against named mutants of its last run.

    For tests written after a run to kill its survivors: each mutant is activated as mutmut
    does (``MUTANT_UNDER_TEST``, the run's mutated copy of ``src`` first on the path) and the
    tests run without mutmut, so the run's verdicts stay as measured. The tests are run on
    the run's unmutated copy first: a test that fails there proves nothing about a mutant.

    Returns
    -------
    int
        0 if every named mutant is killed, 1 if one survives or the unmutated copy fails, 2 if
        a name is not a mutant of the last run (nothing is run).
    """
    where = rundir(module)
    if not (where / "mutants" / "src").is_dir():
        print(f"mutate: {module} was never run (no {where / 'mutants'})", file=sys.stderr)
        return 1
    known = {key for meta in (where / "mutants").rglob("*.meta") for key in json.loads(meta.read_text())["exit_code_by_key"]}
    unknown = [name for name in names if name not in known]
    if unknown:
        print(f"mutate: not mutants of {module}'s last run: {', '.join(unknown)} (names are in full, "
              f"as `mutmut results` prints them, e.g. {min(known, default='none')})", file=sys.stderr)
        return 2
    env = {**os.environ, "MPLBACKEND": "Agg", "MSPLAB_CACHE": str(where / "casadi-cache"),
           "PYTHONPATH": str(where / "mutants" / "src")}
    command = ["nice", "-n", "15", sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
               *(pytest_args or TARGETS[module])]
    status = 0
    for name in ["", *names]:
        result = subprocess.run(command, cwd=ROOT, env={**env, "MUTANT_UNDER_TEST": name}, capture_output=True, text=True)
        if not name:
            if result.returncode != 0:
                print(f"mutate: the tests fail on {module}'s unmutated copy:\n{result.stdout[-2000:]}", file=sys.stderr)
                return 1
            continue
        verdict = {0: "survived", 1: "killed"}.get(result.returncode, f"pytest exit {result.returncode}")
        status |= verdict != "killed"
        print(f"{name}: {verdict}", flush=True)
    return status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help=f"modules under src/msplab (default: all of {', '.join(TARGETS)})")
    parser.add_argument("--summary", action="store_true", help="only print the summary of the last runs")
    parser.add_argument("--max-children", type=int, default=2, help="parallel mutant runs (default 2)")
    parser.add_argument("--check", nargs="+", metavar="MUTANT",
                        help="run the current tests of the one module given against these mutants of its last run")
    parser.add_argument("--only", nargs="+", default=[], metavar="GLOB",
                        help="run only the mutants whose names match these globs (with one module)")
    parser.add_argument("--pytest-args", default="",
                        help="pytest arguments of --check instead of the module's test files (one string)")
    args = parser.parse_args(argv)
    if args.check:
        if len(args.modules) != 1 or args.modules[0] not in TARGETS:
            print(f"mutate: --check takes one module of: {', '.join(TARGETS)}", file=sys.stderr)
            return 2
        return check(args.modules[0], args.check, shlex.split(args.pytest_args))
    modules = args.modules or list(TARGETS)
    for module in modules:
        if module not in TARGETS:
            print(f"mutate: unknown module {module!r}; allowed: {', '.join(TARGETS)}", file=sys.stderr)
            return 2
    if args.only and len(modules) != 1:
        print("mutate: --only takes one module (the globs name its mutants)", file=sys.stderr)
        return 2
    if not args.summary:
        for module in modules:
            run(module, args.max_children, tuple(args.only))
    table = {module: summary(module) for module in modules}
    print(f"{'module':34s} {'killed':>7s} {'survived':>8s} {'timeout':>7s} {'no tests':>8s} {'not run':>7s} {'% killed':>8s}")
    for module, counts in table.items():
        if counts is None:
            print(f"{module:34s} {'(not run)':>7s}")
            continue
        pct = "-" if counts["percent_killed"] is None else f"{counts['percent_killed']:.1f}"
        print(
            f"{module:34s} {counts['killed']:7d} {counts['survived']:8d} {counts['timeout']:7d} "
            f"{counts['no_tests']:8d} {counts['not_checked']:7d} {pct:>8s}"
        )
    OUT.mkdir(parents=True, exist_ok=True)
    previous = json.loads((OUT / "summary.json").read_text()) if (OUT / "summary.json").exists() else {}
    previous.update({m: c for m, c in table.items() if c is not None})
    (OUT / "summary.json").write_text(json.dumps(previous, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
