"""The platform controller of thesis 7.2 with the master node's lock-down (4.1).

Sources: Table 7.1 (per-cylinder values), the lock-down rule of 4.1 (roll or pitch beyond
30 degrees: all valves closed, commands ignored until back inside), the kinematics'
own inverse/forward pair (msplab.models.kinematics), and Table 7.1's offsets read back
from the twin's cylinders by the open-loop ramp of fig. 5.9.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, openloop
from msplab.models import kinematics
from msplab.models.parameters import preset
from msplab.platform import ControllerError
from msplab.platform.platform_controller import PlatformController
from msplab.twin import cylinder_actuators

H = kinematics.mid_heave()


def _strokes(heave, pitch, roll):
    """Strokes without the inverse's workspace checks (to reach beyond the lock-down)."""
    return np.array([float(v) for v in kinematics.inverse_function()(heave, pitch, roll)[:3]])


def test_cylinders_take_table_7_1():
    pc = PlatformController.from_params("thesis")
    got = [(c.settings.phi, c.settings.V_hi, c.settings.V_low) for c in pc.cylinders]
    assert got == [(250.0, 0.74, 0.58), (320.0, 0.5, 0.55), (200.0, 0.55, 0.78)]


def test_stroke_references_and_attitude_round_trip():
    pc = PlatformController.from_params()
    ref = np.array([[H, 0.0, 0.0], [H + 0.1, math.radians(5), math.radians(-3)]])
    strokes = pc.stroke_references(ref)
    np.testing.assert_allclose(strokes, np.column_stack(kinematics.inverse(*ref.T)), atol=1e-12)
    np.testing.assert_allclose(strokes[0], 0.6, atol=2e-3)  # mid heave: all near mid-stroke
    for row, s in zip(ref, strokes):
        np.testing.assert_allclose(pc.attitude(s), row, atol=1e-9)


def test_reference_outside_workspace_names_sample():
    pc = PlatformController.from_params()
    ref = np.array([[H, 0.0, 0.0], [H, 0.0, 0.0], [H + 0.7, 0.0, 0.0]])
    with pytest.raises(ControllerError, match="sample 2"):
        pc.stroke_references(ref)
    with pytest.raises(ControllerError, match="t = 1.50 s.*sample 0.*pitch"):
        pc.step(1.5, np.full(3, 0.6), np.array([H, math.radians(35), 0.0]))
    # inside [0, 1.2] m but within the 10 mm margin of the end stop: the stroke limit names p_i
    g = preset("thesis").geometry
    heave = math.sqrt((g.p0 + 1.195) ** 2 - (g.L2 - g.L1) ** 2) - g.h0  # p1 = p2 = 1.195 m, (7.14)
    with pytest.raises(ControllerError, match=r"needs p\d = .* outside the stroke limits \[0.01, 1.19\] m"):
        pc.stroke_references(np.array([[heave, 0.0, 0.0]]))
    with pytest.raises(ControllerError, match="measured p2 = nan"):
        pc.step(0.0, np.array([0.6, math.nan, 0.6]), np.array([H, 0.0, 0.0]))


def test_lockdown_closes_every_valve_and_recovers():
    # 4.1: beyond 30 degrees of roll or pitch all valves 5 V, PC commands ignored until back inside
    pc = PlatformController.from_params()
    ref = np.array([H + 0.05, 0.0, 0.0])  # asks every cylinder to move
    inside = _strokes(H, 0.0, math.radians(29.0))
    outside_roll = _strokes(H, 0.0, math.radians(31.0))
    outside_pitch = _strokes(H, math.radians(-31.0), 0.0)
    assert not np.allclose(pc.step(0.00, inside, ref), 5.0)
    assert not pc.locked
    for k, y in enumerate([outside_roll] * 5 + [outside_pitch] * 5):
        np.testing.assert_array_equal(pc.step(0.01 * (k + 1), y, ref), np.full(3, 5.0))
        assert pc.locked
    assert math.degrees(abs(pc.measured[1])) == pytest.approx(31.0, abs=1e-6)
    u = pc.step(0.11, inside, ref)
    assert not pc.locked and pc.lockdowns == 1 and np.all(u != 5.0)


def test_twin_cylinders_open_at_table_7_1_offsets():
    """The platform twin's cylinders have their dead band moved to Table 7.1's offsets (a
    first-order shift that ignores how gravity and friction move the reading): a calibration,
    so what the ramp test of fig. 5.9 (0.1 V/s until 2.5 cm/s) reads back is pinned as a
    regression, to the ramp's 1 mV per sample. The read-back lies 3-24 mV from Table 7.1
    (0.74/0.58, 0.50/0.55, 0.55/0.78 V): the shift's own error, not a measurement."""
    params = preset("thesis")
    read_back = [(0.747, 0.557), (0.505, 0.555), (0.556, 0.756)]  # this commit's calibration
    for act, cyl, pinned in zip(cylinder_actuators(params), params.cylinders, read_back):
        plant = twin.Twin([act])
        for direction, table, value in (("up", cyl.V_hi, pinned[0]), ("down", cyl.V_low, pinned[1])):
            ex = experiments.ramp(0.1, direction, 12.0, act.stroke)
            res = plant.simulate(ex.u_valve, ex.x0)
            got = openloop.ramp_offset(ex.u_valve, res.y[1:, 0], direction)
            assert got == pytest.approx(value, abs=1.5e-3)
            assert abs(got - table) <= 0.025


def test_pipeline_references_are_ones_the_controller_takes(tmp_path):
    # The fig. 8.3 pipeline limits heave so every stroke keeps the controller's clearance;
    # through the reference file (1e-9 rounding) the controller then accepts every sample.
    from msplab.platform import ship_io, ship_pipeline, ship_synth

    motion = ship_synth.synthesise(6.0, 11.0, 300.0, seed=1)  # rough sea: heave is limited
    prep = ship_pipeline.prepare(motion)
    assert prep.limited_share > 0.0
    path = tmp_path / "ref.csv"
    ship_io.write_reference(prep.reference, path)
    ref = ship_io.read_reference(path)
    ctrl = PlatformController.from_params(preset("thesis"))
    strokes = ctrl.stroke_references(np.column_stack([ref.heave, ref.pitch, ref.roll]))
    margin = kinematics.STROKE_MARGIN
    assert strokes.min() >= margin - kinematics.STROKE_TOL
    assert strokes.max() <= 1.2 - margin + kinematics.STROKE_TOL


# --- what mutation testing showed the tests above left open ---------------------------------


@pytest.mark.parametrize("margin, ok", [(-0.01, False), (0.0, True), (0.45, True), (0.6, False), (0.7, False)])
def test_stroke_margin_range(margin, ok):
    # allowed [0, stroke / 2) with the 1.2 m stroke
    if ok:
        assert PlatformController.from_params(stroke_margin=margin).limits == pytest.approx((margin, 1.2 - margin))
    else:
        with pytest.raises(ControllerError, match="stroke_margin"):
            PlatformController.from_params(stroke_margin=margin)


@pytest.mark.parametrize("limit, ok", [(0.0, False), (math.radians(20.0), True), (math.radians(30.0), True), (math.radians(31.0), False)])
def test_lockdown_limit_range(limit, ok):
    cylinders = PlatformController.from_params().cylinders
    g = preset("thesis").geometry
    if ok:
        assert PlatformController(cylinders, g, lockdown=limit).lockdown == limit
    else:
        with pytest.raises(ControllerError, match="lockdown"):
            PlatformController(cylinders, g, lockdown=limit)


def test_another_geometry_and_parameter_set_are_used():
    import dataclasses

    params = preset("thesis")
    other = dataclasses.replace(
        params, geometry=dataclasses.replace(params.geometry, L3=1.1 * params.geometry.L3),
        cylinders=tuple(dataclasses.replace(c, phi=c.phi + 10.0) for c in params.cylinders),
    )
    pc = PlatformController.from_params(other, friction_function=False)
    assert [c.settings.phi for c in pc.cylinders] == [260.0, 330.0, 210.0]
    assert all(c.settings.friction_function is False for c in pc.cylinders)
    ref = np.array([[H + 0.1, math.radians(8), math.radians(-5)]])
    strokes = pc.stroke_references(ref)
    np.testing.assert_allclose(strokes[0], np.ravel(kinematics.inverse(*ref.T, other.geometry)), atol=1e-12)
    assert abs(strokes[0, 2] - np.ravel(kinematics.inverse(*ref.T))[2]) > 1e-3  # the geometry matters
    np.testing.assert_allclose(pc.attitude(strokes[0]), ref[0], atol=1e-9)
    pc.step(0.0, strokes[0], ref)
    np.testing.assert_array_equal(pc.stroke_reference, strokes[0])


def test_preview_is_the_longest_of_the_cylinders():
    class Lookahead:
        preview = 7

        def reset(self):
            pass

    plain = PlatformController.from_params().cylinders
    g = preset("thesis").geometry
    assert PlatformController(plain, g).preview == 1
    assert PlatformController([plain[0], Lookahead(), plain[2]], g).preview == 7


def test_single_stroke_beyond_its_limit_is_named():
    # heave +0.3 m, pitch -15 deg: p1 = p2 = 0.899 m, p3 = 1.192 m beyond 1.19 m
    pc = PlatformController.from_params()
    with pytest.raises(ControllerError, match=r"^reference sample 0: .* needs p3 = 1.192 m"):
        pc.stroke_references(np.array([[H + 0.3, math.radians(-15.0), 0.0]]))


def test_lockdowns_are_counted_and_reset():
    pc = PlatformController.from_params()
    ref = np.array([H, 0.0, 0.0])
    inside, outside = _strokes(H, 0.0, 0.0), _strokes(H, 0.0, math.radians(31.0))
    for y in (inside, outside, inside, outside, outside, inside):
        pc.step(0.0, y, ref)
    assert pc.lockdowns == 2 and pc.locked is False
    pc.step(0.0, outside, ref)
    pc.reset()
    assert pc.locked is False and pc.lockdowns == 0
    assert pc.measured.shape == (3,) and np.isnan(pc.measured).all()
    assert pc.stroke_reference.shape == (3,) and np.isnan(pc.stroke_reference).all()


def test_strokes_without_a_pose_lock_down_instead_of_raising():
    # (0, 1.2, 0) m: no platform pose has these strokes. The forward Newton solve fails; the
    # attitude must say so (NaN), the controller lock down, the forward kinematics name it.
    # (Found by mutation testing: the solver raised a RuntimeError here before.)
    class NoPreview:
        def reset(self):
            pass

        def step(self, t, y, r):
            self.seen = (t, y, np.array(r))
            return 6.0

    impossible = np.array([0.0, 1.2, 0.0])
    pc = PlatformController.from_params()
    shown = pc.attitude(impossible)
    assert shown.shape == (3,) and np.isnan(shown).all()
    np.testing.assert_array_equal(pc.step(0.0, impossible, np.array([H, 0.0, 0.0])), np.full(3, 5.0))
    assert pc.locked is True and pc.lockdowns == 1
    with pytest.raises(kinematics.WorkspaceError, match=r"sample 0: no pose found for strokes \(0, 1.2, 0\) m"):
        kinematics.forward([0.0], [1.2], [0.0])
    # cylinder controllers without a preview attribute read one row
    plain = PlatformController([NoPreview(), NoPreview(), NoPreview()], preset("thesis").geometry)
    assert plain.preview == 1
    # each gets the sample time, its measured stroke and its column of stroke references
    level = _strokes(H, 0.0, 0.0)
    np.testing.assert_array_equal(plain.step(2.5, level, np.array([H, 0.0, 0.0])), np.full(3, 6.0))
    t, y, r = plain.cylinders[2].seen
    assert t == 2.5 and y == level[2] and r.tolist() == [plain.stroke_reference[2]]


@pytest.mark.parametrize("pitch, roll", [(5.0, 3.0), (-5.0, -3.0), (5.0, -3.0), (-5.0, 3.0)])
def test_attitude_round_trip_in_every_quadrant(pitch, roll):
    # the sway b = L3 sin(pitch) sin(roll) takes either sign; the attitude does not depend on it
    pc = PlatformController.from_params()
    row = np.array([H, math.radians(pitch), math.radians(roll)])
    np.testing.assert_allclose(pc.attitude(pc.stroke_references(row[None])[0]), row, atol=1e-9)


def test_attitude_through_bound_arrays_equals_an_ordinary_call():
    # The lock-down check runs attitude() every sample on the master node, so it evaluates the
    # forward kinematics into bound arrays (compiled.BufferedCall): the same CasADi evaluation
    # as an ordinary call, so equal bitwise; and each result is its own array, not the buffer
    pc = PlatformController.from_params()
    forward = kinematics.forward_chunk_function(preset("thesis").geometry, chunk=1)
    rows = np.array([[H, 0.0, 0.0], [H + 0.1, math.radians(5), math.radians(-3)], [H - 0.2, math.radians(-8), math.radians(6)]])
    shown = [pc.attitude(s) for s in pc.stroke_references(rows)]
    for s, a in zip(pc.stroke_references(rows), shown):
        assert np.array_equal(a, np.asarray(forward(s.reshape(3, 1)))[:3, 0])
    assert not np.array_equal(shown[0], shown[1])  # the first result survived the later calls
