"""Campaign scale and memory: cases per second on 1 and 2 workers, 4 hand-started workers, flat memory.

Every run is ``msplab campaign run`` in a subprocess (sine-1.2 for 10 s, the SLMC, mass and
friction varied), timed by the command itself (``cases_per_s``: from the client's
connection to the last row, cluster start-up excluded); the memory of the process tree
(the command, its scheduler and worker processes) is sampled every 0.1 s with psutil.

1. The same 200-case campaign on a LocalCluster of 1 and of 2 worker processes: the
   speed-up (target >= 1.7x on this 2-core machine).
2. The same campaign on 4 worker processes started by hand (``dask scheduler`` and four
   ``dask worker`` on 127.0.0.1 over TCP), reached with ``--scheduler``.
3. Peak memory (resident, summed over the tree) of a 2,000-case campaign against a
   100-case one, 2 workers (target: within 20 %).

The machine's 1-minute load average is printed with each figure: on 2 cores shared with
other work, a load above 2 leaves the second worker less than a core, and the speed-up
shows it.

Run: .venv/bin/python benchmarks/bench_campaign.py [--cases 200] [--memory-cases 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq

BIN = Path(sys.executable).parent
BASE = ["--scenario", "sine-1.2", "--controller", "slmc", "--duration", "10",
        "--vary", "mass=15:25", "--vary", "friction_scale=0.7:1.5", "--json"]


def tree_rss(proc: psutil.Process) -> tuple[int, int]:
    """Resident memory of ``proc`` and its descendants: (sum, largest single process), bytes."""
    sizes = []
    try:
        family = [proc, *proc.children(recursive=True)]
    except psutil.Error:  # the command ended while it was read
        return 0, 0
    for p in family:
        try:
            sizes.append(p.memory_info().rss)
        except psutil.Error:
            pass
    return sum(sizes), max(sizes, default=0)


def load() -> str:
    """The 1-minute load average, as printed."""
    return f"load {os.getloadavg()[0]:.1f}"


def campaign(args: list[str], out: Path) -> tuple[dict, int, int]:
    """Run ``msplab campaign run``; its JSON summary and the tree's peak (sum, single) RSS, bytes."""
    proc = subprocess.Popen([str(BIN / "msplab"), "campaign", "run", *BASE, *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    peak = [0, 0]
    watched = psutil.Process(proc.pid)

    def sample() -> None:
        while proc.poll() is None:
            total, single = tree_rss(watched)
            peak[0], peak[1] = max(peak[0], total), max(peak[1], single)
            time.sleep(0.1)

    thread = threading.Thread(target=sample, daemon=True)
    thread.start()
    stdout, _ = proc.communicate()
    thread.join()
    if proc.returncode != 0:
        raise RuntimeError(f"msplab campaign run {' '.join(args)} exited {proc.returncode}")
    return json.loads(stdout), peak[0], peak[1]


def busy(summary: dict, out: Path) -> str:
    """Mean wall time of a case in its worker and the workers' busy fraction, as printed.

    On an idle machine a case takes as long on 2 workers as on 1; if it takes longer, the
    workers did not get a core each.
    """
    walls = pq.read_table(out, columns=["wall_s"]).column("wall_s").to_pylist()
    share = sum(walls) / (summary["wall_s"] * summary["workers"])
    return f"mean case {1e3 * sum(walls) / len(walls):.0f} ms in its worker, workers busy {100 * share:.0f} %"


def hand_cluster(directory: Path, n_workers: int) -> tuple[str, list[subprocess.Popen]]:
    """``dask scheduler`` and ``n_workers`` ``dask worker`` processes on 127.0.0.1; the address."""
    sched_file = directory / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    deadline = time.monotonic() + 60
    while not sched_file.exists():
        if time.monotonic() > deadline:
            raise RuntimeError("dask scheduler did not start within 60 s")
        time.sleep(0.1)
    time.sleep(0.2)
    address = json.loads(sched_file.read_text())["address"]
    for _ in range(n_workers):
        procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                       "--host", "127.0.0.1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    from distributed import Client

    with Client(address) as client:
        client.wait_for_workers(n_workers, timeout=120)
    return address, procs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200, help="cases of the speed-up runs (default 200)")
    parser.add_argument("--memory-cases", type=int, default=2000, help="cases of the large memory run (default 2000; 0 skips the memory runs)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n = ["--cases", str(args.cases)]
        one, _, _ = campaign([*n, "--workers", "1"], tmp / "w1.parquet")
        load_one = load()
        two, _, _ = campaign([*n, "--workers", "2"], tmp / "w2.parquet")
        speedup = two["cases_per_s"] / one["cases_per_s"]
        print(f"{args.cases} cases of sine-1.2 (10 s, SLMC): 1 worker {one['cases_per_s']:.2f} cases/s ({load_one}; "
              f"{busy(one, tmp / 'w1.parquet')}), 2 workers {two['cases_per_s']:.2f} cases/s ({load()}; "
              f"{busy(two, tmp / 'w2.parquet')}); speed-up {speedup:.2f}x "
              f"(target >= 1.7: {'met' if speedup >= 1.7 else 'NOT met'})")
        address, procs = hand_cluster(tmp, 4)
        try:
            four, _, _ = campaign([*n, "--scheduler", address], tmp / "w4.parquet")
        finally:
            for p in reversed(procs):
                p.terminate()
            for p in procs:
                p.wait(timeout=30)
        print(f"4 hand-started workers (dask scheduler + 4 dask worker, TCP on 127.0.0.1, --scheduler {address}): "
              f"{four['cases_per_s']:.2f} cases/s, {four['workers']} workers, {four['rows']} rows "
              f"(2 cores: 4 workers share them; {load()})")
        if args.memory_cases == 0:
            return
        small, small_sum, small_one = campaign(["--cases", "100", "--workers", "2"], tmp / "m100.parquet")
        large, large_sum, large_one = campaign(["--cases", str(args.memory_cases), "--workers", "2"],
                                               tmp / "mlarge.parquet")
        growth = large_sum / small_sum - 1.0
        print(f"peak memory, 2 workers (process tree, summed): 100 cases {small_sum / 2**20:.0f} MiB, "
              f"{args.memory_cases} cases {large_sum / 2**20:.0f} MiB, {100 * growth:+.1f} % "
              f"(target within 20 %: {'met' if abs(growth) <= 0.2 else 'NOT met'}); largest single process "
              f"{small_one / 2**20:.0f} / {large_one / 2**20:.0f} MiB; {large['rows']} rows at "
              f"{large['cases_per_s']:.2f} cases/s ({load()})")


if __name__ == "__main__":
    main()
