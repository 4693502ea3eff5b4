"""``msplab demo``: the whole job runs, prints its table, and every figure it names is a valid image."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from msplab import job
from msplab.cli import main
from msplab.platform import controller_names

ROOT = Path(__file__).resolve().parents[1]


def _check_figures(summary: dict) -> None:
    assert summary["figures"]
    for name in summary["figures"]:
        with Image.open(name) as im:
            im.verify()  # a valid image, not just a file
    with Image.open(summary["job"]["animation"]["file"]) as im:
        assert im.n_frames == summary["job"]["animation"]["frames"]


def test_quick_demo_prints_the_table_and_writes_valid_figures(tmp_path, capsys):
    assert main(["demo", "--quick", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    _check_figures(summary)
    names = {Path(f).name for f in summary["figures"]}
    assert {"step.png", "ramp.png", "monitor-slmc-synthetic.png", "animation.gif", "ship-synthetic.png"} <= names
    assert (tmp_path / "monitor.html").is_file() and (tmp_path / "summary.json").is_file()
    rows = summary["job"]["table"]
    assert {(r["reference"], r["controller"]) for r in rows} == {
        (ref, c) for ref in summary["job"]["references"] for c in job.demo_controllers()}
    assert ("palmer" in summary["job"]["references"]) == (job.data_folder() is not None)
    assert summary["job"]["controllers"] == [c for c in job.DEMO_CONTROLLERS if c in controller_names()]
    # start-up identification found Table 7.1's per-cylinder offsets (the twin's), not the prior
    for row in summary["job"]["identification"]:
        assert abs(row["V_hi"] - row["table_7_1"][0]) < 0.05 and abs(row["V_low"] - row["table_7_1"][1]) < 0.05
    for r in rows:
        assert r["rejected"] == 0 and r["lockdowns"] == 0
        assert r["heave_rms_mm"] > 0 and r["heave_rms_aligned_mm"] > 0
    # the aligned RMS is scored from the delay search's 1 s in, the raw from the window's start,
    # so only a lagging controller's aligned error is sure to be the smaller: the SLMC's (~200 ms,
    # issue 9); the MPC's raw error below the SLMC's aligned one on the same sea (issue 9)
    by = {(r["reference"], r["controller"]): r for r in rows}
    for ref in summary["job"]["references"]:
        slmc = by[(ref, "slmc")]
        assert slmc["heave_rms_aligned_mm"] < slmc["heave_rms_mm"], ref
        if (ref, "mpc") in by:
            assert by[(ref, "mpc")]["heave_rms_mm"] < slmc["heave_rms_aligned_mm"], ref


@pytest.mark.heavy
@pytest.mark.skipif(job.data_folder() is None, reason="the shared data folder (Palmer log) is not beside this checkout")
def test_full_demo_from_a_fresh_clone(tmp_path):
    # a clean clone of the committed tree, run with this environment's packages (nothing downloaded)
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    env = {**os.environ, "PYTHONPATH": str(clone / "src"), "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-m", "msplab.cli", "demo", "--out", str(tmp_path / "out"),
                           "--data", str(job.data_folder())], cwd=clone, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert "side by side" in done.stdout and "heave RMS" in done.stdout and "palmer" in done.stdout
    _check_figures(json.loads((tmp_path / "out" / "summary.json").read_text()))
