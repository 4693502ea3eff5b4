"""The identification sequence of 5.2 on logs whose answers are known (the logs of the other
identification mutation tests: hand ramps, steps of known velocity, the linear model integrated
exactly, a short twin log), and its helpers against their formulas (5.20)-(5.22); the linear and
nonlinear stages' wiring with those fits replaced by recorders of what they are given."""

import dataclasses
import inspect

import numpy as np
import pytest

from msplab import twin
from msplab.identification import linearfit, nonlinear, pipeline, steady, steps
from msplab.identification.fitting import FitReport
from msplab.identification.logs import Log
from msplab.models.linear import linear_model
from test_ident_mutation_linearfit import TRUTH as LINEAR_TRUTH
from test_ident_mutation_linearfit import linear_log
from test_ident_mutation_openloop import _ramp_log
from test_ident_mutation_steps import V_HI, V_LOW, _holds, step_log


def _report(method, identified=True):
    return FitReport(method, {"a": 1.0}, {"a": 0.1}, fit_percent_validation=None if identified else 10.0)


def test_result_verdict_and_forms():
    assert not pipeline.PipelineResult([]).identified
    good = pipeline.PipelineResult([_report("ramp"), _report("step")], {"linear": "why"})
    assert good.identified
    d = good.to_dict()
    assert d["method"] == "auto" and d["identified"] is True and d["reasons"] == [] and d["skipped"] == {"linear": "why"}
    assert [s["method"] for s in d["stages"]] == ["ramp", "step"]
    assert good.summary().splitlines()[-2:] == ["linear: skipped (why)", "identified"]
    bad = pipeline.PipelineResult([_report("ramp"), _report("linear", identified=False)])
    assert not bad.identified
    assert bad.to_dict()["reasons"] == ["linear: held-out validation fit 10.0 % is below 50 %"]
    assert bad.summary().splitlines()[-1] == "NOT IDENTIFIED: linear: held-out validation fit 10.0 % is below 50 %"
    # Two stages' reasons, one after the other.
    worse = pipeline.PipelineResult([_report("step", identified=False), _report("linear", identified=False)])
    assert worse.summary().splitlines()[-1] == (
        "NOT IDENTIFIED: step: held-out validation fit 10.0 % is below 50 %; linear: held-out validation fit 10.0 % is below 50 %"
    )


def test_ramp_log_test():
    assert pipeline.is_ramp_log(_ramp_log([0.62, -0.55]))
    assert not pipeline.is_ramp_log(step_log(_holds([0.5, -0.5])))
    assert not pipeline.is_ramp_log(linear_log(seconds=3.0))
    # 99 samples away from 5 V are too few to judge; 100 moving by 5 mV steps are a ramp.
    for n, expected in ((99, False), (100, True)):
        u = np.r_[5.0, 5.0 + 0.005 * np.arange(1, n + 1)]
        assert pipeline.is_ramp_log(Log(t=np.arange(n + 1) * 0.01, u_valve=u[:, None], x=np.full((n + 1, 1), 0.5))) is expected
    # Steps of 11 mV are not a ramp's.
    u = np.r_[5.0, 5.0 + 0.011 * np.arange(1, 300)]
    assert not pipeline.is_ramp_log(Log(t=np.arange(300) * 0.01, u_valve=u[:, None], x=np.full((300, 1), 0.5)))
    # Only samples away from 5 V are judged: 150 ramping ones after 2 s of rest are a ramp.
    u = np.r_[np.full(200, 5.0), 5.0 + 0.005 * np.arange(1, 151)]
    assert pipeline.is_ramp_log(Log(t=np.arange(350) * 0.01, u_valve=u[:, None], x=np.full((350, 1), 0.5)))
    # 80 % ramping is not "most" (more than 80 %).
    u = np.r_[5.0, 5.0 + 0.005 * np.arange(1, 201)]
    u[161:] = u[160]
    assert not pipeline.is_ramp_log(Log(t=np.arange(201) * 0.01, u_valve=u[:, None], x=np.full((201, 1), 0.5)))


def test_with_linear_writes_every_place(thesis):
    out = pipeline._with_linear(thesis, 0.7, 0.5, 0.9, cylinder=2)
    assert out.linear.Kv == 0.7 and (out.linear.V_hi, out.linear.V_low) == (0.5, 0.9)
    assert (out.control.V_hi, out.control.V_low) == (0.5, 0.9)
    assert (out.cylinders[2].V_hi, out.cylinders[2].V_low) == (0.5, 0.9)
    assert out.cylinders[0] == thesis.cylinders[0] and out.cylinders[1] == thesis.cylinders[1]
    keep = pipeline._with_linear(thesis, 0.7, None, 0.9, cylinder=0)
    assert keep.cylinders[0].V_hi == thesis.cylinders[0].V_hi and keep.cylinders[0].V_low == 0.9
    assert keep.linear.V_hi == thesis.linear.V_hi


def test_linear_start_gives_the_asked_model(thesis):
    for wn, zeta in pipeline.LINEAR_STARTS:
        model = linear_model(pipeline._linear_start(thesis, wn, zeta).linear)
        assert model.wn == pytest.approx(wn, rel=1e-12) and model.zeta == pytest.approx(zeta, rel=1e-12)


def test_nonlinear_start_formula(thesis):
    lin = {"Kv": 0.5, "V_hi": 0.6, "V_low": 0.8}
    out = pipeline.nonlinear_start(thesis, thesis, lin)
    # Edges 0.025 / 0.5 = 0.05 V inside the offsets: 0.55 and 0.75 V.
    assert out.actuator.Cv == pytest.approx(thesis.actuator.Cv * 0.5 / thesis.linear.Kv, rel=1e-12)
    assert out.actuator.u_overlap == pytest.approx(0.65) and out.actuator.u_null == pytest.approx(-0.1)
    assert out.actuator.u_edge == 0.1 and out.actuator.mass_piston == thesis.actuator.mass_piston
    # An offset smaller than 0.025 / K_v puts that edge at 0.
    out = pipeline.nonlinear_start(thesis, thesis, {"Kv": 0.5, "V_hi": 0.03, "V_low": 0.8})
    assert out.actuator.u_overlap == pytest.approx(0.375) and out.actuator.u_null == pytest.approx(-0.375)
    # The edge rounding starts at 0.1 V whatever the given parameters' (here 0.3 V).
    rounded = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, u_edge=0.3))
    assert pipeline.nonlinear_start(rounded, thesis, lin).actuator.u_edge == 0.1


def test_ramp_log_gives_offsets_only(thesis):
    # Offsets none of the prior's places holds (cylinders 0.74/0.58, 0.5/0.55, 0.55/0.78; 0.59/0.78).
    log = _ramp_log([0.62, -0.47])
    result = pipeline.identify(log, thesis, cylinder=1)
    assert [r.method for r in result.stages] == ["ramp"]
    assert result.skipped == {k: "a ramp log: offsets only" for k in ("step", "linear", "nonlinear")}
    assert result.params.cylinders[1].V_hi == pytest.approx(0.62, abs=1.01e-3)
    assert result.params.cylinders[1].V_low == pytest.approx(0.47, abs=1.01e-3)
    assert result.params.control.V_hi == result.params.cylinders[1].V_hi
    assert result.params.linear.Kv == thesis.linear.Kv
    # By default the log is of cylinder 1 (index 0).
    first = pipeline.identify(log, thesis).params.cylinders
    assert (first[0].V_hi, first[0].V_low) == (result.params.cylinders[1].V_hi, result.params.cylinders[1].V_low)
    assert first[1] == thesis.cylinders[1]


def test_step_log_gives_kv_then_the_linear_model(thesis):
    log = step_log(_holds([0.3, -0.3, 0.6, -0.6, 0.9, -0.9], a=0.6, b=0.0), x0=0.3)
    result = pipeline.identify(log, thesis, offsets=(V_HI, V_LOW), cylinder=2, run_nonlinear=False)
    assert [r.method for r in result.stages] == ["step", "linear"]
    assert result.skipped["ramp"] == f"no ramps in the log; offsets given: V_hi {V_HI:g} V, V_low {V_LOW:g} V"
    assert result.skipped["nonlinear"] == "not asked for"
    step, linear = result.stages
    assert step.estimates["Kv"] == pytest.approx(0.6, abs=3e-3)
    # The linear stage starts from the step's K_v and the given offsets, from each start.
    start = linear.extra["start"]
    assert (start["wn"], start["zeta"]) in pipeline.LINEAR_STARTS
    assert start["Kv"] == step.estimates["Kv"] and (start["V_hi"], start["V_low"]) == (V_HI, V_LOW)
    assert result.params.name == "auto identification of steps"
    assert result.params.linear.Kv == linear.estimates["Kv"] and result.params.cylinders[2].V_hi == linear.estimates["V_hi"]


def test_random_log_linear_stage_from_the_generic_start(thesis):
    log = linear_log(seconds=6.0)
    result = pipeline.identify(log, thesis, run_nonlinear=False)
    assert [r.method for r in result.stages] == ["linear"]
    assert result.skipped["ramp"] == "no ramps in the log"
    assert result.skipped["step"].startswith("linear: not a step log")
    assert result.skipped["nonlinear"] == "not asked for"
    linear = result.stages[0]
    assert {k: linear.extra["start"][k] for k in ("Kv", "V_hi", "V_low")} == pipeline.GENERIC_START
    # The better of the two starts by fit: here both find the model, within its errors.
    for name, truth in LINEAR_TRUTH.items():
        assert abs(linear.estimates[name] - truth) < 4 * linear.std[name], name
    # Of the two starts the kept one fits best.
    other = [s for s in pipeline.LINEAR_STARTS if s != (linear.extra["start"]["wn"], linear.extra["start"]["zeta"])][0]
    start = pipeline._with_linear(pipeline._linear_start(thesis, *other), 0.5, 0.5, 0.5, 0)
    assert linearfit.fit_linear(log, start).fit_percent <= linear.fit_percent
    # Given offsets replace the generic ones.
    given = pipeline.identify(log, thesis, run_nonlinear=False, offsets=(0.55, 0.75))
    assert (given.stages[0].extra["start"]["V_hi"], given.stages[0].extra["start"]["V_low"]) == (0.55, 0.75)


def test_random_twin_log_runs_the_nonlinear_stage(far, thesis):
    from test_ident_mutation_nonlinear import _log

    log = _log(far)
    result = pipeline.identify(log, thesis, substeps=1, nonlinear_budget=20.0, nonlinear_seconds=2.0, supply=6e5)
    assert [r.method for r in result.stages] == ["linear", "nonlinear"]
    nl = result.stages[1]
    # The stage's settings: dead band free, mass held, supply given, three starts at most.
    assert nl.extra["valve_dead_band_fitted"] and "mass" not in nl.estimates and nl.extra["supply"] == "given"
    assert nl.extra["samples_fit"] == 200 and nl.extra["budget_s"] == 20.0 and nl.extra["substeps"] == 1
    assert len(nl.extra["starts"]) <= 3
    if nl.params is not None and nl.identified:
        assert result.params.actuator == nl.params.actuator
    else:
        assert result.params.actuator.Cv == thesis.actuator.Cv


def _random_log():
    """A random valve input (neither ramps nor rests at 5 V): the linear and nonlinear stages' log."""
    u = 5.0 + np.random.default_rng(2).uniform(-1.0, 1.0, 400)
    return Log(t=np.arange(400) * 0.01, u_valve=u[:, None], x=np.full((400, 1), 0.6), source="random")


@pytest.fixture
def recorded(monkeypatch, thesis):
    """The linear and nonlinear fits replaced by recorders: each linear start's fit figure is
    taken from ``calls["scores"]``, its estimates are K_v 0.4 + 0.1 i, V_hi 0.61 + 0.01 i and
    V_low 0.71 + 0.01 i for start i; the nonlinear fit returns ``calls["nl_report"]``."""
    calls = {"linear": [], "nonlinear": [], "scores": [80.0, 90.0]}

    def fit_linear(log, start, stroke=None):
        i = len(calls["linear"]) % len(pipeline.LINEAR_STARTS)
        calls["linear"].append((start, stroke))
        estimates = {"Kv": 0.4 + 0.1 * i, "V_hi": 0.61 + 0.01 * i, "V_low": 0.71 + 0.01 * i}
        return FitReport("linear", estimates, {k: 0.01 for k in estimates}, fit_percent=calls["scores"][i],
                         params=dataclasses.replace(start, name=f"start {i}"))

    def fit_nonlinear(log, params, **options):
        calls["nonlinear"].append((params, options))
        return calls["nl_report"]

    monkeypatch.setattr(linearfit, "fit_linear", fit_linear)
    monkeypatch.setattr(nonlinear, "fit_nonlinear", fit_nonlinear)
    fitted = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, Cv=2.5 * thesis.actuator.Cv))
    calls["nl_report"] = FitReport("nonlinear", {"a": 1.0}, {"a": 0.1}, params=fitted)
    return calls


def test_linear_stage_keeps_the_best_start(recorded, thesis):
    log = _random_log()
    for scores, kept in (([80.0, 90.0], 1), ([90.0, 80.0], 0), ([None, 70.0], 1), ([70.0, None], 0)):
        recorded["linear"].clear()
        recorded["scores"] = scores
        result = pipeline.identify(log, thesis, run_nonlinear=False, cylinder=2)
        linear = result.stages[0]
        assert linear.fit_percent == scores[kept] and linear.params.name == f"start {kept}"
        # Each start: the model of LINEAR_STARTS' w_n and zeta, K_v and offsets generic, the prior's stroke.
        for (start, stroke), (wn, zeta) in zip(recorded["linear"], pipeline.LINEAR_STARTS, strict=True):
            model = linear_model(start.linear)
            assert model.wn == pytest.approx(wn, rel=1e-12) and model.zeta == pytest.approx(zeta, rel=1e-12)
            assert (start.linear.Kv, start.linear.V_hi, start.linear.V_low) == (0.5, 0.5, 0.5)
            assert stroke == thesis.actuator.stroke
        assert linear.extra["start"] == {"wn": pipeline.LINEAR_STARTS[kept][0], "zeta": pipeline.LINEAR_STARTS[kept][1],
                                         "Kv": 0.5, "V_hi": 0.5, "V_low": 0.5}
        # The kept fit's estimates in every place, on its own parameter set.
        params = result.params
        assert params.linear.Kv == pytest.approx(0.4 + 0.1 * kept, abs=1e-15)
        offsets = (params.cylinders[2].V_hi, params.cylinders[2].V_low)
        assert offsets == pytest.approx((0.61 + 0.01 * kept, 0.71 + 0.01 * kept), abs=1e-15)
        assert (params.control.V_hi, params.linear.V_low) == (params.cylinders[2].V_hi, params.cylinders[2].V_low)
        assert params.linear.volume_total == linear.params.linear.volume_total
        assert params.name == "auto identification of random"
    # A given stroke reaches the fits.
    recorded["linear"].clear()
    pipeline.identify(log, thesis, run_nonlinear=False, stroke=0.8)
    assert [stroke for _, stroke in recorded["linear"]] == [0.8, 0.8]


def test_nonlinear_stage_options_and_start(recorded, thesis):
    log = _random_log()
    result = pipeline.identify(log, thesis)
    assert [r.method for r in result.stages] == ["linear", "nonlinear"] and "nonlinear" not in result.skipped
    params, options = recorded["nonlinear"][0]
    # Dead band free, mass held, three starts; the defaults: 120 s of wall time, the twin's
    # substeps, the first NONLINEAR_SECONDS of the log, stick-slip friction, supply not given.
    assert options == {"budget": 120.0, "valve": True, "friction": "stick-slip", "supply": None, "fit_mass": False,
                       "substeps": inspect.signature(twin.Twin).parameters["substeps"].default, "starts": 3,
                       "fit_seconds": pipeline.NONLINEAR_SECONDS}
    # Started from the kept linear fit (start 1: K_v 0.5, V_hi 0.62, V_low 0.72) by nonlinear_start's
    # formula, C_v scaled from the prior's.
    assert params.actuator.Cv == pytest.approx(thesis.actuator.Cv * 0.5 / thesis.linear.Kv, rel=1e-12)
    assert params.actuator.u_overlap == pytest.approx(0.62, rel=1e-12)
    assert params.actuator.u_null == pytest.approx(-0.05, rel=1e-12)
    # Identified: its actuator is the result's.
    assert result.params.actuator == recorded["nl_report"].params.actuator
    recorded["nonlinear"].clear()
    pipeline.identify(log, thesis, nonlinear_budget=7.0, friction="smooth", supply=6e5, substeps=2, nonlinear_seconds=None)
    options = recorded["nonlinear"][0][1]
    assert (options["budget"], options["friction"], options["supply"], options["substeps"], options["fit_seconds"]) == (
        7.0, "smooth", 6e5, 2, None)
    # Not identified, or without parameters: the linear stage's actuator stays.
    fitted = recorded["nl_report"].params
    for report in (FitReport("nonlinear", {"a": 1.0}, {"a": 0.1}, fit_percent_validation=10.0, params=fitted),
                   FitReport("nonlinear", {"a": 1.0}, {"a": 0.1})):
        recorded["nl_report"] = report
        assert pipeline.identify(log, thesis).params.actuator == thesis.actuator


def test_nonlinear_stage_reports_the_models_steady_kv(recorded, monkeypatch, thesis):
    # The fitted set's own offsets (steady.steady_offsets: where it slides steadily at 2.5 cm/s)
    # and K_v per direction there (steady.steady_kv), with the stage's friction law; the solve in
    # extra; no standard error (NaN, null in JSON); the fit's own estimates kept.
    fitted = recorded["nl_report"].params
    result = pipeline.identify(_random_log(), thesis, friction="smooth", cylinder=1)
    nl = result.stages[-1]
    offsets = steady.steady_offsets(fitted, friction="smooth")
    gain = steady.steady_kv(fitted, offsets=offsets, friction="smooth")
    assert (nl.estimates["V_hi"], nl.estimates["V_low"]) == offsets == (gain.V_hi, gain.V_low)
    assert (nl.estimates["Kv_ext"], nl.estimates["Kv_ret"]) == (gain.Kv_ext, gain.Kv_ret)
    assert nl.extra["steady_state"] == gain.to_dict() and nl.estimates["a"] == 1.0
    for k in ("V_hi", "V_low", "Kv_ext", "Kv_ret"):
        assert np.isnan(nl.std[k]) and nl.to_dict()[f"{k}_std"] is None
    # Identified: the parameter set takes its actuator, those offsets and the mean K_v (the
    # linear model's w_n and zeta stay the kept linear fit's, start 1).
    params = result.params
    assert params.actuator == fitted.actuator
    assert (params.control.V_hi, params.control.V_low) == offsets == (params.cylinders[1].V_hi, params.cylinders[1].V_low)
    assert (params.linear.V_hi, params.linear.V_low) == offsets and params.cylinders[0] == thesis.cylinders[0]
    assert params.linear.Kv == pytest.approx(0.5 * (gain.Kv_ext + gain.Kv_ret), rel=1e-15)
    assert params.linear.volume_total == pipeline._linear_start(thesis, *pipeline.LINEAR_STARTS[1]).linear.volume_total
    # The fitted set and the friction law are what the solves are given (at 2 m/s the two laws'
    # steady states agree to 1e-9, so the numbers alone do not show the law).
    given, solve_offsets, solve_kv = [], steady.steady_offsets, steady.steady_kv
    monkeypatch.setattr(steady, "steady_offsets", lambda params, friction: given.append((params, friction)) or offsets)
    monkeypatch.setattr(steady, "steady_kv", lambda params, offsets, friction: given.append((params, offsets, friction)) or gain)
    pipeline.identify(_random_log(), thesis, friction="smooth")
    assert given == [(fitted, "smooth"), (fitted, offsets, "smooth")]
    monkeypatch.setattr(steady, "steady_offsets", solve_offsets)
    monkeypatch.setattr(steady, "steady_kv", solve_kv)
    # Not identified: neither the actuator nor the model's offsets and K_v go into the set.
    recorded["nl_report"] = dataclasses.replace(recorded["nl_report"], fit_percent_validation=10.0)
    result = pipeline.identify(_random_log(), thesis)
    assert "V_hi" in result.stages[-1].estimates and result.params.actuator == thesis.actuator
    assert (result.params.linear.Kv, result.params.control.V_hi) == (0.5, 0.62)
    # A fitted set with no steady sliding (a load past what the supply lifts): a warning saying
    # why, no estimate.
    act = fitted.actuator
    heavy = dataclasses.replace(fitted, actuator=dataclasses.replace(act, F_load=2 * (act.P_supply - act.P_atm) * act.area_A))
    recorded["nl_report"] = FitReport("nonlinear", {"a": 1.0}, {"a": 0.1}, params=heavy)
    nl = pipeline.identify(_random_log(), thesis).stages[-1]
    assert "Kv_ext" not in nl.estimates and "V_hi" not in nl.estimates and "steady_state" not in nl.extra
    assert len(nl.warnings) == 1 and nl.warnings[0].startswith(
        "no K_v from the model's steady state: no valve voltage found at which the model slides steadily at +0.025 m/s")
    # No parameter set: the report as the fit gave it.
    recorded["nl_report"] = bare = FitReport("nonlinear", {"a": 1.0}, {"a": 0.1})
    assert pipeline.identify(_random_log(), thesis).stages[-1] is bare


def test_nonlinear_stage_reads_kv_at_given_offsets(recorded, thesis):
    # Offsets measured on ramps of the rig (given): K_v at those, no offsets of the model's among
    # the estimates, and those offsets with the mean K_v in the identified set.
    fitted = recorded["nl_report"].params
    result = pipeline.identify(_random_log(), thesis, offsets=(0.57, 0.63), friction="smooth")
    nl = result.stages[-1]
    gain = steady.steady_kv(fitted, offsets=(0.57, 0.63), friction="smooth")
    assert (nl.estimates["Kv_ext"], nl.estimates["Kv_ret"]) == (gain.Kv_ext, gain.Kv_ret)
    assert "V_hi" not in nl.estimates and "V_low" not in nl.std and nl.extra["steady_state"] == gain.to_dict()
    params = result.params
    assert (params.control.V_hi, params.cylinders[0].V_low) == (0.57, 0.63)
    assert params.linear.Kv == pytest.approx(0.5 * (gain.Kv_ext + gain.Kv_ret), rel=1e-15)


def test_step_stage_offsets_and_kv_start_the_linear_stage(recorded, monkeypatch, thesis):
    given = []

    def fit_steps(log, V_hi, V_low, stroke):
        given.append((V_hi, V_low, stroke))
        return recorded["step_report"]

    monkeypatch.setattr(steps, "fit_steps", fit_steps)
    # Offsets read off the steps: they and the steps' K_v start both linear fits.
    recorded["step_report"] = FitReport("step", {"Kv": 0.45, "V_hi": 0.52, "V_low": 0.66}, {"Kv": 0.01})
    result = pipeline.identify(_random_log(), thesis, stroke=0.9)
    assert given == [(None, None, 0.9)] and [r.method for r in result.stages] == ["step", "linear", "nonlinear"]
    assert [(s.linear.Kv, s.linear.V_hi, s.linear.V_low) for s, _ in recorded["linear"]] == [(0.45, 0.52, 0.66)] * 2
    # On a step log the nonlinear stage fits the first two thirds whatever nonlinear_seconds says.
    assert "nonlinear" not in result.skipped and recorded["nonlinear"][0][1]["fit_seconds"] is None
    recorded["nonlinear"].clear()
    pipeline.identify(_random_log(), thesis, nonlinear_seconds=5.0)
    assert recorded["nonlinear"][0][1]["fit_seconds"] is None
    # Offsets given and not read off the steps: the given ones go on.
    recorded["linear"].clear()
    recorded["step_report"] = FitReport("step", {"Kv": 0.45}, {"Kv": 0.01})
    pipeline.identify(_random_log(), thesis, offsets=(0.57, 0.63))
    assert given[-1] == (0.57, 0.63, thesis.actuator.stroke)
    assert [(s.linear.Kv, s.linear.V_hi, s.linear.V_low) for s, _ in recorded["linear"]] == [(0.45, 0.57, 0.63)] * 2
