"""Identification on logs of plants msplab did not build (tests/plants.py), against answer keys.

The keys come from each plant's own equations and true states (plants.key_offsets:
constant-valve runs bisected for a mean velocity of 2.5 cm/s; plants.key_kv: steady velocity
of the +-0.5 V steps through the friction function with those offsets, per volt, the plant's
equations solved for zero acceleration and pressure rates), never the plants' constructor
values. Two plants far apart: a 12 kg LuGre rig on 5 bar and a 45 kg Stribeck rig on 8.5 bar,
with different dead bands, valve laws and strokes.
"""

import dataclasses
import functools
import json

import numpy as np
import pytest

import plants
from msplab.cli import main
from msplab.identification import experiments, nonlinear, openloop, pipeline, steady, steps
from msplab.identification.fitting import OVER_BUDGET
from msplab.identification.logs import Log, LogError, write_log
from msplab.models.linear import linear_model
from msplab.models.parameters import load_json, preset
from msplab.platform.controller import make_controller

SPECS = {"small": plants.SMALL, "heavy": plants.HEAVY}


def _plant(name):
    """(a fresh plant with encoder noise, key offsets (V_hi, V_low), key K_v (ext, ret)) of a rig."""
    return (plants.ForeignPlant(SPECS[name], noise_std=1e-4, seed=1), *_keys(name))


@functools.lru_cache(maxsize=None)
def _keys(name):
    """Answer keys of a rig: offsets (V_hi, V_low) in V, K_v (ext, ret) in m/(V s)."""
    plant = plants.ForeignPlant(SPECS[name])
    offsets = plants.key_offsets(plant)
    return offsets, plants.key_kv(plant, *offsets)


@functools.lru_cache(maxsize=None)
def _step_log(name):
    """The step log of the issue (28 steps out and back, held 0.4-1 s, 0.5 s rests)."""
    spec = SPECS[name]
    design = experiments.steps(seed=3, stroke=spec.stroke)
    return experiments.run(design, _plant(name)[0], stroke=spec.stroke, margin=0.1)


def test_keys_are_far_apart():
    # The two plants must not be near each other (nor near the thesis's 0.59/0.78 V, 0.65).
    keys = {}
    for name, spec in SPECS.items():
        plant = plants.ForeignPlant(spec)
        off = plants.key_offsets(plant)
        keys[name] = (off, plants.key_kv(plant, *off))
    assert keys["heavy"][1][0] / keys["small"][1][0] > 1.4
    assert keys["heavy"][0][1] - keys["small"][0][1] > 0.1


@pytest.mark.parametrize("name", sorted(SPECS))
def test_ramp_offsets_within_50_mV(name):
    spec, (V_hi, V_low) = SPECS[name], _keys(name)[0]
    for direction, x0, key in (("up", 0.1, V_hi), ("down", 0.9, V_low)):
        design = dataclasses.replace(experiments.ramp(0.05, direction, 24.0, spec.stroke), x0=x0 * spec.stroke)
        report = openloop.fit_ramps(experiments.run(design, _plant(name)[0], stroke=spec.stroke))
        (value,), (std,) = report.estimates.values(), report.std.values()
        assert value == pytest.approx(key, abs=0.05)
        # The stick-slip scatter gives the offset an uncertainty of a few tens of mV at most.
        assert 0 < std < 0.05


def test_several_ramps_in_one_log_each_reported():
    plant = plants.ForeignPlant(plants.SMALL, noise_std=1e-4, seed=2)
    V_hi, V_low = plants.key_offsets(plant)
    log = experiments.run(experiments.ramps(amplitude=0.9, stroke=plants.SMALL.stroke), plant, stroke=plants.SMALL.stroke)
    report = openloop.fit_ramps(log)
    assert [r["name"] for r in report.extra["ramps"]] == ["V_hi", "V_low"]
    assert report.extra["ramps"][0]["rate_V_per_s"] == pytest.approx(0.05)
    assert report.estimates["V_hi"] == pytest.approx(V_hi, abs=0.05)
    assert report.estimates["V_low"] == pytest.approx(V_low, abs=0.05)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_step_log_gives_every_step(name):
    offsets = _plant(name)[1]
    report = steps.fit_steps(_step_log(name), *offsets, stroke=SPECS[name].stroke)
    table = report.extra["steps"]
    # 28 designed steps (the end-stop guard may split one into two levels).
    assert len(table) >= 28
    assert {s["status"] for s in table} <= {"steady", "not steady", "not moving", "too short"}
    skipped = [s for s in table if s["status"] in ("not steady", "too short")]
    assert len(report.warnings) >= len(skipped)
    for s in skipped:
        assert any(f"t = {s['t0_s']:.2f} s" in w for w in report.warnings)
    steady = [s for s in table if s["status"] == "steady"]
    assert len(steady) >= 8
    # Each steady step: a K_v of the sign-consistent control input, and a line through its window.
    for s in steady:
        assert s["Kv"] > 0 and np.sign(s["u"]) == np.sign(s["u_valve_V"] - 5.0)
    assert report.fit_percent > 95.0


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "K_v from the 0.4-1 s holds misses the rigs' steady K_v (key offsets; SMALL 0.395/0.398 against 0.439/0.383, "
    "-10.0/+4.0 %; HEAVY 0.669/0.660 against 0.726/0.618, -7.8/+6.8 %): the windows' mean velocities are 84-97 % "
    "(ext) and 100-121 % (ret) of the steady velocity, and the chambers' slow mode (linearised eigenvalue 0.14-1.3 1/s "
    "at the steps' ends, 0.7-3.1 |v| per metre: time constant ~ chamber length / speed) decays by only 12-66 % "
    "within a hold, so the holds do not fix the asymptote: steps.approach_fit leaves rms 0.31-0.89 mm against the encoder's 0.11 mm "
    "and is refused; with its slow time constant scaled as 1/|v| per step it still leaves 0.31-0.97 mm and per-step "
    "asymptotes of 0.76-1.79 times steady; fitting each step from its window with the rig's own slow eigenvalue "
    "(an oracle) gives 0.37-1.36 times steady; even the noise-free true velocity, a free exponential fitted over each "
    "hold's second half, extrapolates to 0.84-0.97 (ext) and 0.97-1.20 (ret) times steady, or diverges (4 of 19 steps); "
    "the nonlinear model fitted to the same log holds it (test_auto_step_log_kv_from_the_nonlinear_model_within_5_percent)"))
@pytest.mark.parametrize("name", sorted(SPECS))
def test_step_log_kv_within_5_percent(name):
    # The key is the rig's steady velocity per volt (plants.key_kv: its equations solved for zero
    # acceleration and pressure rates), what K_v means to the SLMC and the linear model. Not the
    # thesis's middle-half mean of a full-stroke step: that is 0.98 / 1.10-1.12 times steady and still
    # changing by 2 / 19-25 % over its window (test_midstroke_mean_is_not_steady); the rig's own step,
    # run on a longer stroke, heads monotonically for the zero-rate velocity and is within 0.7 % of
    # it after 35 m of a 40 m stroke (test_longer_stroke_..., test_long_stroke_...).
    _, offsets, (kv_ext, kv_ret) = _plant(name)
    report = steps.fit_steps(_step_log(name), *offsets, stroke=SPECS[name].stroke)
    assert report.estimates["Kv_ext"] == pytest.approx(kv_ext, rel=0.05)
    assert report.estimates["Kv_ret"] == pytest.approx(kv_ret, rel=0.05)


@pytest.mark.parametrize("name", sorted(SPECS))
def test_midstroke_mean_is_not_steady(name):
    # Why the key is the zero-rate velocity and not the thesis's reading (the mean over the middle
    # half of a full-stroke +-0.5 V step from rest): over that window the rig's velocity still
    # changes by 2 % extending and 19-25 % retracting (an encoder read over it resolves 0.02 %),
    # and the mean is 0.98 (extending) and 1.10-1.12 (retracting) times the steady velocity.
    spec, (V_hi, V_low) = SPECS[name], _keys(name)[0]
    plant = plants.ForeignPlant(spec)
    mid = plants.midstroke_kv(plant, V_hi, V_low)
    key = plants.key_kv(plant, V_hi, V_low)
    assert 0.97 < mid[0] / key[0] < 0.99
    assert 1.09 < mid[1] / key[1] < 1.14
    for sign, level, x0, change in ((1.0, 5.0 + V_hi + 0.5, 0.05, 0.015), (-1.0, 5.0 - V_low - 0.5, 0.95, 0.15)):
        z = plant.states(np.full(600, level), x0 * spec.stroke)
        window = np.flatnonzero((z[:, 0] > 0.25 * spec.stroke) & (z[:, 0] < 0.75 * spec.stroke))
        v_ss = sign * 0.5 * (key[0] if sign > 0 else key[1])
        v = z[window, 1] / v_ss
        # The slope of a line through n encoder readings over the window resolves step / (T sqrt(n / 12)).
        resolution = plants.ENCODER / (len(window) * plants.DT * np.sqrt(len(window) / 12.0)) / abs(v_ss)
        assert abs(v[0] - v[-1]) > change > 50 * resolution


@functools.lru_cache(maxsize=None)
def _long_stroke(name, stroke):
    """The +-0.5 V steps (key offsets) on the rig stretched to ``stroke`` m (valve, friction, supply,
    mass, load, dead volumes its own), from rest 5 % of the rig's own stroke from the end they leave:
    {sign: (travel m, velocity / zero-rate steady velocity)} until 90 % of the stroke is travelled."""
    spec, (V_hi, V_low) = SPECS[name], _keys(name)[0]
    plant = plants.ForeignPlant(dataclasses.replace(spec, stroke=stroke))
    out = {}
    for sign, level in ((1.0, 5.0 + V_hi + 0.5), (-1.0, 5.0 - V_low - 0.5)):
        v_ss = plants.steady_state(spec, level, sign * 0.2)[0]
        x0 = 0.05 * spec.stroke if sign > 0 else stroke - 0.05 * spec.stroke
        z = plant.states(np.full(int(0.9 * stroke / abs(v_ss) / plants.DT), level), x0)
        out[sign] = (np.abs(z[:, 0] - x0), z[:, 1] / v_ss)
    return out


@pytest.mark.parametrize("name", sorted(SPECS))
def test_longer_stroke_approaches_the_zero_rate_velocity(name):
    # A longer stroke does not make the thesis's step steady (the slow mode's time constant grows with
    # the chamber length), but the velocity heads monotonically for the zero-rate velocity: on a 10 m
    # stroke, from 0.94-0.95 (ext) and 1.33-1.41 (ret) at 0.5 m of travel to 0.98 and 1.07-1.09 at 5 m.
    for sign, (travel, ratio) in _long_stroke(name, 10.0).items():
        marks = np.searchsorted(travel, [0.5, 1.0, 2.0, 5.0])
        gap = sign * (1.0 - ratio[marks])  # > 0: below steady extending, above it retracting
        assert np.all(gap > 0) and np.all(np.diff(gap) < 0)
        assert gap[-1] < (0.025 if sign > 0 else 0.1)


@pytest.mark.heavy
@pytest.mark.parametrize("name", sorted(SPECS))
def test_long_stroke_reaches_the_zero_rate_velocity(name):
    # On a 40 m stroke the step's velocity after 35 m of travel is within 1 % of the zero-rate
    # velocity (measured 0.22-0.31 % below extending, 0.47-0.67 % above retracting), still closing.
    for sign, (travel, ratio) in _long_stroke(name, 40.0).items():
        at = np.searchsorted(travel, [20.0, 35.0])
        gap = sign * (1.0 - ratio[at])
        assert 0 < gap[1] < gap[0] and gap[1] < 0.01


@pytest.mark.parametrize("name", sorted(SPECS))
def test_step_log_extrapolation_refused_where_no_linear_response_fits(name):
    # The foreign rigs' step responses are not one linear response with one slow mode: the step
    # stage reports each step's extrapolated velocity but reads K_v from the windows, and says why.
    report = steps.fit_steps(_step_log(name), *_plant(name)[1], stroke=SPECS[name].stroke)
    floor = plants.ENCODER / np.sqrt(12.0)
    for d in ("ext", "ret"):
        fit = report.extra["approach"][d]
        assert fit["rms_m"] > steps.RESPONSE_RMS * floor and fit["velocity"] == "window mean"
        assert any(f"the {d} steps' responses do not follow one linear response" in w for w in report.warnings)
    steady = [s for s in report.extra["steps"] if s["status"] == "steady"]
    assert all(s["velocity_inf"] is not None and s["velocity_inf_std"] > 0 for s in steady)
    assert all(s["Kv"] == pytest.approx(abs(s["velocity"] / s["u"])) for s in steady)


def test_auto_on_heavy_step_log_linear_validates(thesis):
    result = pipeline.identify(_step_log("heavy"), plants.user_prior(plants.HEAVY, thesis), stroke=plants.HEAVY.stroke,
                               run_nonlinear=False)
    assert result.stages[-1].fit_percent_validation >= 80.0


@functools.lru_cache(maxsize=None)
def _step_log_identified(name):
    """The pipeline on the step log with the offsets of the rig's ramp logs (what a user with both
    logs runs); geometry, mass and load given, valve, friction and supply not."""
    spec = SPECS[name]
    return pipeline.identify(_step_log(name), plants.user_prior(spec, preset("thesis")), stroke=spec.stroke,
                             offsets=_ramp_offsets(name), substeps=2)


@pytest.mark.parametrize("name", ["small", pytest.param("heavy", marks=pytest.mark.heavy)])
def test_auto_step_log_kv_from_the_nonlinear_model_within_5_percent(name):
    # The holds do not show the steady velocity (test_step_log_kv_within_5_percent), but the
    # nonlinear model fitted to the step log's first two thirds holds it in its chambers: its
    # steady state at the ramp offsets gives K_v within 5 % of the key. Measured: SMALL 0.427 /
    # 0.369 against 0.439 / 0.383 (-2.7 / -3.6 %), HEAVY 0.725 / 0.620 against 0.726 / 0.618
    # (-0.2 / +0.3 %).
    result = _step_log_identified(name)
    assert [r.method for r in result.stages] == ["step", "linear", "nonlinear"]
    nl = result.stages[-1]
    offsets, (kv_ext, kv_ret) = _keys(name)
    assert nl.extra["steady_state"]["V_hi"] == _ramp_offsets(name)[0] and "V_hi" not in nl.estimates
    assert nl.estimates["Kv_ext"] == pytest.approx(kv_ext, rel=0.05)
    assert nl.estimates["Kv_ret"] == pytest.approx(kv_ret, rel=0.05)
    assert nl.fit_percent_validation >= 90.0
    if name == "small":
        # The LuGre rig's Coulomb friction (16 N beside 118 N of load and 400 N s/m of viscous
        # friction, steps no slower than 0.1 m/s) is not in this log: the fit puts both friction
        # forces on their zero bound and says it is not identified; the set keeps the linear
        # stage's K_v.
        assert not nl.identified and not result.identified
        assert any(r.startswith("F_coulomb = ") and "sits on its bound [0, 300]" in r for r in nl.reasons)
        assert result.params.linear.Kv == result.stages[1].estimates["Kv"]
    else:
        # Identified: the set takes the ramp offsets and the mean of the model's two K_v.
        assert nl.identified and result.identified, nl.reasons
        assert (result.params.control.V_hi, result.params.control.V_low) == _ramp_offsets(name)
        assert result.params.linear.Kv == pytest.approx(0.5 * (nl.estimates["Kv_ext"] + nl.estimates["Kv_ret"]), rel=1e-15)


def test_random_valve_log_linear_not_trusted_exit_3(tmp_path, capsys):
    # The random valve input U(4, 6) V held 0.2-1 s on the LuGre rig: most levels sit in the
    # dead band, the linear model cannot hold 20 s of held-out data, and the CLI says so.
    spec = plants.SMALL
    design = experiments.random_valve(60.0, seed=4, hold=(0.2, 1.0), stroke=spec.stroke)
    path = tmp_path / "random.csv"
    write_log(experiments.run(design, _plant("small")[0], stroke=spec.stroke), path)
    code = main(["identify", str(path), "--method", "linear", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 3
    assert out["identified"] is False
    assert any("validation" in r for r in out["reasons"]) and out["fit_percent_validation"] < 50.0
    assert out["bounds"]["wn"] == [5.0, 200.0]


def _ramp_offsets(name):
    """(V_hi, V_low), V, by fit_ramps from one up and one down ramp log of the rig."""
    spec, found = SPECS[name], {}
    for direction, x0 in (("up", 0.1), ("down", 0.9)):
        design = dataclasses.replace(experiments.ramp(0.05, direction, 24.0, spec.stroke), x0=x0 * spec.stroke)
        found.update(openloop.fit_ramps(experiments.run(design, _plant(name)[0], stroke=spec.stroke)).estimates)
    return found["V_hi"], found["V_low"]


def test_step_offsets_extrapolated_are_not_trusted(capsys, tmp_path):
    # The step log alone: its slowest steps run at 0.1 m/s, four times the 2.5 cm/s of the offset
    # rule, so the offsets it reads off are extrapolations: exit 3 with the reason.
    path = tmp_path / "steps.csv"
    write_log(_step_log("small"), path)
    assert main(["identify", str(path), "--method", "step", "--json"]) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["identified"] is False and any("extrapolated" in r for r in out["reasons"])


def test_cli_auto_on_step_log_validates_and_saves_params(tmp_path, capsys):
    # The LuGre rig's step log through `identify --method auto` with the offsets of its ramp logs:
    # steps, then the linear model started from them, validated on the held-out third; the saved
    # set designs the SLMC.
    path = tmp_path / "steps.csv"
    write_log(_step_log("small"), path)
    saved = tmp_path / "fitted.json"
    V_hi, V_low = _ramp_offsets("small")
    code = main(["identify", str(path), "--method", "auto", "--offsets", str(V_hi), str(V_low),
                 "--save-params", str(saved), "--json", "--no-nonlinear"])
    out = json.loads(capsys.readouterr().out)
    assert [stage["method"] for stage in out["stages"]] == ["step", "linear"] and out["skipped"]["nonlinear"] == "not asked for"
    step, linear = out["stages"]
    assert len(step["steps"]) >= 28
    assert sum(s["status"] == "steady" for s in step["steps"]) == step["steps_steady"]
    # Started from the step stage's estimates, not from the prior.
    assert linear["start"]["Kv"] == pytest.approx(step["Kv"]) and linear["start"]["V_hi"] == pytest.approx(V_hi)
    assert linear["fit_percent_validation"] >= 80.0
    assert code == 0 and out["identified"] is True and out["reasons"] == []
    params = load_json(saved)
    assert params.control.V_hi == pytest.approx(linear["V_hi"]) and params.cylinders[0].V_low == pytest.approx(linear["V_low"])
    # The parameter set carries the fit through (5.20)-(5.22) ...
    model = linear_model(params.linear)
    assert model.wn == pytest.approx(linear["wn"], rel=1e-9) and model.zeta == pytest.approx(linear["zeta"], rel=1e-9)
    assert params.linear.Kv == pytest.approx(linear["Kv"])
    # ... and the SLMC's surface (6.2) is designed from it: c1 = wn^2, c2 = 2 zeta wn.
    slmc = make_controller("slmc", params)
    assert slmc.settings.c1 == pytest.approx(linear["wn"] ** 2, rel=1e-9)
    assert slmc.settings.c2 == pytest.approx(2 * linear["zeta"] * linear["wn"], rel=1e-9)


def test_not_a_step_log_says_why():
    t = np.arange(500) * 0.01
    u = 5.0 + 0.5 * np.sin(t)
    log = Log(t=t, u_valve=u[:, None], x=np.full((500, 1), 0.5), source="sine.csv")
    with pytest.raises(LogError, match=r"sine.csv: not a step log: the valve rests at 5 V in 0\.\d %.*need at least 5 %"):
        steps.fit_steps(log)


def test_nonlinear_stops_at_its_time_budget(thesis):
    log = experiments.run(experiments.random_valve(6.0, seed=4, hold=(0.2, 1.0), stroke=1.0), _plant("small")[0], stroke=1.0)
    # Unbounded, this fit converges in 24 iterations and 0.45 s of process time: 0.05 s stops it.
    report = nonlinear.fit_nonlinear(log, thesis, substeps=2, budget=0.05)
    assert report.status == OVER_BUDGET and not report.identified
    assert any("Time_Budget_Exceeded" in r for r in report.reasons)
    assert report.solve_time < 30.0


@functools.lru_cache(maxsize=None)
def _random_log_identified(name):
    """The pipeline on a 20 s random control input through the rig's key offsets (5.2.3); the rig's
    geometry, mass and load are given (what a user knows), valve, friction and supply are not."""
    spec = SPECS[name]
    plant, (V_hi, V_low), _ = _plant(name)
    log = experiments.run(experiments.random_control(20.0, V_hi, V_low, amplitude=0.6, seed=5, stroke=spec.stroke), plant, stroke=spec.stroke)
    return pipeline.identify(log, plants.user_prior(spec, preset("thesis")), stroke=spec.stroke, nonlinear_budget=300.0, substeps=2)


@pytest.mark.heavy
@pytest.mark.parametrize("name", ["small", pytest.param("heavy", marks=pytest.mark.xfail(strict=True, reason=(
    "on the Stribeck rig the nonlinear fit converges over its 15 s window but to a biased supply: the first start "
    "stops at 300 Gauss-Newton iterations (never cycling in the sense of fitting.CYCLING, so no switch to the exact "
    "Hessian), the second (C_v and friction x0.7) converges (Stalled_Objective_Converged, 160 iterations, 460 in "
    "all), held-out validation 93.5 %, identified, but supply 9.30 bar against 8.5 (+9.4 %; the test asks 3 %), "
    "F_static 129 N against the rig's 70: the model's valve and friction laws are not the rig's (ISO 6358, "
    "regularised Stribeck), so the fit's optimum is biased; before the Hessian switch: 3 x 300 iterations, 9.31 bar")))])
def test_auto_nonlinear_on_random_log(name):
    spec = SPECS[name]
    linear, nl = _random_log_identified(name).stages
    assert nl.method == "nonlinear" and nl.extra["valve_dead_band_fitted"] and nl.extra["supply"] == "fitted"
    assert nl.fit_percent_validation >= 90.0
    assert nl.identified, nl.reasons
    # The supply pressure is the rig's (5 bar), not the prior's 7 bar.
    assert nl.estimates["P_supply"] == pytest.approx(spec.supply, rel=0.03)


@pytest.mark.heavy
@pytest.mark.parametrize("name", sorted(SPECS))
def test_nonlinear_steady_state_kv_within_5_percent(name):
    # K_v from the steady state of the nonlinear model fitted to the random log (steady.steady_kv:
    # its own equations at zero acceleration and pressure rates), at the key's openings: the
    # chamber model fitted across the log holds the steady velocity the 0.4-1 s holds of the step
    # log cannot show (test_step_log_kv_within_5_percent). Measured SMALL 0.4476 / 0.3857 against
    # 0.4390 / 0.3828 (+1.9 / +0.8 %, fit converged, validation 97 %); HEAVY, whose fit has a biased
    # supply (test_auto_nonlinear_on_random_log): 0.7147 / 0.6192 against 0.7260 / 0.6178 (-1.6 /
    # +0.2 %; 460 iterations, supply 9.30 bar against 8.5), and -2.9 / +0.9 % from a fit stopped by
    # its 300 s wall budget on a loaded machine (supply 10.1 bar): the steady gain is better
    # determined than the supply.
    nl = _random_log_identified(name).stages[-1]
    offsets, (kv_ext, kv_ret) = _keys(name)
    gain = steady.steady_kv(nl.params, offsets=offsets, friction=nl.extra["friction"])
    assert gain.Kv_ext == pytest.approx(kv_ext, rel=0.05)
    assert gain.Kv_ret == pytest.approx(kv_ret, rel=0.05)
    # No offsets given, the pipeline reads the model's own by the 2.5 cm/s rule (steady.steady_offsets):
    # within the 0.05 V of the key (measured SMALL 0.629 / 0.680 V, HEAVY 0.734 / 0.839 V
    # against 0.615 / 0.650 and 0.728 / 0.806; the linear stage's were 0.602 / 0.600 and 0.703 /
    # 0.710), and its K_v there (SMALL 0.462 / 0.411, HEAVY 0.723 / 0.662: +5.2 / +7.4 % and -0.3 /
    # +7.2 % against the key, whose steps start 14-32 mV nearer the null) is the rig's own steady
    # velocity per volt at those openings to 5 %.
    e = nl.estimates
    assert e["V_hi"] == pytest.approx(offsets[0], abs=0.05) and e["V_low"] == pytest.approx(offsets[1], abs=0.05)
    for d, sign, level in (("ext", 1, 5 + e["V_hi"] + 0.5), ("ret", -1, 5 - e["V_low"] - 0.5)):
        rig = plants.steady_state(SPECS[name], level, sign * 0.5 * e[f"Kv_{d}"])[0]
        assert e[f"Kv_{d}"] == pytest.approx(sign * rig / 0.5, rel=0.05)


def test_cli_auto_every_cylinder_saves_each_ones_offsets(tmp_path, capsys):
    # A three-cylinder ramp log: the LuGre rig, the heavy rig, the LuGre rig again (another noise
    # seed); --cylinder all writes each cylinder's offsets into its entry of `cylinders`.
    names = ("small", "heavy", "small")
    logs = [
        experiments.run(experiments.ramps(amplitude=0.9, stroke=SPECS[n].stroke),
                        plants.ForeignPlant(SPECS[n], noise_std=1e-4, seed=k), stroke=SPECS[n].stroke)
        for k, n in enumerate(names)
    ]
    three = Log(t=logs[0].t, u_valve=np.hstack([g.u_valve for g in logs]), x=np.hstack([g.x for g in logs]), source="three")
    path, saved = tmp_path / "three.csv", tmp_path / "fitted.json"
    write_log(three, path)
    code = main(["identify", str(path), "--method", "auto", "--cylinder", "all", "--save-params", str(saved), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and [c["cylinder"] for c in out["cylinders"]] == [1, 2, 3]
    params = load_json(saved)
    for entry, name in zip(params.cylinders, names):
        V_hi, V_low = _keys(name)[0]
        assert entry.V_hi == pytest.approx(V_hi, abs=0.05) and entry.V_low == pytest.approx(V_low, abs=0.05)
    assert main(["identify", str(path), "--method", "linear", "--cylinder", "all"]) == 2
