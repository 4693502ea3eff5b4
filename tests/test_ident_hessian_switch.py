"""The shooting fit's Hessian choice (``fitting.shooting_fit(hessian=...)``): Gauss-Newton, exact,
or Gauss-Newton until it cycles across the model's corners and then exact from its last iterate
(the nonlinear fit's choice, ``nonlinear.HESSIAN``).

Fast by design: the cycle rule is driven with scripted iterates, the switch with scripted solver
runs, and the real solves are on a three-parameter linear model whose least-squares answer is
known in closed form. The measured convergence on 60 s logs is in
``benchmarks/bench_identification.py``; the heavy tests at the end run it.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from msplab import twin
from msplab.identification import experiments, fitting, nonlinear
from msplab.identification.fitting import CYCLE_SPREAD, CYCLE_WINDOW, CYCLING, STALL_VIOLATION, _Stall


def _iterate(stall, f, g):
    return int(stall.eval([np.zeros(2), f, np.array([g]), np.zeros(2), np.array([0.0]), np.zeros(0)])[0])


def test_a_cycling_gauss_newton_run_is_stopped_after_its_window():
    # Objective within 0.5 % (1000 +- 2.5) and the constraints never under STALL_VIOLATION: the
    # window's last iterate stops it as cycling, not before, and not as stalled (converged).
    spread = 0.5 * CYCLE_SPREAD * 1000.0
    cycling = _Stall(2, 1, cycle=True)
    stops = [_iterate(cycling, 1000.0 + spread * (k % 2), 10 * STALL_VIOLATION) for k in range(CYCLE_WINDOW)]
    assert stops == [0] * (CYCLE_WINDOW - 1) + [1]
    assert cycling.cycling and not cycling.stalled
    # Without ``cycle`` (a Gauss-Newton or exact run of its own) the same iterates never stop it.
    plain = _Stall(2, 1)
    assert max(_iterate(plain, 1000.0 + spread * (k % 2), 10 * STALL_VIOLATION) for k in range(3 * CYCLE_WINDOW)) == 0


def test_a_run_still_moving_or_feasible_once_is_not_cycling():
    # Spread 1.5 times CYCLE_SPREAD: still converging (the LuGre rig's GN run moves 6-40 %).
    moving = _Stall(2, 1, cycle=True)
    wide = 1.5 * CYCLE_SPREAD * 1000.0
    assert max(_iterate(moving, 1000.0 + wide * (k % 2), 0.05) for k in range(3 * CYCLE_WINDOW)) == 0
    # One iterate in the window with the constraints held to STALL_VIOLATION: not cycling until
    # it leaves the window (CYCLE_WINDOW iterates later).
    once = _Stall(2, 1, cycle=True)
    violations = [0.05] * 5 + [0.5 * STALL_VIOLATION] + [0.05] * (2 * CYCLE_WINDOW)
    stops = [_iterate(once, 1000.0, v) for v in violations]
    assert stops.index(1) == 5 + CYCLE_WINDOW
    # The spread is relative to the objective's size: the same 0.5 % of an objective of 1e6.
    big = _Stall(2, 1, cycle=True)
    stops = [_iterate(big, -1e6 - 0.5 * CYCLE_SPREAD * 1e6 * (k % 2), 0.05) for k in range(CYCLE_WINDOW)]
    assert stops[-1] == 1


def test_the_cycle_rule_at_its_limits():
    # The limits as documented: a violation of exactly STALL_VIOLATION is not "held to" it (the
    # stall rule's `<`), so such a window can cycle; a spread of exactly CYCLE_SPREAD of the
    # objective's size is not "less than" it. 0.01 * 100.0 is 1.0 in floats, the spread of 100/99.
    assert CYCLE_SPREAD * 100.0 == 100.0 - 99.0
    held = _Stall(2, 1, cycle=True)
    assert [_iterate(held, 100.0 - 0.5 * (k % 2), STALL_VIOLATION) for k in range(CYCLE_WINDOW)][-1] == 1
    at_spread = _Stall(2, 1, cycle=True)
    assert max(_iterate(at_spread, 100.0 - (k % 2), 0.05) for k in range(3 * CYCLE_WINDOW)) == 0
    # The size is the larger magnitude in the window: 99.5/100.5 spread 1.0, under 1 % of 100.5
    # (1.005) but not of 99.5 (0.995); of either sign.
    for sign in (1.0, -1.0):
        wide = _Stall(2, 1, cycle=True)
        assert [_iterate(wide, sign * (99.5 + (k % 2)), 0.05) for k in range(CYCLE_WINDOW)][-1] == 1, sign

def _linear_problem(seed=0, K=60):
    """A scalar model z+ = a z + b u with a measured state, its data and the closed-form answer.

    With every state free and the model as constraints, the shooting fit is the output-error
    fit of (a, b, z_0): its answer is the least-squares fit of the simulated output, computed
    here by scipy on the single-shooting form.
    """
    from scipy.optimize import least_squares

    rng = np.random.default_rng(seed)
    u = rng.choice([-1.0, 1.0], size=K)
    a, b, z0 = 0.9, 0.5, 0.3

    def simulate(p):
        z = [p[2]]
        for k in range(K):
            z.append(p[0] * z[-1] + p[1] * u[k])
        return np.array(z)

    y = simulate([a, b, z0]) + rng.normal(0.0, 0.01, K + 1)
    answer = least_squares(lambda p: simulate(p) - y, [0.5, 0.2, 0.0], xtol=1e-14, ftol=1e-14).x
    zo, zn, uu, th = ca.SX.sym("zo"), ca.SX.sym("zn"), ca.SX.sym("u"), ca.SX.sym("th", 2)
    step = ca.Function("step", [zo, zn, uu, th], [zn - th[0] * zo - th[1] * uu])
    args = (step, u[None, :], y[None, :], [0], np.array([0.01]), np.array([0.5, 0.2]),
            (np.array([-2.0, -2.0]), np.array([2.0, 2.0])), y[None, :], (np.array([-10.0]), np.array([10.0])))
    return args, answer


@pytest.mark.parametrize("hessian", fitting.HESSIANS)
def test_each_hessian_finds_the_least_squares_answer(hessian):
    args, answer = _linear_problem()
    sol = fitting.shooting_fit(*args, hessian=hessian, covariance=False)
    assert sol.status == "Solve_Succeeded"
    np.testing.assert_allclose(np.r_[sol.theta, sol.z[0, 0]], answer, rtol=1e-6, atol=1e-8)
    # A converging Gauss-Newton run never hands over to the exact Hessian.
    assert sol.switched == 0


def test_an_unknown_hessian_is_refused_by_name():
    args, _ = _linear_problem()
    with pytest.raises(ValueError, match=r"shooting_fit: hessian = 'newton'; allowed 'gauss-newton', 'exact', 'switch'"):
        fitting.shooting_fit(*args, hessian="newton")


def test_a_cycling_run_goes_on_with_the_exact_hessian_from_its_iterate(monkeypatch):
    # Scripted solver runs: Gauss-Newton cycles after 7 iterations and 2 s, then the exact run
    # converges in 3 iterations and 1 s; the two share max_iter and the budget, and the
    # reported solver time is the two runs' own.
    calls = []
    real = fitting._ipopt

    def scripted(w, R, g, w0, lbw, ubw, max_iter, tol, budget=float("inf"), hessian="gauss-newton", cycle=False):
        calls.append({"w0": np.asarray(w0, float).copy(), "max_iter": max_iter, "tol": tol, "budget": budget,
                      "hessian": hessian, "cycle": cycle})
        if len(calls) == 1:
            return np.asarray(w0, float) + 1.0, 7, 2.0, CYCLING
        return np.asarray(w0, float) * 2.0, 3, 1.0, "Solve_Succeeded"

    monkeypatch.setattr(fitting, "_ipopt", scripted)
    args, _ = _linear_problem()
    sol = fitting.shooting_fit(*args, hessian="switch", max_iter=50, tol=1e-5, budget=10.0, covariance=False)
    assert [(c["hessian"], c["cycle"], c["max_iter"]) for c in calls] == [("gauss-newton", True, 50), ("exact", False, 43)]
    # The budget is wall time from the call (the problem's construction included), shared.
    assert 0 < calls[1]["budget"] <= calls[0]["budget"] < 10.0
    assert [c["tol"] for c in calls] == [1e-5, 1e-5]
    np.testing.assert_array_equal(calls[1]["w0"], calls[0]["w0"] + 1.0)
    assert (sol.status, sol.iterations, sol.solve_time, sol.switched) == ("Solve_Succeeded", 10, 3.0, 7)
    np.testing.assert_allclose(sol.theta, 2.0 * (args[5] + 1.0), rtol=1e-12)
    # A run stopped for another reason (its budget) is not handed over; plain Gauss-Newton is
    # never asked to watch for cycling.
    calls.clear()
    monkeypatch.setattr(fitting, "_ipopt", lambda *a, **k: (calls.append(a) or (np.asarray(a[3], float), 4, 1.0, fitting.OVER_BUDGET)))
    sol = fitting.shooting_fit(*args, hessian="switch", covariance=False)
    assert len(calls) == 1 and sol.status == fitting.OVER_BUDGET and sol.switched == 0
    calls.clear()
    seen = []
    monkeypatch.setattr(fitting, "_ipopt", lambda *a: (seen.append(a[-2:]), real(*a))[1])
    fitting.shooting_fit(*args, hessian="gauss-newton", covariance=False)
    assert seen == [("gauss-newton", False)]


def _spy(monkeypatch):
    """Record, for each IPOPT solver built, whether it was given the Gauss-Newton Hessian
    (``hess_lag``) and whether its callback watches for cycling."""
    built = []
    nlpsol = fitting.ca.nlpsol

    def solver(name, plugin, nlp, options):
        built.append({"gauss_newton": "hess_lag" in options, "cycle": options["iteration_callback"].cycle})
        return nlpsol(name, plugin, nlp, options)

    monkeypatch.setattr(fitting.ca, "nlpsol", solver)
    return built


def test_each_hessian_is_the_one_ipopt_is_given(monkeypatch):
    # _ipopt's docstring: "gauss-newton" hands IPOPT lam_f J^T J as hess_lag, "exact" leaves
    # CasADi's exact Hessian; only the Gauss-Newton run of a switch watches for cycling.
    # least_squares (linear residuals) uses Gauss-Newton.
    args, _ = _linear_problem()
    built = _spy(monkeypatch)
    for hessian in fitting.HESSIANS:
        fitting.shooting_fit(*args, hessian=hessian, covariance=False)
    assert built == [{"gauss_newton": True, "cycle": False}, {"gauss_newton": False, "cycle": False},
                     {"gauss_newton": True, "cycle": True}]
    built.clear()
    x = ca.MX.sym("x", 2)
    fitting.least_squares(ca.Function("r", [x], [x - ca.DM([1.0, 2.0])]), [0.0, 0.0], [-5.0, -5.0], [5.0, 5.0])
    assert built == [{"gauss_newton": True, "cycle": False}]


def test_the_exact_run_after_a_switch_finds_the_least_squares_answer(monkeypatch):
    # Gauss-Newton scripted to cycle after 7 iterations at a point off the optimum; the real
    # exact run from there, not itself watched for cycling, ends at the closed-form answer.
    args, answer = _linear_problem()
    real = fitting._ipopt
    handed = []

    def cycled_first(*a):
        if not handed:
            handed.append(np.asarray(a[3], float) + 0.05)
            return handed[0], 7, 0.5, CYCLING
        return real(*a)

    monkeypatch.setattr(fitting, "_ipopt", cycled_first)
    built = _spy(monkeypatch)
    sol = fitting.shooting_fit(*args, hessian="switch")  # with its covariance, the other return
    assert built == [{"gauss_newton": False, "cycle": False}]
    assert sol.status == "Solve_Succeeded" and sol.switched == 7 and sol.iterations > 7
    np.testing.assert_allclose(np.r_[sol.theta, sol.z[0, 0]], answer, rtol=1e-6, atol=1e-8)

def test_a_real_cycle_stop_is_reported_and_handed_over(monkeypatch):
    # The cycle rule made to fire on the real solver's third iterate (any spread under an
    # infinite one, the constraints never held to a violation of 0): IPOPT's own status for a
    # callback's stop is User_Requested_Stop; _ipopt reports it as CYCLING, so shooting_fit
    # switches after those 2 iterations and the exact run ends at the closed-form answer.
    monkeypatch.setattr(fitting, "CYCLE_WINDOW", 3)
    monkeypatch.setattr(fitting, "CYCLE_SPREAD", float("inf"))
    monkeypatch.setattr(fitting, "STALL_VIOLATION", 0.0)
    args, answer = _linear_problem()
    sol = fitting.shooting_fit(*args, hessian="switch", covariance=False)
    assert (sol.status, sol.switched) == ("Solve_Succeeded", 2)
    np.testing.assert_allclose(np.r_[sol.theta, sol.z[0, 0]], answer, rtol=1e-6, atol=1e-8)

def test_the_nonlinear_fit_uses_the_switch_and_its_tolerance(far, monkeypatch):
    # fit_nonlinear hands shooting_fit the documented Hessian and tolerance, and reports the
    # Gauss-Newton iterations each start ran before the switch.
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=3, substeps=1), 1000.0, seed=4)
    log = experiments.run(experiments.random_control(3.0, far.control.V_hi, far.control.V_low, seed=3), plant)
    seen = []
    real = nonlinear.shooting_fit

    def spy(*args, **kwargs):
        seen.append((kwargs["hessian"], kwargs["tol"]))
        sol = real(*args, **kwargs)
        sol.switched = 5
        return sol

    monkeypatch.setattr(nonlinear, "shooting_fit", spy)
    report = nonlinear.fit_nonlinear(log, far, substeps=1, budget=60.0)
    assert (nonlinear.HESSIAN, nonlinear.TOL) == ("switch", 1e-4)
    assert seen == [("switch", 1e-4)]
    assert report.extra["starts"][0]["gauss_newton_iterations_before_exact"] == 5


@pytest.mark.heavy
def test_far_twin_60s_log_converges_after_the_switch(thesis):
    # The bench's far twin (benchmarks/bench_identification.py): mass +30 %, friction and
    # viscosity x1.5, 6 bar; 60 s random control input, pressures logged. Its nonlinear stage
    # (15 s window, 2 substeps, dead band free) cycled under Gauss-Newton to its limit (835
    # iterations) before the switch; now Gauss-Newton hands over and the exact Hessian converges.
    from msplab.identification import pipeline

    a = thesis.actuator
    far = dataclasses.replace(thesis, actuator=dataclasses.replace(
        a, mass_piston=1.3 * a.mass_piston, F_static=1.5 * a.F_static, F_coulomb=1.5 * a.F_coulomb,
        beta=1.5 * a.beta, P_supply=600000.0))
    plant = experiments.TwinPlant(twin.single(far, noise_std=2e-4, seed=1), 1000.0, seed=2)
    log = experiments.run(experiments.random_control(60.0, 0.59, 0.78, seed=3), plant)
    result = pipeline.identify(log, thesis, substeps=2, nonlinear_seconds=15.0, nonlinear_budget=600.0)
    nl = result.stages[-1]
    assert nl.method == "nonlinear" and nl.status == "Solve_Succeeded" and nl.identified, nl.reasons
    assert nl.extra["starts"][0]["gauss_newton_iterations_before_exact"] > 0  # Gauss-Newton cycled
    assert nl.fit_percent_validation >= 90.0
    # The valve, which the friction's step bias (module docstring of nonlinear) leaves alone:
    # the dead band within the model's own edge smoothing (valve.EPS_U, 2 mV) of the twin's,
    # C_v within 1 %.
    from msplab.models.valve import EPS_U

    for name in ("u_overlap", "u_null", "u_edge"):
        assert abs(nl.estimates[name] - getattr(far.actuator, name)) < EPS_U, name
    assert nl.estimates["Cv"] == pytest.approx(far.actuator.Cv, rel=0.01)
