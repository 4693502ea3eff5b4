"""Speed of the generated C controllers against the Python ones (prints figures, ratios from one run).

Per step, median and 99th percentile over closed-loop records on the twin (1.2 rad/s sine):

- SLMC: the Python ``SLMC.step``; the CasADi Function and the compiled library
  (``casadi.external``) stepped from Python (:class:`msplab.codegen.GeneratedSLMC`); the C
  call alone inside the generated example loop, double and float (its own ``clock_gettime``
  figures: what a node pays).
- MPC (horizon ``--horizon``, default 20): the QP solve from Python (``casadi.qpsol``, as
  :class:`~msplab.mpc.linear_mpc.LinearMPC` times it) against the generated ``mpc_step`` in C:
  daqp in double (casadi's library) and in float (the rescaled QP, DAQP compiled in single
  precision), qrqp in double; each C build's largest |u_valve - Python| is printed beside it.
  Target (issue 9): C step p99 under 0.5 ms at horizon 20 or more, double and float.
- EKF: the Python ``EKF.step`` (filterpy) against the generated ``ekf_step``, double and
  float. Target: under 100 us.

Also each package's source size and gcc -O2 build time.

    .venv/bin/python benchmarks/bench_codegen.py [--horizon 20] [--duration 60]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from msplab import twin
from msplab.codegen import GeneratedSLMC, build, load_function, run_program, slmc_function, write_slmc_package
from msplab.codegen.mpc import record_mpc_loop, write_ekf_package, write_mpc_package
from msplab.mpc.observer import EKF
from msplab.platform import make_controller
from msplab.platform.loop import run
from msplab.platform.slmc import SLMC


def python_step_ns(controller, rows: np.ndarray) -> np.ndarray:
    """Wall time of each ``controller.step`` along ``rows`` (y, r0), ns."""
    controller.reset()
    out = np.empty(len(rows))
    clock = time.perf_counter_ns
    for k, (y, r) in enumerate(rows.tolist()):
        start = clock()
        controller.step(k * 0.01, y, [r])
        out[k] = clock() - start
    return out


def _built(package, what: str):
    seconds = build(package)
    print(f"{what:22s} {package.files()[package.name + '.c']:8d} bytes of C, gcc -O2 build {seconds:5.2f} s")
    return package


def _table(title: str, figures: dict[str, tuple[float, float]], base: str) -> None:
    print(f"{title} (median, p99; speed-up of the median over {base}):")
    for name, (median, p99) in figures.items():
        print(f"  {name:36s} {median / 1e3:9.3f} us  {p99 / 1e3:9.3f} us   x{figures[base][0] / median:8.1f}")


def mpc_and_ekf(horizon: int, duration: float, tmp: Path) -> None:
    """MPC and EKF figures (module docstring)."""
    t = np.arange(int(duration / 0.01)) * 0.01
    reference = 0.6 + 0.3 * np.sin(1.2 * t)
    figures: dict[str, tuple[float, float]] = {}
    c_p99, agreement = {}, {}
    record = None
    for solver, precision in (("daqp", "double"), ("daqp", "float"), ("qrqp", "double")):
        mpc = make_controller("mpc", "thesis", horizon=horizon, solver=solver, reference_monitoring=False,
                              deadline=float("inf"))
        record = record_mpc_loop(mpc, "thesis", reference)
        ns = np.asarray(mpc.solve_times) * 1e9
        figures[f"QP solve from Python ({solver})"] = (float(np.median(ns)), float(np.percentile(ns, 99)))
        name = f"{solver} {precision}"
        package = _built(write_mpc_package(mpc, tmp / f"mpc-{solver}-{precision}", precision),
                         f"mpc_step {name} N={horizon}")
        out, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
        figures[f"mpc_step in C ({name})"] = (timing["median_ns"], timing["p99_ns"])
        c_p99[name] = timing["p99_ns"] / 1e6
        agreement[name] = float(np.max(np.abs(out[record.solved, 0] - record.u_valve[record.solved])))
        if timing["failures"]:
            print(f"  mpc_step {name}: {timing['failures']} of {timing['calls']} C solves FAILED")
    _table(f"MPC step over {len(t)} samples, horizon {horizon}", figures, "QP solve from Python (daqp)")
    for name, ms in c_p99.items():
        print(f"  C mpc_step ({name}) p99 {ms:.3f} ms (target < 0.5 ms at N >= 20: "
              f"{'met' if ms < 0.5 and horizon >= 20 else 'NOT met'}); max |u_valve - Python| {agreement[name]:.2e} V")
    ekf = EKF(mpc.observer.model)
    ekf.step(record.y[0], record.u_prev[0])
    clock = time.perf_counter_ns
    ns = np.empty(len(record.y) - 1)
    for k, (y, u) in enumerate(zip(record.y[1:].tolist(), record.u_prev[1:].tolist())):
        start = clock()
        ekf.step(y, u)
        ns[k] = clock() - start
    ekf_figures = {"EKF.step (filterpy)": (float(np.median(ns)), float(np.percentile(ns, 99)))}
    for precision in ("double", "float"):
        ekf = EKF(mpc.observer.model)
        ekf.step(record.y[0], record.u_prev[0])
        package = _built(write_ekf_package(ekf, tmp / f"ekf-{precision}", precision), f"ekf_step {precision}")
        _, timing = run_program(package, np.column_stack([record.u_prev[1:], record.y[1:]]))
        ekf_figures[f"ekf_step in C ({precision})"] = (timing["median_ns"], timing["p99_ns"])
    _table("EKF step", ekf_figures, "EKF.step (filterpy)")
    for precision in ("double", "float"):
        median, p99 = (v / 1e3 for v in ekf_figures[f"ekf_step in C ({precision})"])
        print(f"  C ekf_step ({precision}) median {median:.3f} us, p99 {p99:.3f} us "
              f"(target < 100 us: {'met' if p99 < 100 else 'NOT met'} at p99)")


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=20, help="MPC horizon, samples (default 20)")
    parser.add_argument("--duration", type=float, default=60.0, help="closed-loop record of the MPC, s (default 60)")
    args = parser.parse_args()
    settings = SLMC.from_params("thesis").settings
    t = np.arange(60_000) * 0.01
    reference = 0.6 + 0.3 * np.sin(1.2 * t)
    loop = run(SLMC(settings), twin.single("thesis"), reference)
    rows = np.column_stack([loop.y[:, 0], reference])
    figures: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        packages = {precision: _built(write_slmc_package(settings, Path(tmp) / precision, precision), f"slmc_step {precision}")
                    for precision in ("double", "float")}
        steppers = {
            "Python SLMC.step": SLMC(settings),
            "CasADi Function from Python": GeneratedSLMC(slmc_function(settings), settings),
            "compiled library from Python": GeneratedSLMC(load_function(packages["double"]), settings),
        }
        for name, controller in steppers.items():
            ns = python_step_ns(controller, rows)
            figures[name] = (float(np.median(ns)), float(np.percentile(ns, 99)))
        for precision, package in packages.items():
            _, timing = run_program(package, rows)
            figures[f"C call ({precision}) in the example loop"] = (timing["median_ns"], timing["p99_ns"])
        _table(f"SLMC step over {len(rows)} samples", figures, "Python SLMC.step")
        mpc_and_ekf(args.horizon, args.duration, Path(tmp))


if __name__ == "__main__":
    main()
