"""How twins are set up (``msplab.twin``): the platform's cylinders from Table 7.1, and
the arguments a twin refuses.

The cylinders' valve edges are checked against Table 7.1's offsets and Table B.2's by the
first-order edge positions of ``msplab.models.valve`` (worked out here, not read from the
code under test); the refused arguments against the ranges ``Twin`` documents.
"""

import dataclasses

import pytest

from msplab import twin

TABLE_7_1 = ((0.74, 0.58), (0.5, 0.55), (0.55, 0.78))
"""Table 7.1: V_hi, V_low of cylinders 1, 2, 3 (V)."""
TABLE_B_2 = (0.59, 0.78)
"""Table B.2: V_hi, V_low of the single actuator (V), the set's ``control``."""


def test_cylinder_valve_edges_move_by_table_7_1_offsets(thesis):
    # The valve opens at 5 + u_null + u_overlap (extending) and 5 + u_null - u_overlap
    # (retracting), to first order (msplab.models.valve). Cylinder i's edges move from the
    # single actuator's by its offsets' differences: the upper edge up by V_hi,i - 0.59, the
    # lower edge down by V_low,i - 0.78; the other parameters are the set's own.
    base = thesis.actuator
    cylinders = twin.cylinder_actuators(thesis)
    assert len(cylinders) == 3
    for act, (v_hi, v_low) in zip(cylinders, TABLE_7_1):
        upper = act.u_null + act.u_overlap - (base.u_null + base.u_overlap)
        lower = (base.u_null - base.u_overlap) - (act.u_null - act.u_overlap)
        assert upper == pytest.approx(v_hi - TABLE_B_2[0], abs=1e-12)
        assert lower == pytest.approx(v_low - TABLE_B_2[1], abs=1e-12)
        assert dataclasses.replace(act, u_overlap=base.u_overlap, u_null=base.u_null) == base


def test_cylinder_overlap_does_not_go_negative(thesis):
    # A set whose own offsets (0.9 V both ways) exceed its 0.74 V overlap, and a cylinder
    # that opens at once (offsets 0): the shift would give an overlap of 0.74 - 0.9 < 0;
    # the valve gets none (a negative overlap is no valve), the null offset still moves.
    control = dataclasses.replace(thesis.control, V_hi=0.9, V_low=0.9)
    instant = dataclasses.replace(thesis.cylinders[0], V_hi=0.0, V_low=0.0)
    params = dataclasses.replace(thesis, control=control, cylinders=(instant, *thesis.cylinders[1:]))
    first, second, _ = twin.cylinder_actuators(params)
    assert first.u_overlap == 0.0
    assert first.u_null == pytest.approx(thesis.actuator.u_null, abs=1e-12)  # (-0.9 + 0.9) / 2
    assert second.u_overlap == pytest.approx(thesis.actuator.u_overlap + 0.5 * (0.5 - 0.9 + 0.55 - 0.9), abs=1e-12)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"substeps": 0}, r"Twin.substeps = 0: must be an integer >= 1"),
        ({"substeps": 2.0}, r"Twin.substeps = 2.0: must be an integer >= 1"),
        ({"noise_std": -1e-6}, r"Twin.noise_std = -1e-06 m: must be >= 0"),
        ({"noise_std": float("nan")}, r"Twin.noise_std = nan m"),
        ({"frame_loss": -0.01}, r"Twin.frame_loss = -0.01: must be a probability in \[0, 1\)"),
        ({"frame_loss": 1.0}, r"Twin.frame_loss = 1.0"),
    ],
)
def test_bad_options_are_named(thesis, options, message):
    with pytest.raises(ValueError, match=message):
        twin.Twin([thesis.actuator], **options)


def test_range_edges_are_allowed_and_a_twin_needs_actuators(thesis):
    # The documented ranges include their closed ends: one substep, no noise, no frame loss.
    tw = twin.Twin([thesis.actuator], substeps=1, noise_std=0.0, frame_loss=0.0)
    assert (tw.substeps, tw.noise_std, tw.frame_loss, tw.n) == (1, 0.0, 0.0, 1)
    with pytest.raises(ValueError, match="at least one actuator"):
        twin.Twin([])
    with pytest.raises(ValueError, match="platform twin needs 3 actuators, got 2"):
        twin.platform(thesis, actuators=[thesis.actuator] * 2)
