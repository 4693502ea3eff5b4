"""Readers of the real data sets and the EMPS benchmark's IDIM-LS, against their sources.

Sources: ``/work/shared/data/emps/SOURCE.md`` (variables, gains, sample counts and the
benchmark's published IDIM-LS test vector), ``zillen-pneumatic-friction/SOURCE.md`` (columns
and units, bore 25.7 mm), and hand derivations named at each assert.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat

from msplab.identification import idim, realdata
from msplab.identification.logs import LogError

DATA = Path("/work/shared/data")
EMPS = DATA / "emps/DATA_EMPS.mat"
PULSES = DATA / "emps/DATA_EMPS_PULSES.mat"
ZILLEN = DATA / "zillen-pneumatic-friction/O-ring257_3bar.csv"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="shared data not present")


@pytest.fixture(scope="module")
def emps():
    return realdata.read_emps(EMPS), realdata.read_emps(PULSES)


def test_emps_variables_as_source_md_lists_them(emps):
    est, val = emps
    # 24841 samples at 1 kHz from 0 to 24.84 s; gtau = 35.15065188248547 N/V, kp = 160.18 1/s,
    # kv = 243.45 V/(m/s); qm in 0 .. 0.2464 m; pulses (0..5 N) only in the PULSES file.
    for d in (est, val):
        assert d.t.shape == d.q.shape == d.qg.shape == d.vir.shape == (24841,)
        assert d.t[0] == 0.0 and d.t[-1] == pytest.approx(24.84, abs=1e-9)
        assert d.gtau == 35.15065188248547 and d.kp == 160.18 and d.kv == 243.45
    assert est.q.max() == pytest.approx(0.2464, abs=5e-5)
    assert est.pulses is None and est.source == str(EMPS)
    assert val.pulses.shape == (24841,) and val.pulses.max() == 5.0 and val.pulses.min() == 0.0
    np.testing.assert_array_equal(est.force, est.gtau * est.vir)
    # SOURCE.md: |vir| <= 4.33 V in DATA_EMPS, <= 9.03 V in PULSES.
    assert np.abs(est.vir).max() == pytest.approx(4.33, abs=0.005)
    assert np.abs(val.vir).max() == pytest.approx(9.03, abs=0.005)
    # The reference is the bang-bang trapezoid the measured position follows within 1 mm.
    assert np.abs(est.qg - est.q).max() < 1e-3


def test_emps_reader_errors(tmp_path):
    bad = tmp_path / "short.mat"
    savemat(bad, {"t": np.arange(3.0), "qm": np.zeros(3), "qg": np.zeros(3), "vir": np.zeros(3), "gtau": 1.0, "kp": 1.0})
    with pytest.raises(LogError, match=r"missing EMPS variables \['kv'\]; found \['gtau', 'kp', 'qg', 'qm', 't', 'vir'\]"):
        realdata.read_emps(bad)
    text = tmp_path / "text.mat"
    text.write_text("not matlab\n")
    with pytest.raises(LogError, match="not a MATLAB file"):
        realdata.read_emps(text)
    ok = tmp_path / "ok.mat"
    # Integer variables (the PULSES file's pulses are uint8) are read as floats.
    savemat(ok, {"t": np.arange(3), "qm": np.ones(3, int), "qg": np.zeros(3, int), "vir": np.full(3, 2, int), "gtau": 3.0,
                 "kp": 4.0, "kv": 5.0, "pulses_N": np.array([0, 1, 0], np.uint8)})
    d = realdata.read_emps(ok)
    assert all(a.dtype == float for a in (d.t, d.q, d.qg, d.vir, d.pulses))
    assert (d.gtau, d.kp, d.kv) == (3.0, 4.0, 5.0) and d.pulses.tolist() == [0.0, 1.0, 0.0]
    np.testing.assert_array_equal(d.force, [6.0, 6.0, 6.0])
    np.testing.assert_array_equal(d.q, [1.0, 1.0, 1.0])


def test_zillen_units_and_friction_force():
    # SOURCE.md: bore 25.7 mm, so A = pi 0.01285^2 = 5.1874e-4 m^2.
    assert realdata.ZILLEN_AREA == pytest.approx(5.1874e-4, rel=1e-4)
    d = realdata.read_zillen(ZILLEN)
    raw = [float(v) for v in ZILLEN.open().readlines()[1].split()]
    # Columns: time ms, three voltages, position mm, pressure bar (gauge), force N (row 2:
    # 273 ms, 1.724 mm, 3.030 bar, 164.724 N).
    assert d.t[1] == raw[0] * 1e-3 == 0.273 and d.x[1] == pytest.approx(1.724e-3, abs=1e-15)
    assert d.p[1] == pytest.approx(3.030e5, abs=1e-9) and d.force[1] == raw[6] == 164.724
    assert d.source == str(ZILLEN) and len(d.t) == 6340  # SOURCE.md's sample count for 3 bar
    np.testing.assert_allclose(d.friction_force, d.force - d.p * 5.1874e-4, atol=0.01)
    assert 2.9e5 < d.p.mean() < 3.1e5


def test_zillen_detection_and_errors(tmp_path):
    assert realdata.is_zillen(ZILLEN)
    assert not realdata.is_zillen(EMPS)  # binary: not text
    assert not realdata.is_zillen(tmp_path / "missing.csv")
    six = tmp_path / "six.csv"
    six.write_text("1 2 3 4 5 6\n")
    assert not realdata.is_zillen(six)
    header = tmp_path / "header.csv"
    header.write_text("time a b c x p F\n1 2 3 4 5 6 7\n")
    assert not realdata.is_zillen(header)
    with pytest.raises(LogError, match="not a Zillen friction file"):
        realdata.read_zillen(header)
    with pytest.raises(LogError, match=r"\(3,\) values; a Zillen friction file has 7 columns"):
        realdata.read_zillen(_lines(tmp_path, ["1 2 3"]))
    with pytest.raises(LogError, match=r"\(2, 6\) values"):
        realdata.read_zillen(_lines(tmp_path, ["1 2 3 4 5 6", "1 2 3 4 5 6"]))
    d = realdata.read_zillen(_lines(tmp_path, ["10 0 0 0 2 1 3", "20 0 0 0 4 2 5"]))
    np.testing.assert_allclose(d.t, [0.01, 0.02]) and np.testing.assert_allclose(d.p, [1e5, 2e5])


def _lines(tmp_path, lines):
    path = tmp_path / "z.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_idim_ls_reproduces_the_published_vector_within_its_standard_errors(emps):
    est, val = emps
    report = idim.idim_ls(est)
    e, s = report.estimates, report.std
    assert report.method == "idim-ls" and list(e) == list(idim.NAMES)
    # Published (SOURCE.md): M = 95.1089 kg, Fv = 203.5034 N s/m, Fc = 20.3935 N, offset
    # -3.1648 N. The reproduction (scipy for MATLAB's filters) is within 5 % of one standard error.
    for name, value in zip(idim.NAMES, (95.1089, 203.5034, 20.3935, -3.1648)):
        assert abs(e[name] - value) < 0.05 * s[name], name
    # Standard errors: 0.1-1 % of each estimate (about 2480 decimated rows, residual 4 %).
    assert 0.05 < s["mass"] < 0.2 and 0.5 < s["viscous"] < 2.0 and 0.05 < s["F_coulomb"] < 0.2
    # Printed to two decimals: relative error 4.08 %, condition number 25.99, cross-test 5.98 %.
    assert report.extra["relative_error_percent"] == pytest.approx(4.08, abs=0.005)
    assert report.extra["condition_number"] == pytest.approx(25.99, abs=0.005)
    theta = np.array([e[n] for n in idim.NAMES])
    assert idim.relative_error(val, theta) == pytest.approx(5.98, abs=0.005)
    # Ordinary least squares' standard errors: s^2 = ||r||^2 / (n - 4) times diag((X^T X)^-1).
    X, y = idim.observation(est)
    r = y - X @ np.array([e[n] for n in idim.NAMES])
    expected = np.sqrt(np.dot(r, r) / (len(y) - 4) * np.diag(np.linalg.inv(X.T @ X)))
    np.testing.assert_allclose([s[n] for n in idim.NAMES], expected, rtol=1e-6)
    # (24841 - 49) rows after the skip, one in nd = round(0.8 * 500 / 40) = 10 kept: 2480.
    assert report.extra["samples"] == 2480 and idim.SKIP == 49
    assert report.residuals["std"] == pytest.approx(
        0.01 * report.extra["relative_error_percent"] * np.sqrt(np.mean(idim.observation(est)[1] ** 2)), rel=0.02)


def test_decimation_keeps_every_nd_th_sample_aligned_on_the_last():
    # A slow ramp passes the order-8 Chebyshev I filter (0.05 dB ripple, even order: DC gain
    # 10^(-0.05/20)) forward and backward scaled by that gain squared, so away from the
    # edges the kept samples read their own indices.
    gain2 = (10 ** (-0.05 / 20)) ** 2
    for n, first in ((1000, 9), (995, 4)):
        x = np.arange(n, dtype=float)
        out = idim._decimate(x, 10)
        assert len(out) == 100
        np.testing.assert_allclose(out[30:70] / gain2, first + 10 * np.arange(30, 70), rtol=2e-4)
    np.testing.assert_array_equal(idim._decimate(np.arange(7.0), 1), np.arange(7.0))


def test_idim_ls_recovers_a_synthetic_load_within_its_standard_errors():
    # An EMPS-like record written here: q = smooth sum of sines, force M qdd + Fv qd + Fc
    # sign(qd) + offset + white noise (sigma 2 N), at 1 kHz. Truth from the construction.
    rng = np.random.default_rng(7)
    t = np.arange(0, 20, 1e-3)
    w1, w2 = 2 * np.pi * 0.4, 2 * np.pi * 1.1
    q = 0.1 + 0.05 * np.sin(w1 * t) + 0.02 * np.sin(w2 * t + 0.3)
    qd = 0.05 * w1 * np.cos(w1 * t) + 0.02 * w2 * np.cos(w2 * t + 0.3)
    qdd = -0.05 * w1**2 * np.sin(w1 * t) - 0.02 * w2**2 * np.sin(w2 * t + 0.3)
    truth = {"mass": 60.0, "viscous": 150.0, "F_coulomb": 15.0, "offset": 4.0}
    force = truth["mass"] * qdd + truth["viscous"] * qd + truth["F_coulomb"] * np.sign(qd) + truth["offset"]
    estimates = []
    for _ in range(12):
        vir = (force + rng.normal(0, 2.0, t.shape)) / 20.0
        data = realdata.EmpsData(t=t, q=q, qg=q, vir=vir, gtau=20.0, kp=1.0, kv=1.0, pulses=None, source="synthetic")
        report = idim.idim_ls(data)
        estimates.append([report.estimates[n] for n in idim.NAMES])
        for name in idim.NAMES:
            assert abs(report.estimates[name] - truth[name]) < 5 * report.std[name] + 0.002 * abs(truth[name]), name
    # The reported errors come from the whole residual, which here also holds the systematic
    # error of filtered differences at the sign changes: they bound the scatter over noise
    # draws (measured: 2-4 times it) without being orders of magnitude above it.
    spread = np.std(np.array(estimates), axis=0, ddof=1)
    reported = np.array([report.std[n] for n in idim.NAMES])
    assert np.all(spread < reported) and np.all(reported < 10 * spread)
