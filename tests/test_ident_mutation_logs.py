"""The log format's every rule at its edge (logs.py's module docstring is the source).

Fast cases (no simulation) that pin each check of :func:`read_log`, the column naming of
:meth:`Log.columns`, the cylinder and segment views, and each threshold of
:func:`excitation_warnings` on both sides of its stated limit.
"""

import numpy as np
import pytest

from msplab.identification.logs import (
    GAP_FACTOR,
    STROKE_TOLERANCE,
    Log,
    LogError,
    excitation_warnings,
    read_log,
    write_log,
)
from msplab.twin import ENCODER_STEP


def _three(n=6):
    t = np.arange(n) * 0.01
    col = np.arange(n, dtype=float)[:, None]
    return Log(
        t=t, u_valve=5.0 + 0.1 * col + np.array([0.0, 1.0, 2.0]), x=0.1 + 0.01 * col + np.array([0.0, 0.2, 0.4]),
        p_A=1e5 * (2.0 + col + np.array([0.0, 0.1, 0.2])), p_B=1e5 * (3.0 + col + np.array([0.0, 0.1, 0.2])),
        p_supply=7e5 + col[:, 0], force=col + np.array([10.0, 20.0, 30.0]), source="three",
    )


def _write(tmp_path, header, rows, name="log.csv"):
    path = tmp_path / name
    path.write_text(header + "\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def test_duration_is_samples_times_step():
    # N samples of 10 ms last N x 10 ms (the module docstring's definition), one sample 0 s.
    log = _three(6)
    assert log.duration == pytest.approx(0.06, abs=1e-15)
    assert log.segment(0, 1).duration == 0.0
    assert log.n == 3


def test_cylinder_view_picks_its_columns():
    log = _three()
    second = log.cylinder(1)
    assert second.n == 1 and second.source == "three cylinder 2"
    np.testing.assert_array_equal(second.u_valve[:, 0], log.u_valve[:, 1])
    np.testing.assert_array_equal(second.x[:, 0], log.x[:, 1])
    np.testing.assert_array_equal(second.p_A[:, 0], log.p_A[:, 1])
    np.testing.assert_array_equal(second.p_B[:, 0], log.p_B[:, 1])
    np.testing.assert_array_equal(second.force[:, 0], log.force[:, 1])
    np.testing.assert_array_equal(second.p_supply, log.p_supply)
    assert log.cylinder(0).x[0, 0] == log.x[0, 0] and log.cylinder(2).x[0, 0] == log.x[0, 2]
    bare = Log(t=log.t, u_valve=log.u_valve, x=log.x)
    assert bare.cylinder(2).p_A is None and bare.cylinder(2).force is None
    for bad in (-1, 3):
        with pytest.raises(LogError, match=f"cylinder {bad + 1} requested, the log has 3"):
            log.cylinder(bad)


def test_segment_cuts_every_column():
    log = _three(6)
    part = log.segment(2, 5)
    assert len(part.t) == 3 and part.t[0] == log.t[2]
    for name in ("u_valve", "x", "p_A", "p_B", "force", "p_supply"):
        np.testing.assert_array_equal(getattr(part, name), getattr(log, name)[2:5])
    assert len(log.segment(4).t) == 2
    assert Log(t=log.t, u_valve=log.u_valve, x=log.x).segment(1, 3).p_supply is None


def test_columns_named_and_ordered_by_the_format():
    log = _three(4)
    names = list(log.columns())
    assert names == [
        "time_s", "u_valve1_V", "u_valve2_V", "u_valve3_V", "x1_m", "x2_m", "x3_m", "pA1_Pa", "pA2_Pa",
        "pA3_Pa", "pB1_Pa", "pB2_Pa", "pB3_Pa", "force1_N", "force2_N", "force3_N", "ps_Pa",
    ]
    np.testing.assert_array_equal(log.columns()["force3_N"], log.force[:, 2])
    np.testing.assert_array_equal(log.columns()["ps_Pa"], log.p_supply)
    one = log.cylinder(0)
    assert list(Log(t=one.t, u_valve=one.u_valve, x=one.x).columns()) == ["time_s", "u_valve_V", "x_m"]


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_every_column_round_trips(tmp_path, suffix):
    log = _three(6)
    path = tmp_path / f"three{suffix}"
    write_log(log, path)
    back = read_log(path)
    assert back.source == str(path)
    for name in ("t", "u_valve", "x", "p_A", "p_B", "force", "p_supply"):
        # CSV keeps 9 significant digits (fmt %.9g): 1e-9 relative.
        np.testing.assert_allclose(getattr(back, name), getattr(log, name), rtol=1e-9)
    if suffix == ".csv":
        first = path.read_text().splitlines()[1].split(",")
        assert first[0] == "0" and len(first) == 17


def test_unknown_suffix_is_refused(tmp_path):
    with pytest.raises(LogError, match=r"unknown log suffix '\.txt'"):
        write_log(_three(), tmp_path / "log.txt")
    (tmp_path / "log.txt").write_text("time_s,u_valve_V,x_m\n0,5,0.5\n0.01,5,0.5\n")
    with pytest.raises(LogError, match=r"unknown log suffix '\.txt'"):
        read_log(tmp_path / "log.txt")
    with pytest.raises(LogError, match="no such log file"):
        read_log(tmp_path / "missing.csv")


def test_csv_header_spaces_and_field_counts(tmp_path):
    ok = read_log(_write(tmp_path, " time_s , u_valve_V ,x_m", [(0, 5, 0.5), (0.01, 5, 0.5)]))
    assert ok.x.shape == (2, 1)
    with pytest.raises(LogError, match=r"row 2 \(line 3\) has 2 fields, the header has 3"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5), (0.01, 5)]))
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(LogError, match="empty file"):
        read_log(tmp_path / "empty.csv")
    with pytest.raises(LogError, match=r"row 1 \(line 2\), column 'x_m': 'a' is not a number"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, "a"), (0.01, 5, 0.5)]))


def test_npz_columns_must_be_1d_of_one_length(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, time_s=np.arange(4) * 0.01, u_valve_V=np.full(4, 5.0), x_m=np.full(3, 0.5))
    with pytest.raises(LogError, match=r"column 'x_m' has shape \(3,\): every column must be 1-D with 4 rows"):
        read_log(path)
    np.savez(path, time_s=np.arange(4) * 0.01, u_valve_V=np.full((4, 1), 5.0), x_m=np.full(4, 0.5))
    with pytest.raises(LogError, match=r"column 'u_valve_V' has shape \(4, 1\)"):
        read_log(path)
    np.savez(path, time_s=np.arange(4) * 0.01, u_valve_V=np.full(4, 5.0), x_m=np.full(4, 0.5))
    assert read_log(path).x.shape == (4, 1)


@pytest.mark.parametrize(
    "header, message",
    [
        ("time_s,u_valve_V,x_V", "unknown column 'x_V' (column 3)"),  # the unit must be the key's
        ("time_s,u_valve1_V,x_m", "mixes numbered and unnumbered"),
        ("t_s,u_valve_V,x_m", "unknown column 't_s' (column 1)"),
        ("u_valve_V,x_m,ps_Pa", "missing column 'time_s'"),
        ("time_s,u_valve1_V,x1_m,u_valve2_V", "missing column 'x2_m'"),
        ("time_s,x1_m", "missing column 'u_valve1_V'"),
        ("time_s,u_valve_V", "missing column 'x_m'"),
        ("time_s,u_valve1_V,x1_m,u_valve2_V,x2_m,pA2_Pa", "column 'pA' given for some cylinders only"),
        ("time_s,u_valve1_V,x1_m,u_valve2_V,x2_m,force1_N", "column 'force' given for some cylinders only"),
    ],
)
def test_header_rules(tmp_path, header, message):
    rows = [tuple(0.01 * r if c == 0 else 0.5 for c in range(len(header.split(",")))) for r in range(3)]
    with pytest.raises(LogError) as err:
        read_log(_write(tmp_path, header, rows))
    assert message in str(err.value)


def test_ps_and_numbered_three_cylinders(tmp_path):
    header = "time_s,ps_Pa," + ",".join(f"u_valve{i}_V,x{i}_m,pB{i}_Pa" for i in (1, 2, 3))
    rows = [(0.01 * r, 7e5 + r, 5, 0.1, 3e5, 5, 0.2, 3e5, 5, 0.3 + 0.01 * r, 3e5) for r in range(3)]
    log = read_log(_write(tmp_path, header, rows))
    assert log.n == 3 and log.p_A is None and log.force is None
    np.testing.assert_array_equal(log.p_supply, [7e5, 7e5 + 1, 7e5 + 2])
    np.testing.assert_array_equal(log.x[:, 2], [0.3, 0.31, 0.32])
    np.testing.assert_array_equal(log.p_B[:, 1], [3e5] * 3)


def test_pressure_columns_read_per_cylinder(tmp_path):
    rows = [(0.01 * r, 5.0, 0.5, 2e5 + r, 3e5 - r, 1.5 * r) for r in range(3)]
    log = read_log(_write(tmp_path, "time_s,u_valve_V,x_m,pA_Pa,pB_Pa,force_N", rows))
    np.testing.assert_array_equal(log.p_A[:, 0], [2e5, 2e5 + 1, 2e5 + 2])
    np.testing.assert_array_equal(log.p_B[:, 0], [3e5, 3e5 - 1, 3e5 - 2])
    np.testing.assert_array_equal(log.force[:, 0], [0.0, 1.5, 3.0])
    assert log.p_supply is None


def test_at_least_two_rows(tmp_path):
    with pytest.raises(LogError, match="1 data rows; need at least 2"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5)]))
    assert len(read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5), (0.01, 5, 0.5)])).t) == 2


def test_non_finite_named_at_its_cell(tmp_path):
    rows = [(0, 5, 0.5), (0.01, 5, 0.5), (0.02, 5, "inf"), (0.03, "nan", 0.5)]
    with pytest.raises(LogError, match=r"row 3 \(line 4\), column 'x_m': inf"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", rows))


def test_npz_rows_have_no_line_numbers(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, time_s=np.array([0, 0.01, 0.01, 0.03]), u_valve_V=np.full(4, 5.0), x_m=np.full(4, 0.5))
    with pytest.raises(LogError) as err:
        read_log(path)
    assert f"{path}: row 3, column 'time_s': time 0.01 s is duplicated (previous 0.01 s)" in str(err.value)


def test_decreasing_time_named(tmp_path):
    rows = [(0, 5, 0.5), (0.01, 5, 0.5), (0.005, 5, 0.5)]
    with pytest.raises(LogError, match=r"row 3 \(line 4\), column 'time_s': time 0.005 s is decreasing \(previous 0.01 s\)"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", rows))


def test_gap_limit_is_one_and_a_half_median_steps(tmp_path):
    # Steps of 10 ms: a step of 14.9 ms is allowed, 15.1 ms is a gap (GAP_FACTOR = 1.5).
    assert GAP_FACTOR == 1.5
    base = [0.0, 0.01, 0.02, 0.03, 0.04]
    ok = base + [0.04 + 0.0149, 0.0649]
    assert len(read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(t, 5, 0.5) for t in ok])).t) == 7
    bad = base + [0.04 + 0.0151, 0.0651]
    with pytest.raises(LogError, match=r"row 6 \(line 7\), column 'time_s': gap of 0.0151 s before this row \(median step 0.01 s"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(t, 5, 0.5) for t in bad]))


def test_valve_range_inclusive(tmp_path):
    ok = [(0, 0.0, 0.5), (0.01, 10.0, 0.5)]
    assert read_log(_write(tmp_path, "time_s,u_valve_V,x_m", ok)).u_valve[:, 0].tolist() == [0.0, 10.0]
    for bad in (-0.001, 10.001):
        with pytest.raises(LogError, match=r"row 2 \(line 3\), column 'u_valve_V': valve voltage"):
            read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5), (0.01, bad, 0.5)]))


def test_second_cylinder_checked_too(tmp_path):
    header = "time_s,u_valve1_V,x1_m,u_valve2_V,x2_m"
    with pytest.raises(LogError, match=r"column 'u_valve2_V': valve voltage 11 V"):
        read_log(_write(tmp_path, header, [(0, 5, 0.5, 5, 0.5), (0.01, 5, 0.5, 11, 0.5)]))
    with pytest.raises(LogError, match=r"column 'x2_m': position 1.3 m"):
        read_log(_write(tmp_path, header, [(0, 5, 0.5, 5, 0.5), (0.01, 5, 0.5, 5, 1.3)]))
    with pytest.raises(LogError, match=r"column 'pA2_Pa': pressure 0 Pa"):
        read_log(_write(tmp_path, header + ",pA1_Pa,pA2_Pa", [(0, 5, 0.5, 5, 0.5, 1e5, 1e5), (0.01, 5, 0.5, 5, 0.5, 1e5, 0)]))


def test_stroke_with_its_tolerance(tmp_path):
    # [0, stroke] widened by STROKE_TOLERANCE (5 mm) on both ends.
    tol = STROKE_TOLERANCE
    ok = [(0, 5, -tol + 1e-6), (0.01, 5, 1.2 + tol - 1e-6)]
    assert read_log(_write(tmp_path, "time_s,u_valve_V,x_m", ok)).x.shape == (2, 1)
    for bad in (-tol - 1e-6, 1.2 + tol + 1e-6):
        with pytest.raises(LogError, match=r"row 2 \(line 3\), column 'x_m': position .* outside the stroke \[0, 1.2\] m"):
            read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5), (0.01, 5, bad)]))
    # A shorter stroke is the caller's: 0.6 m is outside a 0.5 m stroke.
    with pytest.raises(LogError, match=r"outside the stroke \[0, 0.5\] m"):
        read_log(_write(tmp_path, "time_s,u_valve_V,x_m", [(0, 5, 0.5), (0.01, 5, 0.6)]), stroke=0.5)


@pytest.mark.parametrize("column", ["pA_Pa", "pB_Pa"])
def test_pressures_absolute(tmp_path, column):
    with pytest.raises(LogError, match=rf"row 2 \(line 3\), column '{column}': pressure 0 Pa must be absolute"):
        read_log(_write(tmp_path, f"time_s,u_valve_V,x_m,{column}", [(0, 5, 0.5, 1e5), (0.01, 5, 0.5, 0.0)]))
    assert read_log(_write(tmp_path, f"time_s,u_valve_V,x_m,{column}", [(0, 5, 0.5, 1e5), (0.01, 5, 0.5, 1.0)])).n == 1


def _one(u, x):
    u, x = np.asarray(u, float), np.asarray(x, float)
    return Log(t=np.arange(len(u)) * 0.01, u_valve=u[:, None], x=x[:, None])


def _moving(n):
    return 0.3 + 0.1 * np.arange(n) * ENCODER_STEP


def test_short_log_warned_below_min_duration():
    # 500 samples of 10 ms are 5.00 s: not shorter than 5 s; 499 samples are.
    u = 5.0 + 0.5 * np.sin(np.arange(500))
    assert not any("long" in w for w in excitation_warnings(_one(u, _moving(500))))
    w = excitation_warnings(_one(u[:499], _moving(499)))
    assert "log is 4.99 s long: shorter than the 5 s this fit needs" in w
    assert not any("long" in w for w in excitation_warnings(_one(u[:499], _moving(499)), min_duration=4.9))


def test_saturation_share_limit():
    # Saturated: u <= 0.05 or >= 9.95 V; warned above 95 % of the samples.
    n = 1000
    x = 0.3 + 0.05 * np.sin(np.arange(n) / 50)
    for level in (0.05, 9.95):
        u = np.full(n, level)
        u[:49] = 7.0
        assert "valve saturated in 95 % of samples: no information on the valve's metering" in excitation_warnings(_one(u, x))
        u[:51] = 7.0
        assert not any("saturated" in w for w in excitation_warnings(_one(u, x)))
    assert not any("saturated" in w for w in excitation_warnings(_one(np.full(n, 9.94), x)))
    assert not any("saturated" in w for w in excitation_warnings(_one(np.full(n, 0.06), x)))


def test_closed_share_limit():
    n = 1000
    x = 0.3 + 0.05 * np.sin(np.arange(n) / 50)
    u = np.full(n, 5.009)
    u[:49] = 7.0
    assert "valve closed (5 V) in 95 % of samples: nothing excites the actuator" in excitation_warnings(_one(u, x))
    u[:51] = 7.0
    assert not any("closed" in w for w in excitation_warnings(_one(u, x)))
    assert not any("closed" in w for w in excitation_warnings(_one(np.full(n, 5.011), x)))


def test_motion_needs_five_encoder_counts():
    n = 600
    u = 5.0 + 2.0 * np.sign(np.sin(np.arange(n) / 30))
    short = np.r_[np.full(n // 2, 0.5), np.full(n - n // 2, 0.5 + 4.9 * ENCODER_STEP)]
    assert f"no motion: the position spans {1e3 * 4.9 * ENCODER_STEP:.2f} mm (< 5 encoder counts of 0.368 mm)" in excitation_warnings(_one(u, short))
    enough = np.r_[np.full(n // 2, 0.5), np.full(n - n // 2, 0.5 + 5.1 * ENCODER_STEP)]
    assert not any("motion" in w for w in excitation_warnings(_one(u, enough)))


def _stuck(*holds, u_still=7.0, at=0.5, stroke=1.2):
    """A log that moves, then holds one reading ``hold`` samples with the valve at ``u_still``
    (for each of ``holds``, moving 5 cm between them)."""
    xs, us = [], []
    for k, hold in enumerate(holds):
        level = at + 0.05 * k
        ramp = level - 0.05 * (1.0 - np.arange(101) / 100)  # its last sample is the held reading
        xs += [ramp, np.full(hold, level)]
        us += [np.full(101, 5.5), np.full(hold, u_still)]
    xs.append(at + 0.05 * (len(holds) - 1) - 0.001 * np.arange(1, 400))
    us.append(np.full(399, 4.5))
    return excitation_warnings(_one(np.concatenate(us), np.concatenate(xs)), stroke=stroke)


def test_stuck_encoder_longer_than_a_second():
    assert "encoder stuck: the reading did not change for 1.01 s with the valve more than 1 V open" in _stuck(101)
    assert not any("stuck" in w for w in _stuck(100))
    # Two holds of 0.8 s with motion between: the run restarts, so no warning.
    assert not any("stuck" in w for w in _stuck(80, 80))
    assert any("stuck" in w for w in _stuck(80, 120))


def test_stuck_only_with_the_valve_open_and_away_from_the_stops():
    assert any("stuck" in w for w in _stuck(200, u_still=6.01))
    assert any("stuck" in w for w in _stuck(200, u_still=3.99))
    assert not any("stuck" in w for w in _stuck(200, u_still=6.0))
    assert not any("stuck" in w for w in _stuck(200, u_still=4.0))
    # Held within 1 cm of an end stop: the piston is at the stop, not the encoder stuck.
    assert not any("stuck" in w for w in _stuck(200, at=0.0095))
    assert any("stuck" in w for w in _stuck(200, at=0.0105))
    assert not any("stuck" in w for w in _stuck(200, at=0.591, stroke=0.6))
    assert any("stuck" in w for w in _stuck(200, at=0.589, stroke=0.6))


def test_header_rules_more(tmp_path):
    # No cylinder column at all: one cylinder is expected, named without a number.
    with pytest.raises(LogError, match="missing column 'u_valve_V'"):
        read_log(_write(tmp_path, "time_s,ps_Pa", [(0, 7e5), (0.01, 7e5)]))
    with pytest.raises(LogError, match="column 'pB' given for some cylinders only"):
        read_log(_write(tmp_path, "time_s,u_valve1_V,x1_m,u_valve2_V,x2_m,pB1_Pa", [(0.01 * r, 5, 0.5, 5, 0.5, 1e5) for r in range(3)]))
    # Header errors name the file.
    path = _write(tmp_path, "time_s,u_valve_V,x_V", [(0, 5, 0.5), (0.01, 5, 0.5)])
    with pytest.raises(LogError, match=rf"^{path}: unknown column 'x_V'"):
        read_log(path)


def test_npz_edge_cases(tmp_path):
    path = tmp_path / "empty.npz"
    np.savez(path)
    with pytest.raises(LogError, match="missing column 'time_s'"):
        read_log(path)
    # Integer columns are read as floats, like the CSV's.
    np.savez(path, time_s=np.arange(3), u_valve_V=np.array([5, 6, 5]), x_m=np.array([0, 1, 1]))
    log = read_log(path)
    assert log.t.dtype == float and log.x.dtype == float and log.u_valve.dtype == float
    # Object arrays are refused unread (no pickles are loaded from a log file).
    np.savez(path, time_s=np.array([0.0, 0.01], dtype=object), u_valve_V=np.full(2, 5.0), x_m=np.full(2, 0.5))
    with pytest.raises(ValueError, match="allow_pickle"):
        read_log(path)


def test_duration_limit_exact():
    # 8 samples 0.5 s apart last exactly 4.0 s: not shorter than a 4.0 s minimum.
    log = _one(np.full(8, 7.0), np.linspace(0.3, 0.5, 8))
    log = Log(t=np.arange(8) * 0.5, u_valve=log.u_valve, x=log.x)
    assert not any("long" in w for w in excitation_warnings(log, min_duration=4.0))
    assert any("4.00 s long" in w for w in excitation_warnings(log, min_duration=4.5))


def test_share_limits_exact():
    # Exactly 95 % (950 of 1000) is not "in more than 95 %" of the samples.
    n = 1000
    x = 0.3 + 0.05 * np.sin(np.arange(n) / 50)
    u = np.full(n, 10.0)
    u[:50] = 7.0
    assert not any("saturated" in w for w in excitation_warnings(_one(u, x)))
    u = np.full(n, 5.0)
    u[:50] = 7.0
    assert not any("closed" in w for w in excitation_warnings(_one(u, x)))


def test_five_encoder_counts_is_motion():
    # Encoder readings are whole counts: a span of exactly 5 counts is motion.
    n = 600
    u = 5.0 + 2.0 * np.sign(np.sin(np.arange(n) / 30))
    x = np.r_[np.zeros(n // 2), np.full(n - n // 2, 5 * ENCODER_STEP)]
    assert not any("motion" in w for w in excitation_warnings(_one(u, x)))


def test_stuck_from_the_first_sample():
    # Held from sample 0 for 101 samples: 100 unchanged differences, 1.00 s: not more than 1 s.
    x = np.r_[np.full(101, 0.5), 0.5 - 0.001 * np.arange(1, 300)]
    u = np.r_[np.full(101, 7.0), np.full(299, 4.5)]
    assert not any("stuck" in w for w in excitation_warnings(_one(u, x)))


def test_default_stroke_is_the_thesis_cylinders():
    # 1.2 m (Table B.1): a reading held at 1.195 m is at the extended stop, not stuck.
    assert not any("stuck" in w for w in _stuck(200, at=1.195, stroke=1.2))
    x = np.r_[1.145 + 0.0005 * np.arange(101), np.full(200, 1.195), 1.195 - 0.001 * np.arange(1, 400)]
    u = np.r_[np.full(101, 5.5), np.full(200, 7.0), np.full(399, 4.5)]
    assert not any("stuck" in w for w in excitation_warnings(_one(u, x)))
