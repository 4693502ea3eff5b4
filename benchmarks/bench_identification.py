"""Identification speed: the linear fit and the nonlinear fit of a 60 s twin log, and the whole
``auto`` pipeline on 60 s logs (target: under 60 s on this 2-core machine; the nonlinear stage
never runs past its budget). Prints wall times, iterations and whether each target was met.

Logs: the twin far from the thesis preset (random control input), the foreign LuGre rig of
``tests/plants.py`` (a random control input through its ramp offsets, as the thesis's 5.2.3),
and the issue's step log (28 steps held 0.4-1 s, about 38 s) of both foreign rigs with their
offsets given, on which the nonlinear stage fits the first two thirds.

The machine is shared: each figure is printed with the process time beside the wall time and
the 1-minute load average at its end (a wall time under a load of 2 is this 2-core machine's
own; above it, the process time is the figure to compare). The nonlinear fit's earlier form
(one node per sample, rootfinder inside) is not kept, so there is no baseline ratio here: its
figures are in ``msplab.identification.nonlinear``'s docstring and the README.

BLAS threads: IPOPT's MUMPS calls CasADi's own OpenBLAS (``libcasadi-tp-openblas``, loaded with
the IPOPT plugin), which starts one thread per core unless ``OPENBLAS_NUM_THREADS`` says
otherwise when it loads. On these sparse factorisations a second thread only spins: on the
quiet machine the far twin's pipeline took 264.9 s of process time for 139.6 s of wall time
with two threads and 131.1 s for 131.2 s with one (the lead's run before the Hessian switch),
and the thread count changes the rounding, so the iterates (59 against 85 iterations on the
far twin, objectives 83404.70 and 83407.14, the estimates alike to 0.01 standard error).
This benchmark therefore runs with one BLAS thread unless ``OPENBLAS_NUM_THREADS`` is set, and
prints the count; a user of ``msplab identify`` on a small machine sets it the same way.

Run: ``.venv/bin/python benchmarks/bench_identification.py [--nonlinear-seconds S] [--auto-only]``.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy and CasADi load their BLAS

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from msplab import twin  # noqa: E402
from msplab.identification import experiments, linearfit, nonlinear, pipeline  # noqa: E402
from msplab.models.parameters import preset  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import plants  # noqa: E402

AUTO_TARGET = 60.0
"""Wall time of the auto pipeline on a 60 s log, s."""
SUBSTEPS = 2
"""Implicit-Euler steps per sample of the nonlinear stage here (the pipeline's option)."""


def _timed(fun, *args, **kwargs):
    """(result, wall s, process s, a line with both and the load average)."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fun(*args, **kwargs)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return out, wall, (
        f"{wall:.1f} s wall, {cpu:.1f} s process, load {os.getloadavg()[0]:.1f}, "
        f"BLAS threads {os.environ['OPENBLAS_NUM_THREADS']}"
    )


def _switch(gauss_newton: int) -> str:
    """How a start's Hessians ran (``fitting.shooting_fit(hessian="switch")``)."""
    return f"{gauss_newton} Gauss-Newton, then exact" if gauss_newton else "Gauss-Newton only"


def _auto(name: str, log, prior, stroke: float, seconds: float, supply: float, offsets=None) -> None:
    """Run the auto pipeline on ``log`` and print its figures; ``supply`` is the rig's true supply, Pa;
    ``offsets`` (V_hi, V_low) V as from a ramp log, or None."""
    result, total, timing = _timed(
        pipeline.identify, log, prior, stroke=stroke, substeps=SUBSTEPS, nonlinear_seconds=seconds, offsets=offsets
    )
    stages = ", ".join(
        f"{r.method} {r.solve_time:.1f} s ({r.iterations} it, validation "
        f"{r.fit_percent_validation if r.fit_percent_validation is not None else float('nan'):.1f} %)"
        for r in result.stages
    )
    verdict = "met" if total < AUTO_TARGET else "NOT met"
    nl = [r for r in result.stages if r.method == "nonlinear"]
    within = all(r.solve_time <= r.extra["budget_s"] + 5.0 for r in nl)
    budgets = ", ".join(
        f"budget {r.extra['budget_s']:g} s, status {r.status}, supply {r.extra['supply']}"
        + (f" {r.estimates[nonlinear.SUPPLY] / 1e5:.3f} bar against {supply / 1e5:g}" if nonlinear.SUPPLY in r.estimates else "")
        + "; starts " + ", ".join(f"{t['status']} {t['iterations']} it ({_switch(t['gauss_newton_iterations_before_exact'])})"
                                  for t in r.extra["starts"])
        for r in nl
    )
    window = "the first two thirds" if result.stages[0].method == "step" else f"{seconds:g} s"
    print(f"auto pipeline on {name}, nonlinear window {window}: {timing} [{stages}]; identified: {result.identified}; "
          f"target < {AUTO_TARGET:g} s {verdict}; nonlinear stage within its printed budget "
          f"({budgets}): {within}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--nonlinear-seconds", type=float, default=pipeline.NONLINEAR_SECONDS,
                        help="window the auto pipeline's nonlinear stage fits, s (default %(default)s)")
    parser.add_argument("--auto-only", action="store_true", help="skip the single linear and nonlinear fits")
    args = parser.parse_args()
    seconds = args.nonlinear_seconds
    thesis = preset("thesis")
    a = thesis.actuator
    far = dataclasses.replace(thesis, actuator=dataclasses.replace(
        a, mass_piston=1.3 * a.mass_piston, F_static=1.5 * a.F_static, F_coulomb=1.5 * a.F_coulomb,
        beta=1.5 * a.beta, P_supply=600000.0))
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=1), 1000.0, seed=2)
    log, _, timing = _timed(experiments.run, experiments.random_control(60.0, 0.59, 0.78, seed=3), plant)
    print(f"60 s log on the twin: {timing}")
    for name, fit in () if args.auto_only else (("linear", linearfit.fit_linear), ("nonlinear", nonlinear.fit_nonlinear)):
        report, _, timing = _timed(fit, log, thesis)
        print(
            f"{name:>9} fit of 60 s (40 s fitted): {timing}, {report.solve_time:.2f} s in IPOPT, "
            f"{report.iterations} iterations, fit {report.fit_percent:.1f} %, "
            f"validation {report.fit_percent_validation:.1f} %"
        )
    _auto("the far twin (60 s, pressures logged)", log, thesis, a.stroke, seconds, far.actuator.P_supply)
    rig = plants.ForeignPlant(plants.SMALL, noise_std=1e-4, seed=1)
    V_hi, V_low = plants.key_offsets(rig)
    foreign = experiments.run(
        experiments.random_control(60.0, V_hi, V_low, amplitude=0.6, seed=5, stroke=rig.stroke), rig, stroke=rig.stroke
    )
    _auto("the foreign LuGre rig (60 s, position only)", foreign, plants.user_prior(plants.SMALL, thesis), rig.stroke, seconds,
          plants.SMALL.supply)
    for spec in (plants.SMALL, plants.HEAVY):
        rig = plants.ForeignPlant(spec, noise_std=1e-4, seed=1)
        steps = experiments.run(experiments.steps(seed=3, stroke=spec.stroke), rig, stroke=spec.stroke, margin=0.1)
        _auto(f"the {spec.name} step log ({steps.t[-1]:.0f} s, key offsets given)", steps, plants.user_prior(spec, thesis),
              spec.stroke, seconds, spec.supply, offsets=plants.key_offsets(plants.ForeignPlant(spec)))


if __name__ == "__main__":
    main()
