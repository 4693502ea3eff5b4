"""Forward kinematics speed: 60,000 samples (10 min at 100 Hz) in one CasADi call against a
per-sample scipy.optimize.fsolve loop on the same strokes, measured in the same run.

fsolve is timed on an evenly spaced subset (every 20th sample, 3,000 solves) and scaled to
60,000; both start from the thesis's first guess (7.23) and solve (7.18)-(7.20). Each side
is timed several times and the best run is compared (other load only ever slows a run down);
medians are printed too. The CasADi
figure is the default path for 60,000 samples (compiled to C when a C compiler is found;
the one-off compile is printed separately); the interpreted path is printed too. The first
call of a process is timed twice on a fresh cache directory: compiling (the first process
on a machine) and loading the cached library (every later process, issue 12).

Targets (issue 3): forward under 0.2 s and at least 50x faster than the fsolve loop.
Run: .venv/bin/python benchmarks/bench_kinematics.py
"""

from __future__ import annotations

import math
import os
import tempfile
import time

import numpy as np
from scipy.optimize import fsolve

from msplab import compiled
from msplab.models import kinematics
from msplab.models.parameters import preset

N = 60_000
SUBSET = 20
G = preset("thesis").geometry


def residual(x, P):
    """(7.18)-(7.20) as printed (cos(alpha) -> cos(pitch), H^2 -> h^2 in (7.20)); x = h, roll, pitch."""
    h, r, p = x
    s, c, sp, cp = math.sin(r), math.cos(r), math.sin(p), math.cos(p)
    common = G.L1**2 + G.L2**2 + h**2 - 2 * G.L1 * G.L2 * c + G.L3**2 * sp**2 * s**2
    return [
        common - 2 * G.L1 * G.L3 * c * sp * s + 2 * G.L2 * G.L3 * sp * s - 2 * h * G.L1 * s - P[0] ** 2,
        common + 2 * G.L1 * G.L3 * c * sp * s - 2 * G.L2 * G.L3 * sp * s + 2 * h * G.L1 * s - P[1] ** 2,
        G.L3**2 * cp**2 - 2 * G.L3 * G.L4 * cp + G.L4**2 + G.L3**2 * sp**2 * c**2 + 2 * h * G.L3 * sp * c + h**2 - P[2] ** 2,
    ]


def fsolve_loop(strokes: np.ndarray) -> np.ndarray:
    """(h, platform roll, platform pitch) per sample, shape (3, n), one fsolve call each."""
    out = np.empty_like(strokes)
    for k, stroke in enumerate(strokes.T):
        P = stroke + G.p0
        h0 = (P[0] + P[1]) / 2  # (7.23)
        x0 = [h0, math.asin((P[1] - P[0]) / (2 * G.L1)), math.asin((P[2] - h0) / G.L3)]
        out[:, k] = fsolve(residual, x0, args=(P,), xtol=1e-12)
    return out


def first_calls(strokes: np.ndarray) -> tuple[float, float]:
    """First ``forward`` of a process (s) on an empty cache (compiles), then on the filled one (loads)."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        old = os.environ.get(compiled.CACHE_ENV)
        os.environ[compiled.CACHE_ENV] = cache
        try:
            for _ in range(2):
                kinematics.forward_chunk_function.cache_clear()  # what a new process starts with
                kinematics.compiled_forward_chunk_function.cache_clear()
                t0 = time.perf_counter()
                kinematics.forward(*strokes)
                out.append(time.perf_counter() - t0)
        finally:
            if old is None:
                del os.environ[compiled.CACHE_ENV]
            else:
                os.environ[compiled.CACHE_ENV] = old
    kinematics.forward_chunk_function.cache_clear()
    kinematics.compiled_forward_chunk_function.cache_clear()
    return out[0], out[1]


def main() -> None:
    t = np.arange(N) / 100.0
    heave = kinematics.mid_heave() + 0.4 * np.sin(2 * np.pi * 0.11 * t)
    pitch = math.radians(10) * np.sin(2 * np.pi * 0.07 * t + 1)
    roll = math.radians(12) * np.sin(2 * np.pi * 0.13 * t + 2)
    strokes = np.vstack(kinematics.inverse(heave, pitch, roll))

    def timed(jit):
        t0 = time.perf_counter()
        kinematics.forward(*strokes, jit=jit)  # builds (and compiles) the CasADi functions once
        first = time.perf_counter() - t0
        runs = []
        for _ in range(7):
            t0 = time.perf_counter()
            shown = kinematics.forward(*strokes, jit=jit)
            runs.append(time.perf_counter() - t0)
        return first, runs, shown

    is_compiled = compiled.compiling_enabled()
    cold, cached = first_calls(strokes) if is_compiled else (float("nan"), float("nan"))
    first, runs, shown = timed(None)  # the default for 60,000 samples
    fast = min(runs)  # best of 7: the least disturbed by other load, as for fsolve below
    error = max(np.abs(shown.heave - heave).max(), np.abs(shown.pitch - pitch).max(), np.abs(shown.roll - roll).max())
    _, runs_vm, _ = timed(False)

    subset = strokes[:, ::SUBSET]
    slow_runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        slow_x = fsolve_loop(subset)
        slow_runs.append((time.perf_counter() - t0) * N / subset.shape[1])
    slow = min(slow_runs)
    h_fast = shown.heave[::SUBSET] + G.h0
    agree = np.abs(slow_x[0] - h_fast).max()

    mode = f"compiled to C (msplab.compiled), chunks of {kinematics.JIT_CHUNK}" if is_compiled else \
        f"interpreted (no C compiler), chunks of {kinematics.CHUNK}"
    print(f"forward kinematics, {N} samples: CasADi fast_newton {mode}, mapped on {kinematics.THREADS} thread(s)")
    print(f"  first call (build{' + compile or load' if is_compiled else ''} + solve): {first:.3f} s")
    if is_compiled:
        print(f"  first call of a process: {cold:.3f} s on an empty cache (compiles), {cached:.3f} s "
              f"with the library cached (loads)")
    print(f"  solve: best {fast:.4f} s, median {np.median(runs):.4f} s over {len(runs)} runs (target < 0.2 s)")
    print(f"  interpreted (jit=False, chunks of {kinematics.CHUNK}): best {min(runs_vm):.4f} s")
    print(f"  round-trip error vs the commanded pose: {error:.2e}")
    print(f"scipy.optimize.fsolve loop: {subset.shape[1]} samples timed, scaled to {N}: best {slow:.2f} s, "
          f"median {np.median(slow_runs):.2f} s over {len(slow_runs)} runs")
    print(f"  agreement with CasADi on the subset: |dh| <= {agree:.1e} m")
    ratio = slow / fast
    print(f"speed-up {ratio:.0f}x, best against best (target >= 50x); "
          f"median against median {np.median(slow_runs) / np.median(runs):.0f}x")
    met = fast < 0.2 and ratio >= 50
    print("targets met" if met else "targets NOT met")


if __name__ == "__main__":
    main()
