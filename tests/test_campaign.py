"""Robustness campaigns (issue 12): cases, Dask runs, Parquet rows, resume, failures, rerun, report."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from msplab import twin
from msplab.campaign import report, results
from msplab.campaign.cases import case, design, n_cases
from msplab.campaign.execute import rerun, run_campaign
from msplab.campaign.spec import CampaignSpec, ControllerSpec, Variation, from_toml
from msplab.campaign.variables import CampaignError, plant
from msplab.cli import main
from msplab.platform.scenarios import run_scenario

pytestmark = pytest.mark.xdist_group("processes")  # see tests/test_hw_process.py

DURATION = 6.0
LABELS = ("slmc", "phi150")
SPEC_TOML = f"""
cases = 20
seed = 7
duration = {DURATION}
scenarios = ["sine-1.2"]

[[controllers]]
name = "slmc"

[[controllers]]
name = "slmc"
label = "phi150"
options = {{ phi = 150.0 }}

[vary.mass]
uniform = [15.0, 25.0]
[vary.friction_scale]
uniform = [0.7, 1.5]
[vary.encoder_noise]
uniform = [0.0, 5.0e-4]
"""


@pytest.fixture(scope="module")
def cluster():
    """A two-worker Dask cluster on 127.0.0.1, reached by address (the --scheduler path)."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as c:
        yield c


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("campaign") / "campaign.toml"
    path.write_text(SPEC_TOML)
    return path


@pytest.fixture(scope="module")
def reference(cluster, spec_file, tmp_path_factory):
    """The 20-case campaign run uninterrupted: (spec, result path, table)."""
    spec = from_toml(spec_file)
    out = tmp_path_factory.mktemp("reference") / "ref.parquet"
    summary = run_campaign(spec, out, scheduler=cluster.scheduler_address, say=lambda text: None)
    assert summary["run"] == 20 and summary["rows"] == 20 and summary["workers"] == 2
    return spec, out, pq.read_table(out)


def _direct(thesis, row: dict, label: str) -> dict:
    """The case's metrics straight from run_scenario, the plant built by hand from the row."""
    a, s = thesis.actuator, row["param.friction_scale"]
    plant_params = replace(thesis, actuator=replace(
        a, mass_piston=row["param.mass"], F_static=s * a.F_static, F_coulomb=s * a.F_coulomb, beta=s * a.beta))
    options = {"phi": 150.0} if label == "phi150" else {}
    return run_scenario("sine-1.2", "slmc", thesis, DURATION, plant_params=plant_params,
                        twin_options={"noise_std": row["param.encoder_noise"], "seed": row["seed"]},
                        **options).summary


def _comparable(table) -> list[dict]:
    rows = sorted(table.to_pylist(), key=lambda r: r["case"])
    return [{k: v for k, v in r.items() if not k.endswith("wall_s")} for r in rows]


def test_report_percentiles_match_run_scenario(reference, thesis):
    spec, out, table = reference
    rows = _comparable(table)
    assert [r["case"] for r in rows] == list(range(20))
    for r in rows:  # the values are the case design's, inside the ranges asked for
        c = case(spec, r["case"])
        assert (r["seed"], r["param.mass"], r["param.friction_scale"]) == (c.seed, c.values["mass"], c.values["friction_scale"])
        assert 15.0 <= r["param.mass"] <= 25.0 and 0.7 <= r["param.friction_scale"] <= 1.5
    rep = report.summarise(table, spec)
    for label in LABELS:
        direct = [_direct(thesis, r, label) for r in rows]
        for metric in ("x.rms_aligned_mm", "x.peak_mm", "x.delay_s"):
            axis, name = metric.split(".")
            values = np.array([d["axes"][axis][name] for d in direct])
            np.testing.assert_array_equal(values, [r[f"{label}.{metric}"] for r in rows])
            got = rep["controllers"][label]["metrics"][metric]
            p5, p50, p95 = np.percentile(values, [5, 50, 95])
            assert (got["p5"], got["p50"], got["p95"], got["worst"]) == (p5, p50, p95, values.max())
        worst = rep["controllers"][label]["worst_cases"]["x.rms_aligned_mm"][0]
        k = int(np.argmax([r[f"{label}.x.rms_aligned_mm"] for r in rows]))
        assert (worst["case"], worst["seed"]) == (rows[k]["case"], rows[k]["seed"])
    # The two SLMCs differ (the option reached the controller): a thinner boundary layer tracks closer.
    assert rep["controllers"]["phi150"]["metrics"]["x.rms_aligned_mm"]["p50"] < \
        rep["controllers"]["slmc"]["metrics"]["x.rms_aligned_mm"]["p50"]


def test_sensitivity_is_the_rank_correlation(reference):
    from scipy.stats import spearmanr

    spec, _, table = reference
    rep = report.summarise(table, spec)
    y = table.column("slmc.x.rms_aligned_mm").to_numpy()
    for p in ("param.mass", "param.friction_scale", "param.encoder_noise"):
        expected = spearmanr(table.column(p).to_numpy(), y).statistic
        assert rep["controllers"]["slmc"]["sensitivity"]["x.rms_aligned_mm"][p] == pytest.approx(expected, abs=1e-15)


def test_resume_after_kill_loses_and_duplicates_nothing(reference, spec_file, cluster, tmp_path):
    _, _, table = reference
    out = tmp_path / "killed.parquet"
    parts = results.parts_dir(out)
    # one worker: on an idle machine two finished all 20 cases before the kill landed
    proc = subprocess.Popen(
        [sys.executable, "-m", "msplab.cli", "campaign", "run", str(spec_file), "--workers", "1", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 180
        while not (parts.exists() and any(parts.glob("part-*.parquet"))):
            assert proc.poll() is None and time.monotonic() < deadline, "campaign ended before it could be killed"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not out.exists()  # killed before the merge
    done = [c for p in parts.glob("part-*.parquet") for c in pq.read_table(p).column("case").to_pylist()]
    assert 0 < len(done) < 20 and len(set(done)) == len(done)
    assert main(["campaign", "run", str(spec_file), "--scheduler", cluster.scheduler_address,
                 "--out", str(out), "--resume", "--json"]) == 0
    assert not parts.exists()
    resumed = pq.read_table(out)
    assert _comparable(resumed) == _comparable(table)  # all 20, once each, the same numbers


def test_rerun_gives_the_same_numbers_and_catches_a_changed_row(reference, tmp_path, capsys):
    _, out, table = reference
    result = rerun(out, 13)
    assert result["same"] and result["differences"] == {}
    assert result["row"]["slmc.x.rms_aligned_mm"] == table.column("slmc.x.rms_aligned_mm").to_pylist()[13]
    # A file whose number is off by 1e-9 mm is caught (exit 1).
    rows = table.to_pylist()
    rows[13]["slmc.x.rms_aligned_mm"] += 1e-9
    spec_meta = table.schema.metadata
    tampered = tmp_path / "tampered.parquet"
    pq.write_table(table.from_pylist(rows, schema=table.schema).replace_schema_metadata(spec_meta), tampered)
    assert main(["campaign", "rerun", str(tampered), "13", "--json"]) == 1
    diff = json.loads(capsys.readouterr().out)["differences"]
    assert list(diff) == ["slmc.x.rms_aligned_mm"]
    assert main(["campaign", "rerun", str(out), "99"]) == 2
    assert "no case 99" in capsys.readouterr().err


def test_failing_cases_are_recorded_and_the_campaign_goes_on(cluster, tmp_path, thesis):
    # Coulomb friction above the 19 N static friction is an impossible plant; phi < 0 an
    # impossible controller. Both are recorded per case; the good controller's cases run.
    spec = CampaignSpec(
        ("sine-1.2",), (ControllerSpec("slmc", "slmc"), ControllerSpec("slmc", "bad", {"phi": -5.0})),
        (Variation("coulomb_friction", "uniform", low=0.0, high=30.0),), cases=8, seed=3, duration=DURATION,
    )
    out = tmp_path / "failing.parquet"
    summary = run_campaign(spec, out, scheduler=cluster.scheduler_address, say=lambda text: None)
    rows = sorted(pq.read_table(out).to_pylist(), key=lambda r: r["case"])
    assert summary["rows"] == 8 and summary["failed"] == 8
    impossible = [r["param.coulomb_friction"] > thesis.actuator.F_static for r in rows]
    assert 0 < sum(impossible) < 8
    for r, bad_plant in zip(rows, impossible):
        assert r["bad.status"] == "failed" and ("F_coulomb" if bad_plant else "phi") in r["bad.error"]
        if bad_plant:
            assert r["slmc.status"] == "failed" and "F_coulomb" in r["slmc.error"]
            assert r["slmc.x.rms_aligned_mm"] is None
        else:
            assert r["slmc.status"] == "ok" and r["slmc.error"] is None and r["slmc.x.rms_aligned_mm"] > 0
    rep = report.summarise(pq.read_table(out), spec)
    assert rep["controllers"]["slmc"]["failed"] == sum(impossible)
    assert rep["controllers"]["slmc"]["metrics"]["x.rms_aligned_mm"]["n"] == 8 - sum(impossible)
    assert rep["controllers"]["bad"]["ok"] == 0 and rep["controllers"]["bad"]["metrics"] == {}
    assert rep["controllers"]["bad"]["errors"]["ControllerError"]["count"] == 8 - sum(impossible)
    assert rep["controllers"]["slmc"]["errors"]["ParameterError"]["count"] == sum(impossible)


def test_report_cli_writes_figures(reference, tmp_path, capsys):
    _, out, _ = reference
    assert main(["campaign", "report", str(out), "--plot", str(tmp_path), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert sorted(Path(p).name for p in rep["figures"]) == ["distributions.png", "sensitivity.png"]
    assert all(Path(p).stat().st_size > 10_000 for p in rep["figures"])
    assert set(rep["controllers"]) == set(LABELS)


# --- case design and plants (no Dask) -------------------------------------------------------


def test_cases_are_reproducible_alone_and_crossed_with_the_grid():
    spec = CampaignSpec(("sine-1.2", "step"), (ControllerSpec("slmc", "slmc"),),
                        (Variation("friction_scale", "grid", values=(0.8, 1.2)),
                         Variation("mass", "uniform", low=15.0, high=25.0)), cases=3, seed=1)
    cases = design(spec)
    assert n_cases(spec) == len(cases) == 2 * 2 * 3
    assert [c.scenario for c in cases] == ["sine-1.2"] * 6 + ["step"] * 6
    assert [c.values["friction_scale"] for c in cases[:6]] == [0.8] * 3 + [1.2] * 3
    assert case(spec, 4) == cases[4]  # the same case alone
    assert len({c.seed for c in cases}) == len(cases) and len({c.values["mass"] for c in cases}) == len(cases)
    with pytest.raises(IndexError, match="cases 0..11"):
        case(spec, 12)


def test_normal_draws_are_truncated_to_their_bounds():
    # Truncated standard normal on [-1, 1] (scaled by 0.1 V): std = sqrt(1 - 2 phi(1) / (Phi(1) - Phi(-1))).
    spec = CampaignSpec(("sine-1.2",), (ControllerSpec("slmc", "slmc"),),
                        (Variation("valve_null", "normal", low=-0.1, high=0.1, mean=0.0, std=0.1),), cases=2000)
    x = np.array([c.values["valve_null"] for c in design(spec)])
    phi1 = math.exp(-0.5) / math.sqrt(2 * math.pi)
    expected = 0.1 * math.sqrt(1 - 2 * phi1 / math.erf(1 / math.sqrt(2)))
    assert x.min() >= -0.1 and x.max() <= 0.1
    assert np.std(x) == pytest.approx(expected, rel=0.05) and abs(np.mean(x)) < 0.005


def test_per_cylinder_valve_null_moves_each_cylinder(thesis):
    values = {"valve_null": (-0.2, 0.05, 0.1), "mass": 22.0, "encoder_noise": 1e-4}
    plant_params, options = plant(thesis, values)
    nominal, varied = twin.cylinder_actuators(thesis), twin.cylinder_actuators(plant_params)
    for i, value in enumerate(values["valve_null"]):
        # Cylinder i's null: its value plus its Table 7.1 difference from the actuator's null.
        assert varied[i].u_null == pytest.approx(value + nominal[i].u_null - thesis.actuator.u_null, abs=1e-12)
        assert varied[i].u_overlap == pytest.approx(nominal[i].u_overlap, abs=1e-12)
    assert plant_params.actuator.u_null == -0.2 and plant_params.actuator.mass_piston == 22.0
    assert options == {"noise_std": 1e-4}
    assert plant_params.control == thesis.control  # the controllers' design values are not the plant's
    with pytest.raises(CampaignError, match="mass cannot differ per cylinder"):
        plant(thesis, {"mass": (1.0, 2.0, 3.0)})


# --- the command line ----------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "sine-1.2", "--vary", "bogus=1:2"], "unknown parameter 'bogus'; allowed: mass"),
    (["--scenario", "sine-1.2", "--vary", "mass=25"], "expected NAME=LOW:HIGH"),
    (["--scenario", "sine-1.2", "--vary", "mass=30:20"], "low must not exceed high"),
    (["--scenario", "sine-1.2", "--vary", "supply_pressure=1e5:7e5"], "allowed [150000, 1.2e+06]"),
    (["--scenario", "nowhere"], "unknown scenario 'nowhere'"),
    (["--scenario", "sine-1.2", "--controller", "pid"], "unknown controller 'pid'"),
    (["--scenario", "sine-1.2", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers sizes the LocalCluster"),
    ([], "give a campaign file or --scenario NAME"),
])
def test_bad_run_input_exits_2_naming_it(argv, message, tmp_path, capsys):
    assert main(["campaign", "run", *argv, "--out", str(tmp_path / "x.parquet")]) == 2
    assert message in capsys.readouterr().err


def test_bad_campaign_file_is_named(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('scenarios = ["sine-1.2"]\n[vary.mass]\nuniform = [15.0]\n')
    assert main(["campaign", "run", str(path), "--out", str(tmp_path / "x.parquet")]) == 2
    assert f"{path}: vary.mass.uniform = [15.0]: must be [low, high] in kg" in capsys.readouterr().err
    path.write_text('scenarios = ["sine-1.2"]\ncases = 3\nworkers = 2\n')
    assert main(["campaign", "run", str(path), "--out", str(tmp_path / "x.parquet")]) == 2
    assert "unknown keys ['workers']" in capsys.readouterr().err


def test_existing_result_needs_resume_and_the_same_spec(reference, spec_file, tmp_path, capsys):
    _, out, _ = reference
    assert main(["campaign", "run", str(spec_file), "--out", str(out)]) == 2
    assert "exists: give --resume" in capsys.readouterr().err
    assert main(["campaign", "run", str(spec_file), "--seed", "8", "--out", str(out), "--resume"]) == 2
    assert "written by another campaign spec" in capsys.readouterr().err


def test_list_parameters(capsys):
    assert main(["campaign", "run", "--list-parameters", "--json"]) == 0
    names = [p["name"] for p in json.loads(capsys.readouterr().out)["parameters"]]
    assert {"mass", "friction_scale", "supply_pressure", "valve_null", "encoder_noise", "frame_loss"} <= set(names)


def test_the_documented_campaign_file_reads_as_documented(tmp_path):
    from msplab.campaign import spec as specs

    doc = specs.__doc__
    example = doc[doc.index("::") + 2 : doc.index("Flags give")]
    path = tmp_path / "doc.toml"
    path.write_text("\n".join(line[4:] for line in example.splitlines()))
    spec = from_toml(path)
    assert spec.cases == 200 and spec.seed == 1 and spec.duration == 10.0 and spec.scenarios == ("sine-1.2",)
    assert spec.controllers == (ControllerSpec("slmc", "slmc-phi250", {"phi": 250.0}),)
    v = {x.name: x for x in spec.variations}
    assert (v["mass"].kind, v["mass"].low, v["mass"].high) == ("uniform", 15.0, 25.0)
    assert (v["supply_pressure"].mean, v["supply_pressure"].std, v["supply_pressure"].low) == (7.0e5, 0.3e5, 6.0e5)
    assert v["valve_null"].per_cylinder and v["friction_scale"].values == (0.8, 1.0, 1.5)
    assert n_cases(spec) == 3 * 200
    assert len(case(spec, 0).values["valve_null"]) == 3


def test_unreachable_scheduler_is_named(tmp_path, capsys, monkeypatch):
    from msplab.campaign import execute

    monkeypatch.setattr(execute, "CONNECT_TIMEOUT", 1.0)
    argv = ["campaign", "run", "--scenario", "sine-1.2", "--cases", "2", "--scheduler", "tcp://127.0.0.1:9",
            "--out", str(tmp_path / "x.parquet")]
    assert main(argv) == 2
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in capsys.readouterr().err
