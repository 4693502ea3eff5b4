"""Parameter sets: Appendix B and Table 7.1 as printed, JSON round trip, validation."""

import dataclasses
import json
import math

import pytest

from msplab.models.parameters import (
    ActuatorParameters,
    ParameterError,
    load_json,
    nominal_valve_constant,
    preset,
    save_json,
)


def test_table_b1_values(thesis):
    a = thesis.actuator
    # Table B.1 as printed.
    assert (a.stroke, a.area_A, a.area_B, a.area_rod) == (1.2, 3.1172e-3, 2.8031e-3, 0.3142e-3)
    assert (a.volume_A0, a.volume_B0, a.P_atm, a.P_supply) == (1.902e-3, 1.713e-3, 101300.0, 700000.0)
    assert (a.mass_piston, a.mass_load, a.F_load) == (20.0, 0.0, 200.0)
    assert (a.F_static, a.F_coulomb, a.beta) == (19.0, 2.4, 350.0)
    assert (a.R, a.T, a.kappa, a.r_cr) == (287.0, 293.0, 1.4, 0.528)
    # The areas follow from d = 63 mm and the 20 mm rod: A_A = pi/4 d^2, A_B = A_A - A_r.
    assert a.area_A == pytest.approx(math.pi / 4 * 0.063**2, rel=1e-4)
    assert a.area_B == pytest.approx(a.area_A - a.area_rod, abs=1.5e-7)  # last printed digit


def test_dead_volumes_from_mid_stroke_volumes(thesis):
    a = thesis.actuator
    # V_0A = dead + A_A L/2: 1.902e-3 - 3.1172e-3 * 0.6 = 3.168e-5 m^3 (by hand).
    assert a.dead_volume_A == pytest.approx(3.168e-5, rel=1e-9)
    assert a.dead_volume_B == pytest.approx(1.713e-3 - 2.8031e-3 * 0.6, rel=1e-9)


def test_table_7_1_and_b2(thesis):
    phis = [c.phi for c in thesis.cylinders]
    assert phis == [250.0, 320.0, 200.0]
    assert [c.V_hi for c in thesis.cylinders] == [0.74, 0.5, 0.55]
    assert [c.V_low for c in thesis.cylinders] == [0.58, 0.55, 0.78]
    lin = thesis.linear
    assert (lin.area, lin.volume_total, lin.mass, lin.Kv, lin.V_hi, lin.V_low) == (
        3.1172e-3, 3.7251e-3, 20.0, 0.65, 0.59, 0.78,
    )


def test_nominal_valve_constant_matches_rating_by_hand():
    # 2000 l/min ANR at 7 -> 6 bar abs: rho_n = 101300 / (287 * 293) = 1.2047 kg/m^3,
    # mdot = 0.040156 kg/s; psi(6/7) = 0.34785; A = mdot / (psi * 7e5 * sqrt(2 / 84091))
    rho_n = 101300 / (287 * 293)
    r = 6 / 7
    psi = math.sqrt(3.5 * (r ** (1 / 0.7) - r ** (2.4 / 1.4)))
    assert psi == pytest.approx(0.34785, abs=1e-5)
    area = rho_n * 2000 / 60000 / (psi * 7e5 * math.sqrt(2 / (287 * 293)))
    assert area == pytest.approx(3.38e-5, rel=2e-3)
    assert nominal_valve_constant() == pytest.approx(math.sqrt(4 * area / math.pi) / 5, rel=1e-9)


def test_json_round_trip(tmp_path, thesis):
    path = tmp_path / "p.json"
    save_json(thesis, path)
    assert load_json(path) == thesis
    changed = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, beta=500.0))
    save_json(changed, path)
    assert load_json(path).actuator.beta == 500.0


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("mass_piston", 0.0, "mass_piston"),
        ("area_A", -1.0, "area_A"),
        ("volume_A0", 1.0e-3, "dead volume"),
        ("P_supply", 90000.0, "above"),
        ("r_cr", 1.2, "(0, 1)"),
        ("F_coulomb", 30.0, "F_static"),
        ("beta", float("nan"), "beta"),
    ],
)
def test_validation_names_the_field(field, value, words):
    with pytest.raises(ParameterError) as err:
        ActuatorParameters(**{field: value})
    assert field in str(err.value) and words in str(err.value)


def test_json_errors_name_file_and_field(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"actuator": {"mass_piston": -3}}))
    with pytest.raises(ParameterError, match=r"bad\.json.*actuator.*mass_piston"):
        load_json(path)
    path.write_text(json.dumps({"actuator": {"massa": 3}}))
    with pytest.raises(ParameterError, match=r"unknown fields \['massa'\]"):
        load_json(path)
    with pytest.raises(ParameterError, match="allowed: mismatched, thesis, thesis-literal-valve"):
        preset("nope")
