"""What the EKF step's 99th percentile is made of (issue 9: "EKF step under 100 us").

``--steps`` steps (default 100 000) of :class:`msplab.mpc.observer.EKF` (filterpy's
ExtendedKalmanFilter, the CasADi model evaluated into bound arrays) on the mid-stroke
linear model, fed a quantised 1.2 rad/s sine and a control, each step timed by
``perf_counter_ns`` (wall) and ``thread_time_ns`` (CPU time of this thread), with
``getrusage(RUSAGE_THREAD)`` around it to see whether the thread was switched out during
the step, and ``gc.callbacks`` counting the collector's runs inside the steps. Printed:
wall and CPU median, p99 and p99.9; the same for the steps no context switch
interrupted; the collections per generation and their time; and, for comparison, the
floor of filterpy's own ``predict`` + ``update`` with free callbacks (constant Jacobians,
no model evaluation). Run with the collector on and, with ``--gc off``, disabled.

    nice -n 10 .venv/bin/python benchmarks/bench_ekf.py [--steps N] [--gc on|off] [--against REV]

``--against REV`` (a git revision of this repository) also loads that revision's
``msplab/mpc/observer.py`` and steps its EKF beside this one on the same inputs, in
alternating blocks of 500 steps in this one process, checking after every block that the
estimates and covariances are bitwise equal: prints both medians and p99s and their ratios.

The machine is shared: the load average is printed; the wall p99 under load is the
scheduler's (steps interrupted by a switch), the CPU time of the uninterrupted steps is
the step's own.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from msplab.models.linear import linear_model
from msplab.models.parameters import resolve
from msplab.mpc.observer import EKF, linear_observer_model
from msplab.twin import ENCODER_STEP


class _Collections:
    """gc.callbacks hook: (generation, ns) of every collection while ``active``."""

    def __init__(self) -> None:
        self.active, self.runs, self._start = False, [], 0

    def __call__(self, phase: str, info: dict) -> None:
        if not self.active:
            return
        if phase == "start":
            self._start = time.perf_counter_ns()
        else:
            self.runs.append((info["generation"], time.perf_counter_ns() - self._start))


def _timed(step, n: int, collections: _Collections) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wall us, CPU us, switched out) of ``step(i)`` for i in 1..n-1."""
    wall, cpu, switched = np.empty(n - 1), np.empty(n - 1), np.empty(n - 1, bool)
    pc, tt, usage, thread = time.perf_counter_ns, time.thread_time_ns, resource.getrusage, resource.RUSAGE_THREAD
    collections.active = True
    for i in range(1, n):
        before = usage(thread)
        w, c = pc(), tt()
        step(i)
        c, w = tt() - c, pc() - w
        after = usage(thread)
        wall[i - 1], cpu[i - 1] = w / 1e3, c / 1e3
        switched[i - 1] = after.ru_nivcsw + after.ru_nvcsw != before.ru_nivcsw + before.ru_nvcsw
    collections.active = False
    return wall, cpu, switched


def _observer_at(revision: str):
    """The module ``msplab.mpc.observer`` as it is at git ``revision`` of this repository."""
    root = Path(__file__).resolve().parents[1]
    try:
        source = subprocess.run(["git", "show", f"{revision}:src/msplab/mpc/observer.py"], cwd=root,
                                capture_output=True, text=True, check=True).stdout
    except subprocess.CalledProcessError as err:
        sys.exit(f"--against {revision}: git cannot show src/msplab/mpc/observer.py there: {err.stderr.strip()}")
    path = Path(tempfile.mkdtemp()) / "observer_then.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("observer_then", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _against(revision: str, y: np.ndarray, u: np.ndarray) -> None:
    """This EKF against ``revision``'s, interleaved on the same inputs (module docstring)."""
    then = _observer_at(revision)
    model = linear_model(resolve("thesis").linear)
    ekfs = {"then": then.EKF(then.linear_observer_model(model)), "now": EKF(linear_observer_model(model))}
    times: dict[str, list[int]] = {"then": [], "now": []}
    for ekf in ekfs.values():
        ekf.step(y[0], 0.0)
    tt, block = time.thread_time_ns, 500
    for start in range(1, y.size, block):
        for name, ekf in ekfs.items():
            for i in range(start, min(start + block, y.size)):
                c = tt()
                ekf.step(y[i], u[i])
                times[name].append(tt() - c)
        if not (np.array_equal(ekfs["then"].z, ekfs["now"].z) and np.array_equal(ekfs["then"].P, ekfs["now"].P)):
            sys.exit(f"--against {revision}: the estimates differ after step {min(start + block, y.size) - 1}")
    (m0, p0), (m1, p1) = ((np.median(t) / 1e3, np.percentile(t, 99) / 1e3) for t in times.values())
    print(f"against {revision} (same inputs, alternating blocks, estimates bitwise equal), CPU: "
          f"then median {m0:.1f} p99 {p0:.1f} us, now median {m1:.1f} p99 {p1:.1f} us; "
          f"now/then median {m1 / m0:.3f}, p99 {p1 / p0:.3f}")


def _line(label: str, a: np.ndarray) -> str:
    return f"{label} median {np.median(a):7.1f}  p99 {np.percentile(a, 99):8.1f}  p99.9 {np.percentile(a, 99.9):8.1f} us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="EKF steps (default 100000)")
    parser.add_argument("--gc", choices=("on", "off"), default="on", help="the collector during the steps (default on)")
    parser.add_argument("--against", metavar="REV", help="also step the EKF of this git revision beside this one")
    args = parser.parse_args()
    if args.steps < 1000:
        parser.error(f"--steps {args.steps}: at least 1000 for a 99.9th percentile")
    n = args.steps
    k = np.arange(n)
    y = np.round((0.6 + 0.2 * np.sin(0.012 * k)) / ENCODER_STEP) * ENCODER_STEP
    u = 0.5 * np.cos(0.012 * k)
    model = linear_observer_model(linear_model(resolve("thesis").linear))
    ekf = EKF(model)
    ekf.step(y[0], 0.0)

    # filterpy alone: the same filter with free callbacks (what no model evaluation costs)
    bare = ExtendedKalmanFilter(dim_x=model.n, dim_z=1)
    bare.Q, bare.R, bare.F = model.Q, np.atleast_2d(model.R), np.eye(model.n)
    bare.predict_x = lambda u=0.0: None
    H = np.eye(1, model.n)

    collections = _Collections()
    gc.callbacks.append(collections)
    if args.gc == "off":
        gc.disable()
    wall, cpu, switched = _timed(lambda i: ekf.step(y[i], u[i]), n, collections)
    runs = list(collections.runs)
    floor = _timed(lambda i: (bare.predict(u=u[i]), bare.update(np.array([[y[i]]]), lambda x: H, lambda x: x[:1])), min(n, 20_000), collections)[1]
    gc.enable()
    gc.callbacks.remove(collections)

    print(f"{n} EKF steps, collector {args.gc}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(_line("  wall               ", wall))
    print(_line("  CPU                ", cpu))
    clean = ~switched
    print(f"  {int(switched.sum())} steps switched out during the step; the other {int(clean.sum())}:")
    print(_line("  wall, not switched ", wall[clean]))
    print(_line("  CPU, not switched  ", cpu[clean]))
    for g in range(3):
        times = [ns / 1e3 for gen, ns in runs if gen == g]
        print(f"  gc generation {g}: {len(times)} collections" + (f", median {np.median(times):.0f} us, max {max(times):.0f} us" if times else ""))
    print(_line("  filterpy predict+update alone (free callbacks), CPU", floor))
    if args.against:
        _against(args.against, y, u)


if __name__ == "__main__":
    main()
