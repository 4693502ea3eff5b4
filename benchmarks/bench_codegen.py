"""Speed of the generated C controllers against the Python ones (prints figures, ratios from one run).

Per controller step, median and 99th percentile over a closed-loop record (the Python SLMC
on the twin along a 1.2 rad/s sine): the Python ``SLMC.step``; the CasADi Function and the
compiled library (``casadi.external``) stepped from Python (:class:`msplab.codegen.GeneratedSLMC`);
and the C call alone inside the generated example loop, double and float (its own
``clock_gettime`` figures: what a node pays). Also the gcc build time and the source size.

    .venv/bin/python benchmarks/bench_codegen.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from msplab import twin
from msplab.codegen import GeneratedSLMC, build, load_function, run_program, slmc_function, write_slmc_package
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


def main() -> None:
    """Print the figures."""
    settings = SLMC.from_params("thesis").settings
    t = np.arange(60_000) * 0.01
    reference = 0.6 + 0.3 * np.sin(1.2 * t)
    loop = run(SLMC(settings), twin.single("thesis"), reference)
    rows = np.column_stack([loop.y[:, 0], reference])
    figures: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        packages = {}
        for precision in ("double", "float"):
            package = write_slmc_package(settings, Path(tmp) / precision, precision)
            seconds = build(package)
            packages[precision] = package
            print(f"SLMC {precision:6s}: {package.files()[package.name + '.c']} bytes of C, gcc -O2 build {seconds:.2f} s")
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
    base = figures["Python SLMC.step"][0]
    print(f"SLMC step over {len(rows)} samples of a closed loop (median, p99; speed-up of the median over Python):")
    for name, (median, p99) in figures.items():
        print(f"  {name:36s} {median / 1e3:9.3f} us  {p99 / 1e3:9.3f} us   x{base / median:8.1f}")


if __name__ == "__main__":
    main()
