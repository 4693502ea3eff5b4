"""Valve mass flow (5.4)-(5.6): choked/subsonic switch, laminar end, directions, rating."""

import math

import pytest

from msplab.models.parameters import Q_NOMINAL_MPYE, preset
from msplab.models.valve import orifice_flow, valve

RT = 287.0 * 293.0


def flow(params, p_from, p_to, area=1e-5):
    return float(orifice_flow(params.actuator)(p_from, p_to, area))


def test_choked_value_is_thesis_psi_max(thesis):
    # Below r_cr, (5.4) with psi_max: mdot = A 0.484 P_u sqrt(2 / RT), independent of P_d.
    for p_down in (1.0e5, 2.0e5, 0.5 * 7e5):
        assert flow(thesis, 7e5, p_down) == pytest.approx(1e-5 * 0.484 * 7e5 * math.sqrt(2 / RT), rel=1e-3)


def test_continuous_at_r_cr_and_subsonic_formula(thesis):
    p_up = 6e5
    below = flow(thesis, p_up, p_up * (0.528 - 1e-9))
    above = flow(thesis, p_up, p_up * (0.528 + 1e-9))
    assert above == pytest.approx(below, rel=1e-7)
    # Subsonic (5.6) with the 2/kappa exponent, evaluated independently at r = 0.8.
    r = 0.8
    psi = math.sqrt(1.4 / 0.4 * (r ** (2 / 1.4) - r ** (2.4 / 1.4)))
    assert flow(thesis, p_up, r * p_up) == pytest.approx(1e-5 * psi * p_up * math.sqrt(2 / RT), rel=1e-12)


def test_zero_at_equal_pressures_and_laminar_end_is_smooth(thesis):
    assert flow(thesis, 4e5, 4e5) == 0.0
    r_l, p_up = thesis.actuator.r_laminar, 5e5
    # Value and slope continuous where the laminar continuation takes over: the two
    # one-sided differences across r_laminar agree (a jump or a kink would split them).
    d = 1e-7
    lo, mid, hi = (flow(thesis, p_up, p_up * (r_l + k * d)) for k in (-1, 0, 1))
    assert (hi - mid) == pytest.approx(mid - lo, rel=1e-3)
    # Flow reverses with the pressure difference (antisymmetric).
    assert flow(thesis, 3e5, 5e5) == pytest.approx(-flow(thesis, 5e5, 3e5), rel=1e-12)


def test_spool_directions(thesis):
    fn = valve(thesis.actuator)
    out = fn(u_valve=7.0, p_A=3e5, p_B=3e5, p_supply=7e5)
    assert float(out["mdot_A"]) > 0 and float(out["mdot_B"]) < 0  # supply -> A, B -> exhaust
    out = fn(u_valve=3.0, p_A=3e5, p_B=3e5, p_supply=7e5)
    assert float(out["mdot_A"]) < 0 and float(out["mdot_B"]) > 0  # supply -> B, A -> exhaust
    # Mirror symmetry about the null: the same opening either way meters the same areas.
    null = thesis.actuator.u_null
    a = fn(u_valve=5 + null + 1.5, p_A=3e5, p_B=3e5, p_supply=7e5)
    b = fn(u_valve=5 + null - 1.5, p_A=3e5, p_B=3e5, p_supply=7e5)
    assert float(a["area_SA"]) == pytest.approx(float(b["area_SB"]), rel=1e-9)


def test_literal_valve_passes_rated_flow_fully_open():
    # The literal law with the nominal C_v at full command, 7 -> 6 bar abs: 2000 l/min ANR.
    params = preset("thesis-literal-valve").actuator
    out = valve(params)(u_valve=10.0, p_A=6e5, p_B=1.2e5, p_supply=7e5)
    from_supply = float(out["mdot_supply"])
    # B's supply land is shut at 10 V apart from its leak, which the rating does not count.
    leak_B = flow(preset("thesis-literal-valve"), 7e5, 1.2e5, params.leak_fraction * params.area_max)
    rho_n = params.P_atm / (params.R * params.T)
    assert from_supply - leak_B == pytest.approx(rho_n * Q_NOMINAL_MPYE, rel=1e-3)


def test_closed_valve_meters_only_leakage(thesis):
    a = thesis.actuator
    areas = valve(a)(u_valve=5.0, p_A=3e5, p_B=3e5, p_supply=7e5)
    total = sum(float(areas[k]) for k in ("area_SA", "area_AE", "area_SB", "area_BE"))
    # Inside the dead band every land is shut but for its leak and the rounded edge's tail:
    # well under 1 % of the full area A_max.
    assert total < 0.01 * a.area_max
    assert total > 4 * a.leak_fraction * a.area_max * 0.999


def _hand_area(a, u):
    """The documented law (module docstring of msplab.models.valve) evaluated by hand:
    s = clip((|u - 5 - u_null| - u_overlap) / (5 - u_overlap), 0, 1), the clip smoothed as
    ramp(z) - ramp(z - 1) with ramp(z) = (z + sqrt(z^2 + eps^2)) / 2 over
    eps = (2 mV + u_edge) / (5 - u_overlap); A = A_max s^n + A_leak, A_max = pi/4 (5 C_v)^2."""
    a_max = math.pi / 4 * (5 * a.Cv) ** 2
    span = 5.0 - a.u_overlap
    eps = (2e-3 + a.u_edge) / span
    z = (abs(u - 5.0 - a.u_null) - a.u_overlap) / span
    ramp = lambda v: 0.5 * (v + math.sqrt(v * v + eps * eps))  # noqa: E731
    return a_max * (ramp(z) - ramp(z - 1.0)) ** a.area_exponent + a.leak_fraction * a_max


@pytest.mark.parametrize("exponent", [1.0, 2.0])
def test_metering_areas_follow_the_documented_law(thesis, exponent):
    import dataclasses

    a = dataclasses.replace(thesis.actuator, area_exponent=exponent)
    fn = valve(a)
    edge = 5.0 + a.u_null + a.u_overlap  # the overlap just taken up: only the rounded edge open
    for u in (edge, 7.5, 10.0):
        out = fn(u_valve=u, p_A=3e5, p_B=3e5, p_supply=7e5)
        assert float(out["area_SA"]) == pytest.approx(_hand_area(a, u), rel=1e-9)
        assert float(out["area_BE"]) == pytest.approx(_hand_area(a, u), rel=1e-9)
        mirror = 2 * (5.0 + a.u_null) - u  # the same travel the other way
        back = fn(u_valve=mirror, p_A=3e5, p_B=3e5, p_supply=7e5)
        assert float(back["area_SB"]) == pytest.approx(_hand_area(a, u), rel=1e-9)
        assert float(back["area_AE"]) == pytest.approx(_hand_area(a, u), rel=1e-9)
    # at 10 V the travel is 2 % past full opening, inside the rounded edge: 99.5 % of A_max
    assert 0.99**exponent * a.area_max < _hand_area(a, 10.0) < a.area_max


@pytest.mark.parametrize("u", [5.0, 6.3, 3.1])
def test_supply_flow_conserves_mass(thesis, u):
    # what the supply gives = what the chambers keep + what they exhaust (each orifice on its own)
    fn = valve(thesis.actuator)
    out = fn(u_valve=u, p_A=4e5, p_B=2.5e5, p_supply=7e5)
    p_atm = thesis.actuator.P_atm
    exhaust = flow(thesis, 4e5, p_atm, float(out["area_AE"])) + flow(thesis, 2.5e5, p_atm, float(out["area_BE"]))
    kept = float(out["mdot_A"]) + float(out["mdot_B"])
    supplied = flow(thesis, 7e5, 4e5, float(out["area_SA"])) + flow(thesis, 7e5, 2.5e5, float(out["area_SB"]))
    assert float(out["mdot_supply"]) == pytest.approx(supplied, rel=1e-12)
    assert float(out["mdot_supply"]) == pytest.approx(kept + exhaust, rel=1e-12)


def test_function_names_and_signatures(thesis):
    # the models are named casadi Functions (README); code generation and callers use the names
    fn, orifice = valve(thesis.actuator), orifice_flow(thesis.actuator)
    assert fn.name() == "valve" and orifice.name() == "orifice_flow"
    assert fn.name_in() == ["u_valve", "p_A", "p_B", "p_supply"]
    assert fn.name_out() == ["area_SA", "area_AE", "area_SB", "area_BE", "mdot_A", "mdot_B", "mdot_supply"]
    assert orifice.name_in() == ["p_from", "p_to", "area"] and orifice.name_out() == ["mdot"]
