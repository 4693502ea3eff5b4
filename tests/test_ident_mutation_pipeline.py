"""The identification sequence of 5.2 on logs whose answers are known (the logs of the other
identification mutation tests: hand ramps, steps of known velocity, the linear model integrated
exactly, a short twin log), and its helpers against their formulas (5.20)-(5.22)."""


import numpy as np
import pytest

from msplab.identification import linearfit, pipeline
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


def test_ramp_log_gives_offsets_only(thesis):
    result = pipeline.identify(_ramp_log([0.62, -0.55]), thesis, cylinder=1)
    assert [r.method for r in result.stages] == ["ramp"]
    assert result.skipped == {k: "a ramp log: offsets only" for k in ("step", "linear", "nonlinear")}
    assert result.params.cylinders[1].V_hi == pytest.approx(0.62, abs=1.01e-3)
    assert result.params.cylinders[1].V_low == pytest.approx(0.55, abs=1.01e-3)
    assert result.params.control.V_hi == result.params.cylinders[1].V_hi
    assert result.params.linear.Kv == thesis.linear.Kv


def test_step_log_gives_kv_then_the_linear_model(thesis):
    log = step_log(_holds([0.3, -0.3, 0.6, -0.6, 0.9, -0.9], a=0.6, b=0.0), x0=0.3)
    result = pipeline.identify(log, thesis, offsets=(V_HI, V_LOW), cylinder=2)
    assert [r.method for r in result.stages] == ["step", "linear"]
    assert result.skipped["ramp"] == f"no ramps in the log; offsets given: V_hi {V_HI:g} V, V_low {V_LOW:g} V"
    assert result.skipped["nonlinear"] == "a step log: the nonlinear model is fitted to a random input"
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
