"""PC-side loop against the generated controller on board, quiet and under load (prints figures).

Two ways to close the 100 Hz loop of the three cylinders on the twin node (real-time clock):

``pc-loop``
    valve mode: the PC's Python SLMC computes every valve voltage and sends it over the link
    each sample (:func:`msplab.hardware.loop.run`, as ``bench_loop_timing.py``).
``onboard``
    reference mode with the thesis's 0.5 s reference buffer: the nodes run the generated SLMC
    (``msplab codegen slmc``, compiled C loaded with ``casadi.external``) and the PC only
    streams references tagged for the sample they are due.
``onboard-mpc``
    the same stream, the nodes running the generated MPC + EKF (``msplab codegen
    onboard-mpc``, horizon 20) with their preview read from the buffer.

Each runs on a quiet machine and under load: ``--load`` busy-loop processes (default 2, both
cores of this machine) started before the run and stopped after it, the same for both modes.
The link (``--link``): ``serial`` (default) puts the twin node in its own process
(``msplab node --onboard DIR``) behind a pty null modem, as the rig's master node sits
behind the PC's serial link; ``virtual`` runs it in a thread of this process on a virtual
bus. Printed per run: the nodes' timing violations (a broadcast with no PC update since the
last; in buffered reference mode, a sample with no reference in the buffer) and watchdog
trips, the PC loop's period (median, p99 and max of |period - 10 ms|) and overruns, positions
missing at the PC, the node's samples begun more than a period late and its worst lag (the twin
node not getting the processor in time: a rig's node never is; :mod:`msplab.hardware.node`),
and the RMS tracking error of the strokes, mm (against the reference row
the controller was tracking: the PC's sample in pc-loop mode, the row the buffered stream made
due at the position's node sample in onboard mode).

    .venv/bin/python benchmarks/bench_onboard_timing.py                 # 20 s per run
    .venv/bin/python benchmarks/bench_onboard_timing.py --duration 60 --link virtual
    .venv/bin/python benchmarks/bench_onboard_timing.py --modes onboard onboard-mpc
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import signal
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from msplab.codegen import build, write_slmc_package
from msplab.codegen.onboard_mpc import build_set, write_onboard_mpc
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.firmware import TwinRig
from msplab.hardware.link import NullModem
from msplab.hardware.loop import CylinderControllers, run
from msplab.hardware.node import TwinNode
from msplab.platform import make_controller
from msplab.platform.slmc import SLMC

BUFFER = 0.5
"""Reference buffer of the onboard modes, s (the thesis's Bluetooth link)."""
MPC_HORIZON = 20
"""Horizon of the onboard MPC, samples (its preview, 0.2 s, within the buffer)."""
SERIAL = {"timeout": 0.01}
MODES = ("pc-loop", "onboard", "onboard-mpc")
"""The loops compared (module docstring)."""


def _spin() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        pass


@contextmanager
def load(processes: int):
    """``processes`` busy loops for the duration of the block."""
    spinners = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(processes)]
    for p in spinners:
        p.start()
    try:
        yield
    finally:
        for p in spinners:
            p.terminate()
        for p in spinners:
            p.join()


@contextmanager
def node_on_link(link: str, onboard: Path):
    """``(BusConfig of the PC side, function returning the nodes' counters)`` of a real-time twin node."""
    if link == "virtual":
        config = BusConfig("virtual", "bench-onboard-timing")
        rig = TwinRig("thesis", onboard=onboard)
        with TwinNode(config, rig, clock="realtime") as node:
            yield config, lambda: ([dict(n.counters) for n in rig.nodes], rig.counters["late_samples"], node.max_lag)
        return
    with NullModem() as modem:
        cmd = [sys.executable, "-m", "msplab.cli", "node", "--interface", "serial", "--channel", modem.ports[1],
               "--bus-option", "timeout=0.01", "--clock", "realtime", "--onboard", str(onboard), "--json"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = proc.stderr.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"twin node did not start: {line}{proc.stderr.read()}")
        summary: dict = {}
        try:
            yield BusConfig("serial", modem.ports[0], options=SERIAL), lambda: (
                [summary[f"node{i}"] for i in (1, 2, 3)], summary["rig"].get("late_samples", 0), summary["max_lag_s"])
        finally:
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
            if proc.returncode != 0:
                raise RuntimeError(f"twin node exited with {proc.returncode}: {err}")
            summary.update(json.loads(out))


def one_run(mode: str, link: str, onboard: Path, reference: np.ndarray) -> dict:
    """Figures of one run (module docstring)."""
    with node_on_link(link, onboard) as (config, counters):
        if mode == "pc-loop":
            controller = CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])
            with CanPlatform(config, "thesis") as interface:
                log = run(interface, controller, reference)
        else:
            with CanPlatform(config, "thesis", mode="reference", buffer=BUFFER) as interface:
                log = run(interface, None, reference)
    nodes, late_samples, max_lag = counters()
    period = np.diff(log.wall) * 1e3
    dev = np.abs(period - 10.0)
    # reference row each position belongs to: the PC's sample in pc-loop mode; in onboard mode
    # the row the buffered stream made due at the position's node sample
    row = log.tick - log.tick[0] - int(round(BUFFER / 0.01)) if mode != "pc-loop" else np.arange(len(log.tick))
    ok = (row >= 0) & (row < len(reference)) & log.fresh.all(axis=1)
    y, r = log.y[ok], reference[row[ok]]
    return {
        "violations": sum(n.get("timing_violations", 0) for n in nodes),
        "trips": sum(n.get("watchdog_trips", 0) for n in nodes),
        "median": float(np.median(period)), "p99": float(np.percentile(dev, 99)), "max": float(dev.max()),
        "overruns": int(log.faults.get("overruns", 0)), "missing": int((~log.fresh).sum()),
        "rms_mm": float(np.sqrt(np.mean((y - r) ** 2)) * 1e3),
        "late_samples": int(late_samples), "max_lag_ms": 1e3 * max_lag,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="s per run (default 20)")
    parser.add_argument("--load", type=int, default=2, help="busy-loop processes of the loaded runs (default 2)")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                        help=f"modes to run, in this order (default all: {' '.join(MODES)})")
    parser.add_argument("--link", choices=("serial", "virtual"), default="serial",
                        help="twin node in its own process behind a pty (serial, default) or in a thread (virtual)")
    args = parser.parse_args()
    n = int(round(args.duration / 0.01))
    t = np.arange(n) * 0.01
    reference = 0.6 + 0.2 * np.sin(1.2 * t)[:, None] * np.array([1.0, 0.5, -0.5])
    with tempfile.TemporaryDirectory() as tmp:
        package = write_slmc_package(SLMC.from_params("thesis").settings, Path(tmp) / "slmc")
        build(package)
        build_set(write_onboard_mpc("thesis", Path(tmp) / "mpc", horizon=MPC_HORIZON))
        onboard = {"onboard": package.directory, "onboard-mpc": Path(tmp) / "mpc", "pc-loop": package.directory}
        print(f"100 Hz loop of 3 cylinders on the twin node ({args.link} link), {args.duration:g} s per run; "
              f"load = {args.load} busy-loop processes")
        print(f"{'mode':11s} {'load':>4s} {'violations':>10s} {'trips':>5s} {'period med':>10s} "
              f"{'|dev| p99':>9s} {'max':>7s} {'overruns':>8s} {'missing':>7s} {'rms mm':>7s} "
              f"{'node late':>9s} {'node lag':>9s}")
        for busy in (0, args.load):
            for mode in args.modes:
                with load(busy):
                    f = one_run(mode, args.link, onboard[mode], reference)
                print(f"{mode:11s} {busy:4d} {f['violations']:10d} {f['trips']:5d} {f['median']:8.3f}ms "
                      f"{f['p99']:7.3f}ms {f['max']:5.1f}ms {f['overruns']:8d} {f['missing']:7d} {f['rms_mm']:7.2f} "
                      f"{f['late_samples']:9d} {f['max_lag_ms']:7.0f}ms")


if __name__ == "__main__":
    main()
