"""Speed of the digital twin: 600 s (the thesis's 10-minute log) at 100 Hz.

Prints the real-time factor (simulated seconds per wall-clock second) of one actuator on
a constant supply and of the platform's three on the shared line, compiled to C (the
default, :mod:`msplab.compiled`) and on CasADi's virtual machine (``compiled=False``, the
path before issue 12) in the same run, and their ratio; also the time of one closed-loop
``Twin.step`` each way, and the largest difference of the two paths' positions.
Targets (issue 12): compiled >= 500 (one actuator) and >= 150 (three) on this 2-core
machine; the VM path's issue-2 targets (>= 200, >= 60) are printed as they were.

Run: .venv/bin/python benchmarks/bench_twin.py [--duration S]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from msplab import compiled, twin


def random_valve(n_samples: int, n: int, seed: int = 0) -> np.ndarray:
    """Random +-1 V valve steps about 5 V, held 0.5 s (the validation input of 5.1.4)."""
    rng = np.random.default_rng(seed)
    steps = 5.0 + rng.uniform(-1.0, 1.0, (n_samples // 50 + 1, n))
    return np.repeat(steps, 50, axis=0)[:n_samples]


def measure(tw: twin.Twin, u: np.ndarray, duration: float) -> tuple[float, np.ndarray]:
    """Real-time factor of one ``simulate`` call over ``duration`` s (build excluded), and its x."""
    tw.simulate(u[:10], 0.6)  # warm-up: touches the code paths
    start = time.perf_counter()
    run = tw.simulate(u, 0.6)
    return duration / (time.perf_counter() - start), run.x


def step_time(tw: twin.Twin, u: np.ndarray, n_steps: int = 3000) -> float:
    """Mean wall time of one ``Twin.step`` (the closed-loop path), us."""
    tw.reset(0.6)
    start = time.perf_counter()
    for k in range(n_steps):
        tw.step(u[k])
    return (time.perf_counter() - start) / n_steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds (default 600)")
    args = parser.parse_args()
    n_samples = int(round(args.duration / twin.SAMPLE_TIME))
    single = twin.single()
    h_ms = twin.SAMPLE_TIME / single.substeps * 1e3
    print(f"scheme: implicit Euler, CasADi rootfinder fast_newton, step h = {h_ms:g} ms "
          f"({single.substeps} substeps per 10 ms sample), lifted with mapaccum")
    print(f"compiled: {'yes, C compiler ' + str(compiled.c_compiler()) if single._compile else 'NO (virtual machine fallback)'}")
    for label, build, target, vm_target in (
        ("one actuator", twin.single, 500, 200),
        ("three actuators on the shared supply", twin.platform, 150, 60),
    ):
        fast, vm = build(), build(compiled=False)
        u = random_valve(n_samples, fast.n)
        rtf_vm, x_vm = measure(vm, u, args.duration)
        rtf_c, x_c = measure(fast, u, args.duration)
        print(f"{label}, {args.duration:g} s: real-time factor compiled {rtf_c:.0f} "
              f"(target >= {target}: {'met' if rtf_c >= target else 'NOT met'}), virtual machine {rtf_vm:.0f} "
              f"(issue-2 target >= {vm_target}: {'met' if rtf_vm >= vm_target else 'NOT met'}), "
              f"ratio {rtf_c / rtf_vm:.2f}; max |x_compiled - x_vm| = {np.max(np.abs(x_c - x_vm)):.1e} m")
        t_c, t_vm = step_time(fast, u), step_time(vm, u)
        print(f"  Twin.step: compiled {t_c:.0f} us, virtual machine {t_vm:.0f} us, ratio {t_vm / t_c:.2f} "
              f"(1-minute load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
