"""The load fit on real data: EMPS (SOURCE.md's model) and the Zillen seal-friction tests."""

import glob
from pathlib import Path

import numpy as np
import pytest

from msplab.identification import load, realdata
from msplab.identification.fitting import fit_percent

DATA = Path("/work/shared/data")
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")


def test_emps_fit_and_pulses_validation():
    est = realdata.read_emps(DATA / "emps/DATA_EMPS.mat")
    val = realdata.read_emps(DATA / "emps/DATA_EMPS_PULSES.mat")
    # SOURCE.md: 24841 samples at 1 kHz, gtau = 35.1507 N/V.
    assert len(est.t) == 24841 and est.gtau == pytest.approx(35.15065188248547)
    report = load.fit_emps(est)
    e = report.estimates
    # A ~95 kg load with ~200 N s/m viscous and ~21 N Coulomb friction, -3 N offset.
    assert 90 < e["mass"] < 100 and 180 < e["viscous"] < 210 and 19 < e["F_coulomb"] < 23
    assert -4 < e["offset"] < -2
    assert report.fit_percent > 95.0
    q, vir = load.simulate_emps(val, e)
    # Closed-loop simulation of the separate pulses experiment.
    assert fit_percent(val.q, q) > 99.5
    assert fit_percent(val.vir, vir) > 55.0


def test_zillen_friction_grows_with_pressure():
    tests = [realdata.read_zillen(f) for f in sorted(glob.glob(str(DATA / "zillen-pneumatic-friction/O-ring257_*bar.csv")))]
    result = load.seal_friction(tests)
    pressures = [row["pressure_Pa"] for row in result["tests"]]
    assert np.all(np.diff(pressures) > 0)
    # SOURCE.md: friction magnitudes of 5-10 N for O-ring257 at ~10 mm/s, growing with pressure.
    total = [row["F_coulomb"] + row["viscous"] * 0.01 for row in result["tests"]]
    assert all(3.0 < f < 12.0 for f in total)
    assert result["k_p"] > 0 and np.all(np.diff(total) > 0)


def test_emps_idim_ls_reproduces_the_benchmark():
    from msplab.identification import idim

    est = realdata.read_emps(DATA / "emps/DATA_EMPS.mat")
    val = realdata.read_emps(DATA / "emps/DATA_EMPS_PULSES.mat")
    report = idim.idim_ls(est)
    e = report.estimates
    # The description's printed test vector (SOURCE.md): M = 95.1089 kg, Fv = 203.5034 N s/m,
    # Fc = 20.3935 N, offset = -3.1648 N, relative error 4.08 %, condition number 25.99;
    # cross-test on the pulses file 5.98 %.
    assert e["mass"] == pytest.approx(95.1089, rel=1e-3)
    assert e["viscous"] == pytest.approx(203.5034, rel=1e-3)
    assert e["F_coulomb"] == pytest.approx(20.3935, rel=1e-3)
    assert e["offset"] == pytest.approx(-3.1648, rel=1e-3)
    assert report.extra["relative_error_percent"] == pytest.approx(4.08, abs=0.01)
    assert report.extra["condition_number"] == pytest.approx(25.99, abs=0.01)
    theta = np.array([e[name] for name in idim.NAMES])
    assert idim.relative_error(val, theta) == pytest.approx(5.98, abs=0.01)


def test_cli_emps_reports_both_fits(capsys):
    import json

    from msplab.cli import main

    assert main(["identify", str(DATA / "emps/DATA_EMPS.mat"), "--method", "load", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["idim_ls"]["method"] == "idim-ls" and "validation" in out
    assert out["idim_ls"]["validation_relative_error_percent"] == pytest.approx(5.98, abs=0.01)
