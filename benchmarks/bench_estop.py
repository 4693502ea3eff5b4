"""Emergency-stop latency of the console on the real-time twin, as the nodes report it (prints figures).

Target (issue 11): every valve closed within 20 ms of the press. Each of ``PRESSES`` presses:
arm, track a 0.5 Hz heave sine for a moment, press, and time each node's first report of its
latch and a closed valve (:func:`msplab.console.estop_check.node_closures`), on a listener on
the same virtual bus. Run: ``.venv/bin/python benchmarks/bench_estop.py``.
"""

from __future__ import annotations

import time

import can
import numpy as np

from msplab.console.core import Console
from msplab.console.estop_check import node_closures
from msplab.models import kinematics

PRESSES = 30
TARGET = 0.020


def main() -> None:
    """Print the figures."""
    console = Console("thesis")
    channel = f"bench-estop-{time.monotonic_ns()}"
    console.command("connect", backend="twin", channel=channel)
    listener = can.Bus(interface="virtual", channel=channel)
    worst = []
    try:
        while not np.all(np.isfinite(console.strokes)):
            time.sleep(0.02)
        for _ in range(PRESSES):
            console.command("arm")
            bias = float(kinematics.forward(*console.strokes[:, None]).heave[0])
            console.command("reference_sine", bias=bias, amplitude=0.05, frequency=0.5)
            console.command("engage")
            time.sleep(0.2 + 0.01 * np.random.default_rng(len(worst)).random())  # presses at any phase of the sample
            closed = node_closures(listener, console.emergency_stop)
            worst.append(max(closed.values()) if len(closed) == 3 else float("inf"))
    finally:
        listener.shutdown()
        console.command("disconnect")
    w = np.array(worst) * 1e3
    print(f"e-stop to every node's closed-valve report, {PRESSES} presses: median {np.median(w):.1f} ms, "
          f"95th percentile {np.percentile(w, 95):.1f} ms, worst {w.max():.1f} ms "
          f"(target {TARGET * 1e3:.0f} ms: {'met' if w.max() < TARGET * 1e3 else 'NOT met'})")


if __name__ == "__main__":
    main()
