"""Platform kinematics (thesis 7.1) against hand derivations, the printed equations and
rotation algebra done independently with scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msplab import compiled
from msplab.models import kinematics as kin
from msplab.models.parameters import preset

GEO = preset("thesis").geometry
DEG = math.pi / 180


def test_zero_pose_gives_the_strokes_of_table_b3_by_hand():
    # H = roll = pitch = 0: h = h0, a = b = 0 (7.7, 7.8). Cylinder 1's top is at (-L1, h0),
    # its foot at (-L2, 0): P1 = sqrt((L2 - L1)^2 + h0^2) = sqrt(0.156^2 + 1.49233^2)
    # = sqrt(0.024336 + 2.2270488289) = sqrt(2.2513848289) = 1.5004615 m, so
    # p1 = P1 - p0 = 1.5004615 - 1.4985 = 0.0019615 m; cylinder 2 mirrors it.
    # Cylinder 3: top at (L3, h0), foot at (L4, 0): P3 = sqrt(0.1421^2 + 1.49233^2)
    # = sqrt(0.02019241 + 2.2270488289) = sqrt(2.2472412389) = 1.4990801 m, p3 = 0.0005801 m.
    # So Table B.3's h0 is the centre height at ~1.96 mm / 0.58 mm stroke, not exactly zero.
    p1, p2, p3 = kin.inverse(0.0, 0.0, 0.0)
    assert float(p1) == pytest.approx(0.0019615, abs=1e-7)
    assert float(p2) == pytest.approx(0.0019615, abs=1e-7)
    assert float(p3) == pytest.approx(0.0005801, abs=1e-7)
    assert float(p1) == pytest.approx(math.hypot(GEO.L2 - GEO.L1, GEO.h0) - GEO.p0, abs=1e-15)


def _printed_lengths(H, roll_p, pitch_p):
    """(7.14)-(7.16) as printed, with (7.20)'s cos(alpha) -> cos(pitch) and H^2 -> h^2."""
    g, h = GEO, GEO.h0 + H
    s, c, sp, cp = np.sin(roll_p), np.cos(roll_p), np.sin(pitch_p), np.cos(pitch_p)
    common = g.L1**2 + g.L2**2 + h**2 - 2 * g.L1 * g.L2 * c + g.L3**2 * sp**2 * s**2
    P1 = np.sqrt(common - 2 * g.L1 * g.L3 * c * sp * s + 2 * g.L2 * g.L3 * sp * s - 2 * h * g.L1 * s)
    P2 = np.sqrt(common + 2 * g.L1 * g.L3 * c * sp * s - 2 * g.L2 * g.L3 * sp * s + 2 * h * g.L1 * s)
    P3 = np.sqrt(g.L3**2 * cp**2 - 2 * g.L3 * g.L4 * cp + g.L4**2 + g.L3**2 * sp**2 * c**2
                 + 2 * h * g.L3 * sp * c + h**2)
    return P1, P2, P3


def test_leg_lengths_match_printed_7_14_to_7_16():
    rng = np.random.default_rng(4)
    H, pitch, roll = rng.uniform(0.3, 0.9, 200), rng.uniform(-0.3, 0.3, 200), rng.uniform(-0.3, 0.3, 200)
    fun = kin.inverse_function()
    out = [np.asarray(o).ravel() for o in fun.map(200)(H[None], pitch[None], roll[None])]
    strokes, p_roll, p_pitch = out[:3], out[3], out[4]
    for mine, printed in zip(strokes, _printed_lengths(H, p_roll, p_pitch)):
        np.testing.assert_allclose(mine + GEO.p0, printed, rtol=0, atol=1e-12)


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


@pytest.mark.parametrize("pitch, roll", [(12.0, -17.0), (-25.0, 20.0), (5.0, 0.0), (0.0, -8.0)])
def test_corrected_7_12_rebuilds_the_7_11_matrix(pitch, roll):
    # (7.11) is Rx(roll) Ry(pitch) (active rotations, ship angles). A 3-1-2 DCM with angles
    # (yaw, r, p) is Ry(-p) Rx(-r) Rz(-yaw); the extracted platform angles must rebuild (7.11).
    pitch, roll = pitch * DEG, roll * DEG
    r711 = _rx(roll) @ _ry(pitch)
    out = [float(v) for v in kin.inverse_function()(0.6, pitch, roll)]
    p_roll, p_pitch, p_yaw = out[3:6]
    np.testing.assert_allclose(_ry(-p_pitch) @ _rx(-p_roll) @ _rz(-p_yaw), r711, atol=1e-14)
    # the platform angles point the opposite way to the ship's (fig. 7.3): exactly so about one axis
    assert np.sign(p_roll) == -np.sign(roll) and np.sign(p_pitch) == -np.sign(pitch)
    if pitch == 0 or roll == 0:
        assert (p_roll, p_pitch, p_yaw) == pytest.approx((-roll, -pitch, 0.0), abs=1e-15)


def test_forward_inverse_round_trip_over_the_whole_workspace():
    # roll and pitch over the full +-30 degree lock-down, heave over everything the strokes
    # allow at that attitude (kinematics.heave_limits), boundaries included
    angles = np.linspace(-30, 30, 13) * DEG
    pitch, roll = (a.ravel() for a in np.meshgrid(angles, angles, indexing="ij"))
    lowest, highest = kin.heave_limits(pitch, roll)
    ok = highest > lowest
    assert ok.sum() >= 150  # most of the lock-down square is reachable at some heave
    frac = np.linspace(0, 1, 9)
    H = (lowest[ok, None] + 1e-9 + frac * (highest[ok, None] - lowest[ok, None] - 2e-9)).ravel()
    P = np.repeat(pitch[ok], frac.size)
    R = np.repeat(roll[ok], frac.size)
    shown = kin.forward(*kin.inverse(H, P, R))
    assert np.max(np.abs(shown.heave - H)) < 1e-9
    assert np.max(np.abs(shown.pitch - P)) < 1e-9
    assert np.max(np.abs(shown.roll - R)) < 1e-9
    strokes = np.vstack(kin.inverse(H, P, R))
    assert strokes.min() == pytest.approx(0.0, abs=1e-8) and strokes.max() == pytest.approx(1.2, abs=1e-8)


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_pure_roll_or_pure_pitch_gives_no_sway_or_yaw(axis):
    angles = np.linspace(-25, 25, 11) * DEG
    zero = np.zeros_like(angles)
    pitch, roll = (zero, angles) if axis == "roll" else (angles, zero)
    shown = kin.forward(*kin.inverse(0.6, pitch, roll))
    assert np.max(np.abs(shown.sway)) < 1e-12  # (7.8): b = L3 sin(pitch) sin(roll)
    assert np.max(np.abs(shown.yaw)) < 1e-12


def test_combined_roll_and_pitch_couple_as_rotation_algebra_says():
    roll = np.linspace(-20, 20, 9) * DEG
    pitch = np.linspace(-20, 20, 9) * DEG
    grid = kin.coupling(roll, pitch, heave=0.6)
    for i, r in enumerate(roll):
        for j, p in enumerate(pitch):
            # independent: scipy decomposes the ship attitude (z-y-x) as z-x-y, drops the z
            # turn the platform cannot make, and reads the realised attitude back as z-y-x
            psi, r312, p312 = Rotation.from_euler("ZYX", [0, p, r]).as_euler("ZXY")
            yaw, p_back, r_back = Rotation.from_euler("ZXY", [0, r312, p312]).as_euler("ZYX")
            assert (p_back, r_back) == pytest.approx((p, r), abs=1e-12)
            assert grid.yaw[i, j] == pytest.approx(yaw, abs=1e-12)
            assert grid.sway[i, j] == pytest.approx(GEO.L3 * math.sin(r312) * math.sin(p312), abs=1e-12)
    # "small at reduced angles" (7.1.4): within the corvette's +-8 degrees, under 25 mm and 1.2 deg
    small = kin.coupling(np.linspace(-8, 8, 9) * DEG, np.linspace(-8, 8, 9) * DEG)
    assert np.abs(small.sway).max() == pytest.approx(GEO.L3 * math.sin(8 * DEG) ** 2, rel=0.01)  # ~21.8 mm
    assert np.abs(small.sway).max() < 0.025
    assert math.degrees(np.abs(small.yaw).max()) < 1.2


def test_stroke_jacobian_at_0_6_m_by_hand_and_by_differences():
    # At zero attitude, h = h0 + 0.6: dP1/dh = h/P1, dP1/d(platform roll) = -h L1/P1
    # (from (7.14) at roll = pitch = 0), dP3/d(platform pitch) = h L3/P3, dP3/dh = h/P3;
    # platform roll = -ship roll and platform pitch = -ship pitch to first order. Inverting:
    # dH/dp1 = P1/(2h), droll/dp1 = P1/(2 h L1), dpitch/dp3 = -P3/(h L3),
    # dpitch/dp1 = (h/P3) (P1/(2h)) / (h L3/P3) = P1/(2 h L3).
    h = GEO.h0 + 0.6
    P1, P3 = math.hypot(GEO.L2 - GEO.L1, h), math.hypot(GEO.L4 - GEO.L3, h)
    J = kin.stroke_jacobian(0.6, 0.0, 0.0)[0]
    expected = np.array([
        [P1 / (2 * h), P1 / (2 * h), 0.0],
        [P1 / (2 * h * GEO.L3), P1 / (2 * h * GEO.L3), -P3 / (h * GEO.L3)],
        [P1 / (2 * h * GEO.L1), -P1 / (2 * h * GEO.L1), 0.0],
    ])
    np.testing.assert_allclose(J, expected, atol=1e-12)
    # and at a tilted pose against central differences of the forward solve
    q = (0.5, 7 * DEG, -9 * DEG)
    p = np.array([float(v) for v in kin.inverse(*q)])
    eps = 1e-6
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = eps
        up, down = kin.forward(*(p + dp)), kin.forward(*(p - dp))
        fd = [(float(getattr(up, k)) - float(getattr(down, k))) / (2 * eps) for k in ("heave", "pitch", "roll")]
        np.testing.assert_allclose(kin.stroke_jacobian(*q)[0][:, j], fd, atol=1e-7)


def test_mid_heave_puts_cylinders_one_and_two_at_mid_stroke():
    # sqrt((p0 + 0.6)^2 - (L2 - L1)^2) - h0 = sqrt(4.40370225 - 0.024336) - 1.49233 = 0.600364 m
    H = kin.mid_heave()
    assert H == pytest.approx(0.600364, abs=1e-6)
    p1, p2, _ = kin.inverse(H, 0.0, 0.0)
    assert float(p1) == pytest.approx(0.6, abs=1e-12) and float(p2) == pytest.approx(0.6, abs=1e-12)


def test_workspace_errors_name_the_sample_and_the_excess():
    heave = np.full(8, 0.6)
    heave[5] = 1.25  # zero attitude: p1 = sqrt(0.156^2 + 2.74233^2) - 1.4985 = 1.24826 m
    with pytest.raises(kin.WorkspaceError, match=r"sample 5: p1 = 1\.24826 m is above .* by 0\.0482"):
        kin.inverse(heave, 0.0, 0.0)
    with pytest.raises(kin.WorkspaceError, match=r"sample 2: pitch = 31 deg .* by 1 deg"):
        kin.inverse(0.6, np.array([0.0, 10.0, 31.0]) * DEG, 0.0)
    with pytest.raises(kin.WorkspaceError, match=r"sample 3: p3 = 1\.25 m .* by 0\.05 m"):
        kin.forward(0.6, 0.6, [0.6, 0.6, 0.6, 1.25])
    with pytest.raises(kin.WorkspaceError, match=r"sample 0: p2 = -0\.01 m is below"):
        kin.forward(0.6, -0.01, 0.6)
    # strokes inside their range can still tilt the platform beyond the lock-down
    with pytest.raises(kin.WorkspaceError, match=r"sample 0: pitch = .* deg is (above|below) the allowed \[-30, 30\]"):
        kin.forward(0.0, 0.0, 0.8)
    with pytest.raises(ValueError, match=r"heave\[1\] = nan"):
        kin.inverse([0.6, float("nan")], 0.0, 0.0)


def test_forward_keeps_the_input_shape():
    p = np.full((4, 5), 0.6)
    shown = kin.forward(p, p, p)
    assert shown.heave.shape == (4, 5) and shown.sway.shape == (4, 5)
    assert float(kin.forward(0.6, 0.6, 0.6).heave) == pytest.approx(kin.mid_heave(), abs=1e-12)


@pytest.mark.skipif(compiled.c_compiler() is None, reason="no C compiler")
def test_compiled_forward_agrees_with_interpreted():
    rng = np.random.default_rng(9)
    H, pitch, roll = rng.uniform(0.35, 0.85, 1234), rng.uniform(-0.3, 0.3, 1234), rng.uniform(-0.3, 0.3, 1234)
    strokes = kin.inverse(H, pitch, roll)
    compiled, interpreted = kin.forward(*strokes, jit=True), kin.forward(*strokes, jit=False)
    for name in ("heave", "pitch", "roll", "yaw", "sway"):
        np.testing.assert_allclose(getattr(compiled, name), getattr(interpreted, name), rtol=0, atol=1e-14)
    assert np.max(np.abs(compiled.roll - roll)) < 1e-12
