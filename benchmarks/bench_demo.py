"""Wall time of the whole job, ``msplab demo``, stage by stage (prints figures).

Target (issue 11): under 5 minutes on this 2-core machine, install excluded. Runs the full
demo into a temporary folder and prints the seconds of each stage from its summary. Run:
``.venv/bin/python benchmarks/bench_demo.py``.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
import time
from pathlib import Path

from msplab.cli import main as msplab

TARGET = 300.0


def main() -> None:
    """Print the figures."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):  # the summary JSON; read from the file below
            code = msplab(["demo", "--out", out, "--json"])
        wall = time.perf_counter() - start
        summary = json.loads((Path(out) / "summary.json").read_text()) if code == 0 else {}
    if code != 0:
        print(f"msplab demo exited with {code}")
        return
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in summary["seconds"].items())
    print(f"msplab demo: {wall:.1f} s wall ({stages}); controllers {summary['job']['controllers']}; "
          f"target {TARGET:.0f} s: {'met' if wall < TARGET else 'NOT met'}")


if __name__ == "__main__":
    main()
