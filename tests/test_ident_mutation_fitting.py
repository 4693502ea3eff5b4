"""The fitting machinery against closed forms: the fit figure, residual statistics, reports, and
the Gauss-Newton errors of both solvers checked on problems solved by hand (ordinary least
squares' textbook errors; a first-order discrete system whose single-shooting Jacobian is
written out here by forward sensitivities)."""

import casadi as ca
import numpy as np
import pytest

from msplab.identification import fitting as fit
from msplab.identification.fitting import FitReport


def test_fit_percent_definition():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit.fit_percent(y, y) == 100.0
    assert fit.fit_percent(y, np.full(4, 1.5)) == pytest.approx(0.0, abs=1e-12)
    # ||y - yhat|| = 1, ||y - mean|| = sqrt(5): 100 (1 - 1/sqrt 5).
    assert fit.fit_percent(y, y + np.array([1.0, 0, 0, 0])) == pytest.approx(100 * (1 - 1 / np.sqrt(5)), rel=1e-12)
    assert np.isnan(fit.fit_percent(np.ones(3), np.zeros(3)))
    # NaN entries of y are left out (the mean too).
    assert fit.fit_percent(np.r_[y, np.nan], np.r_[y, 7.0]) == 100.0
    two = np.column_stack([y, 2 * y])
    assert fit.fit_percent(two, two) == 100.0


def test_residual_stats_by_hand():
    s = fit.residual_stats(np.array([1.0, -1.0, 1.0, -1.0, np.nan]))
    # Mean 0, std 1, largest 1, lag-1 autocorrelation -3/4.
    assert s == {"mean": 0.0, "std": 1.0, "max_abs": 1.0, "lag1": -0.75}
    s = fit.residual_stats(np.array([[3.0], [5.0], [4.0], [8.0]]))
    d = np.array([-2.0, 0.0, -1.0, 3.0])
    assert s["mean"] == 5.0 and s["max_abs"] == 8.0 and s["std"] == pytest.approx(np.sqrt(3.5))
    assert s["lag1"] == pytest.approx(np.dot(d[1:], d[:-1]) / np.dot(d, d))
    assert np.isnan(fit.residual_stats(np.array([1.0, 2.0]))["lag1"])
    assert np.isnan(fit.residual_stats(np.zeros(5))["lag1"])


def _report(**kw):
    base = dict(method="m", estimates={"a": 1.0, "b": 2.0}, std={"a": 0.1, "b": 0.2})
    return FitReport(**{**base, **kw})


def test_reasons_for_distrust():
    assert _report().identified and _report().reasons == []
    assert _report(fit_percent_validation=50.0).identified
    assert _report(fit_percent_validation=49.9).reasons == ["held-out validation fit 49.9 % is below 50 %"]
    assert not _report(fit_percent_validation=float("nan")).identified
    for status in fit.LIMIT_STATUSES + (fit.OVER_BUDGET,):
        assert _report(status=status, iterations=7).reasons == [f"the solver stopped at a limit ({status}) after 7 iterations"]
    assert _report(status=fit.STALLED).identified and _report(status="Solve_Succeeded").identified
    # On a bound: within 1e-3 of the bound interval (here 0.01 of [0, 10]).
    assert _report(bounds={"a": (0.0, 1000.0)}).reasons == ["a = 1 sits on its bound [0, 1000]"]
    assert _report(bounds={"a": (0.0, 999.0)}).identified
    assert _report(bounds={"b": (2.0 - 5.0, 2.005)}).reasons == ["b = 2 sits on its bound [-3, 2.005]"]
    assert _report(bounds={"b": (1.98, 12.0)}).identified
    assert _report(bounds={"b": (1.995, 12.0)}).reasons == ["b = 2 sits on its bound [1.995, 12]"]
    assert _report(bounds={"c": (0.0, 1.0)}).identified  # no such estimate
    assert _report(estimates={"a": float("nan")}, bounds={"a": (0.0, 1.0)}).identified
    both = _report(problems=["own"], fit_percent_validation=10.0, status=fit.OVER_BUDGET)
    assert both.reasons[0] == "own" and len(both.reasons) == 3


def test_to_dict_flat_and_json_ready():
    r = _report(estimates={"a": 1.0, "b": float("nan")}, std={"a": 0.1}, fit_percent=90.0, fit_percent_validation=float("inf"),
                residuals={"std": 0.5, "lag1": float("nan")}, iterations=3, solve_time=0.25, warnings=["w"],
                extra={"samples": 9}, bounds={"a": (0, 2)})
    d = r.to_dict()
    assert list(d)[:5] == ["method", "a", "a_std", "b", "b_std"]
    assert d["a"] == 1.0 and d["a_std"] == 0.1 and d["b"] is None and d["b_std"] is None
    assert d["fit_percent"] == 90.0 and d["fit_percent_validation"] is None
    assert d["residuals"] == {"std": 0.5, "lag1": None}
    assert d["iterations"] == 3 and d["solve_time_s"] == 0.25 and d["warnings"] == ["w"]
    assert d["identified"] is True and d["reasons"] == [] and d["bounds"] == {"a": [0.0, 2.0]}
    assert d["samples"] == 9 and "solver_status" not in d
    assert _report(status="Solve_Succeeded").to_dict()["solver_status"] == "Solve_Succeeded"
    assert _report(fit_percent=None).to_dict()["fit_percent"] is None


def test_summary_lines():
    r = _report(iterations=4, solve_time=1.5, fit_percent=97.25, fit_percent_validation=40.0, warnings=["careful"],
                bounds={"a": (0.0, 5.0)})
    lines = r.summary().splitlines()
    assert lines[0] == "m fit (4 iterations, 1.50 s)"
    assert lines[1] == "             a = 1  +- 0.1   bounds [0, 5]"
    assert lines[2] == "             b = 2  +- 0.2"
    assert lines[3:6] == ["  fit 97.2 %", "  validation fit 40.0 %", "  warning: careful"]
    assert lines[6] == "  NOT IDENTIFIED (m): held-out validation fit 40.0 % is below 50 %"
    assert len(_report().summary().splitlines()) == 3
    assert "nan" in _report(std={}).summary().splitlines()[1]


def test_identifiability_threshold():
    # Relative standard error above 0.5: not identified; at 0.5 exactly: identified.
    assert fit.identifiability_warnings(["a"], [2.0], [1.0]) == []
    assert fit.identifiability_warnings(["a"], [2.0], [1.01]) == [
        "a is not identified by this log: standard error 1.01 (50 % of 2)"]
    assert fit.identifiability_warnings(["a"], [-2.0], [1.2]) == [
        "a is not identified by this log: standard error 1.2 (60 % of -2)"]
    # An estimate under 1 in magnitude (a valve constant, m/V): the percentage is of it too.
    assert fit.identifiability_warnings(["Cv"], [1e-3], [2e-3]) == [
        "Cv is not identified by this log: standard error 0.002 (200 % of 0.001)"]
    assert fit.identifiability_warnings(["a", "b"], [1.0, 1.0], [float("inf"), 0.1]) == [
        "a is not identified by this log: standard error inf (infinite of 1)"]
    assert fit.identifiability_warnings(["a"], [2.0], [1.5], threshold=0.8) == []
    assert len(fit.identifiability_warnings(["a"], [0.0], [1e-13])) == 0
    assert len(fit.identifiability_warnings(["a"], [0.0], [2e-12])) == 1
    assert fit.POORLY_IDENTIFIED == 0.5


def test_solver_problems():
    for status in fit.CONVERGED + fit.LIMIT_STATUSES + (fit.OVER_BUDGET,):
        assert fit.solver_problems(status, 3) == []
    assert fit.solver_problems("Infeasible_Problem_Detected", 12) == [
        "the solver failed (Infeasible_Problem_Detected) after 12 iterations"]


def test_covariance_by_hand():
    J = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    # s^2 = 3 / (3 - 2) = 3; (J^T J)^-1 = diag(1, 1/4).
    np.testing.assert_allclose(fit._covariance(J, np.ones(3), 3), np.diag([3.0, 0.75]), rtol=1e-12)
    # m given apart from len(r): s^2 = 3 / (5 - 2).
    np.testing.assert_allclose(fit._covariance(J, np.ones(3), 5), np.diag([1.0, 0.25]), rtol=1e-12)
    # m <= n: divided by 1.
    np.testing.assert_allclose(fit._covariance(J, np.ones(3), 2), np.diag([3.0, 0.75]), rtol=1e-12)
    # A parameter the residual does not depend on: its variance is infinite, the other's kept.
    cov = fit._covariance(np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([1.0, 1.0]), 4)
    assert np.isinf(cov[1, 1]) and np.isinf(cov[0, 1]) and cov[0, 0] == pytest.approx(2.0 / 2 / 5)
    # Every off-diagonal entry of the null parameter is infinite too.
    cov = fit._covariance(np.array([[1.0, 0.0], [2.0, 0.0]]), np.array([1.0, 1.0]), 4)
    assert np.all(np.isinf(cov[1, :])) and np.all(np.isinf(cov[:, 1]))
    # Collinear columns, not zero: the pseudo-inverse of [[5, 5], [5, 5]] (eigenvalue 10 along
    # (1, 1) / sqrt 2) is 0.05 everywhere, times s^2 = 2 / (4 - 2); no infinite entry.
    cov = fit._covariance(np.array([[1.0, 1.0], [2.0, 2.0]]), np.array([1.0, 1.0]), 4)
    np.testing.assert_allclose(cov, np.full((2, 2), 0.05), rtol=1e-12)
    # Columns 2^-23 apart (J^T J exact in floats, regular, condition 1.6e15): the variances
    # are its inverse's, by hand s^2 ((1 + e)^2 + 1) / e^2 and s^2 2 / e^2 with s^2 = 2 / (3 - 2)
    # (inv's rounding measured 6e-8), not the pseudo-inverse's, which drops the eigenvalue
    # under 1e-15 of the largest (0.25 and 0.25); the same scaled by 2^30, variances under 1.
    e = 2.0**-23
    J = np.array([[1.0, 1.0], [1.0, 1.0 + e]])
    by_hand = 2.0 * np.array([(1 + e) ** 2 + 1, 2.0]) / e**2
    np.testing.assert_allclose(np.diag(fit._covariance(J, np.ones(2), 3)), by_hand, rtol=1e-6)
    np.testing.assert_allclose(np.diag(fit._covariance(2.0**30 * J, np.ones(2), 3)), by_hand / 2.0**60, rtol=1e-6)


def test_covariance_of_a_j_t_j_rounded_indefinite():
    # Columns 2^-27 apart: J^T J is positive definite exactly (det 6 e^2) but its 5 e^2 is lost
    # in floats, so inv accepts the rounded H and returns variances of -2e15. A variance is never
    # negative: the pseudo-inverse is used, that of 3 [[1, 1], [1, 1]] being 1/12 everywhere,
    # times s^2 = 3 / (3 - 2): 0.25.
    e = 2.0**-27
    J = np.array([[1.0, 1.0 + e], [1.0, 1.0 + 2.0 * e], [1.0, 1.0]])
    if not np.any(np.diag(np.linalg.inv(J.T @ J)) < 0):
        pytest.skip("this BLAS rounds J^T J so that inv's variances are not negative")
    np.testing.assert_allclose(fit._covariance(J, np.ones(3), 3), np.full((2, 2), 0.25), rtol=1e-6)


def test_to_scipy_keeps_the_pattern():
    dm = ca.DM([[0, 2.0, 0], [3.0, 0, 4.0]])
    m = fit._to_scipy(ca.sparsify(dm))
    assert m.shape == (2, 3) and m.nnz == 3
    np.testing.assert_array_equal(m.toarray(), [[0, 2.0, 0], [3.0, 0, 4.0]])


def test_least_squares_is_ordinary_least_squares():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 40)
    y = 0.3 + 1.7 * t + rng.normal(0, 0.05, t.size)
    A = np.column_stack([np.ones_like(t), t])
    theta = ca.MX.sym("theta", 2)
    res = ca.Function("r", [theta], [ca.mtimes(ca.DM(A), theta) - ca.DM(y)])
    sol = fit.least_squares(res, np.zeros(2), [-10, -10], [10, 10])
    ols = np.linalg.lstsq(A, y, rcond=None)[0]
    np.testing.assert_allclose(sol.theta, ols, atol=1e-8)
    r = y - A @ ols
    # Textbook: s^2 (A^T A)^-1 with s^2 = SSR / (m - 2).
    np.testing.assert_allclose(sol.std, np.sqrt(np.diag(np.dot(r, r) / 38 * np.linalg.inv(A.T @ A))), rtol=1e-6)
    np.testing.assert_allclose(sol.residual, A @ sol.theta - y, atol=1e-12)
    assert sol.status == "Solve_Succeeded" and sol.iterations >= 1 and sol.solve_time > 0 and sol.z.shape == (0, 0)
    # An active bound holds the slope at 1.5 and the intercept takes up the rest (the
    # constrained least squares: mean(y - 1.5 t)).
    bounded = fit.least_squares(res, np.zeros(2), [-10, -10], [10, 1.5])
    assert bounded.theta[1] == pytest.approx(1.5, abs=1e-7)
    assert bounded.theta[0] == pytest.approx(np.mean(y - 1.5 * t), abs=1e-6)
    assert fit.least_squares(res, np.zeros(2), [-10, -10], [10, 10], max_iter=1).status == "Maximum_Iterations_Exceeded"


A_TRUE, B_TRUE, Z0_TRUE = 0.9, 0.5, 0.2


def _first_order(n=60, seed=0, sigma=0.01):
    rng = np.random.default_rng(seed)
    u = np.sin(0.3 * np.arange(n)) + (np.arange(n) % 7 == 0)
    z = [Z0_TRUE]
    for k in range(n):
        z.append(A_TRUE * z[-1] + B_TRUE * u[k])
    return u, np.array(z), np.array(z) + rng.normal(0, sigma, n + 1)


def _step():
    zo, zn, uu, th = ca.SX.sym("zo"), ca.SX.sym("zn"), ca.SX.sym("u"), ca.SX.sym("th", 2)
    return ca.Function("step", [zo, zn, uu, th], [zn - th[0] * zo - th[1] * uu])


def _shoot(u, y, **kw):
    options = dict(outputs=[0], sigma=np.array([0.01]), theta0=np.array([0.5, 1.0]),
                   theta_bounds=(np.array([0.0, 0.0]), np.array([2.0, 2.0])), z_guess=y[None, :],
                   z_bounds=(np.array([-10.0]), np.array([10.0])))
    options.update(kw)
    return fit.shooting_fit(_step(), u[None, :], y[None, :], **options)


def _single_shooting_cov(u, y, theta, z0, sigma):
    """Gauss-Newton covariance of (a, b, z0) from forward sensitivities of z_{k+1} = a z_k + b u_k."""
    a, b = theta
    z, dz = [z0], [np.array([0.0, 0.0, 1.0])]
    for k in range(len(u)):
        dz.append(np.array([z[-1], u[k], 0.0]) + a * dz[-1])
        z.append(a * z[-1] + b * u[k])
    J = np.array(dz) / sigma
    r = (np.array(z) - y) / sigma
    s2 = np.dot(r, r) / (len(r) - 3)
    return s2 * np.linalg.inv(J.T @ J), r


def test_shooting_fit_errors_are_the_single_shooting_ones():
    u, _, y = _first_order()
    sol = _shoot(u, y)
    assert sol.status in fit.CONVERGED
    assert abs(sol.theta[0] - A_TRUE) < 4 * sol.std[0] and abs(sol.theta[1] - B_TRUE) < 4 * sol.std[1]
    assert abs(sol.z[0, 0] - Z0_TRUE) < 4 * sol.std[2]
    # The states follow the model: the trajectory is the simulation from the fitted z0.
    sim = fit.simulate_steps(_step(), sol.z[:, 0], u[None, :], sol.theta)
    np.testing.assert_allclose(sim, sol.z, atol=1e-6)
    cov, r = _single_shooting_cov(u, y, sol.theta, sol.z[0, 0], 0.01)
    np.testing.assert_allclose(sol.cov, cov, rtol=1e-4)
    np.testing.assert_allclose(sol.residual, r, atol=1e-6)


def test_shooting_fit_missing_samples_fixed_parameters_and_no_covariance():
    u, _, y = _first_order()
    gappy = y.copy()
    gappy[10:20] = np.nan
    sol = _shoot(u, gappy, z_guess=np.nan_to_num(gappy, nan=0.0)[None, :])
    assert len(sol.residual) == len(y) - 10
    assert abs(sol.theta[0] - A_TRUE) < 4 * sol.std[0]
    # Holding b at its true value: a and z0 estimated; b's covariance rows are NaN.
    held = _shoot(u, y, theta0=np.array([0.5, B_TRUE]), fixed=np.array([False, True]))
    assert held.theta[1] == B_TRUE and abs(held.theta[0] - A_TRUE) < 4 * held.std[0]
    assert np.all(np.isnan(held.cov[1])) and np.all(np.isnan(held.cov[:, 1])) and np.isfinite(held.cov[0, 0])
    # Knowing b makes a better determined.
    assert held.std[0] < _shoot(u, y).std[0]
    quick = _shoot(u, y, covariance=False)
    assert np.all(np.isnan(quick.cov)) and quick.cov.shape == (3, 3) and quick.residual.size == 0
    assert quick.status in fit.CONVERGED
    np.testing.assert_allclose(quick.theta, _shoot(u, y).theta, atol=1e-6)


def test_shooting_fit_weights_by_sigma():
    # Weights 1/sigma: a tenfold sigma gives the same estimates and errors (s^2 absorbs it) but
    # residuals ten times smaller.
    u, _, y = _first_order()
    one, ten = _shoot(u, y), _shoot(u, y, sigma=np.array([0.1]))
    np.testing.assert_allclose(ten.theta, one.theta, atol=1e-6)
    np.testing.assert_allclose(ten.std, one.std, rtol=1e-4)
    np.testing.assert_allclose(ten.residual, one.residual / 10, atol=1e-6)


def test_shooting_fit_budget_and_limits():
    u, _, y = _first_order()
    assert _shoot(u, y, max_iter=1).status == "Maximum_Iterations_Exceeded"
    assert _shoot(u, y, budget=0.0).status == fit.OVER_BUDGET
    # Bounds on the states are kept.
    bounded = _shoot(u, y, z_bounds=(np.array([-10.0]), np.array([0.5])), covariance=False)
    assert bounded.z.max() <= 0.5 + 1e-9


def test_simulate_steps_solves_an_implicit_step():
    # z_new^3 + z_new = z_old + u: Newton from z_old, checked by the residual.
    zo, zn, uu, th = ca.SX.sym("zo"), ca.SX.sym("zn"), ca.SX.sym("u"), ca.SX.sym("th")
    step = ca.Function("s", [zo, zn, uu, th], [zn**3 + th * zn - zo - uu])
    u = np.array([[0.5, 1.0, -0.3, 2.0]])
    z = fit.simulate_steps(step, np.array([0.1]), u, np.array([1.0]))
    assert z.shape == (1, 5) and z[0, 0] == 0.1
    np.testing.assert_allclose(z[0, 1:] ** 3 + z[0, 1:], z[0, :-1] + u[0], atol=1e-10)


def test_residual_stats_three_samples():
    # r = (1, -1, 1): deviations (2, -4, 2) / 3, lag-1 autocorrelation (-8 - 8) / (4 + 16 + 4) = -2/3.
    assert fit.residual_stats(np.array([1.0, -1.0, 1.0]))["lag1"] == pytest.approx(-2.0 / 3.0, rel=1e-12)


def test_report_forms_keep_finite_figures():
    r = _report(fit_percent_validation=80.0, problems=["first", "second"])
    assert r.to_dict()["fit_percent_validation"] == 80.0
    assert r.summary().splitlines()[-1] == "  NOT IDENTIFIED (m): first; second"


def _single_shooting_optimum(u, y, mask):
    """(a, b, z0) minimising the measured output error, by scipy's least squares (another solver)."""
    from scipy.optimize import least_squares as scipy_least_squares

    def residual(p):
        a, b, z0 = p
        z = [z0]
        for uk in u:
            z.append(a * z[-1] + b * uk)
        return (np.array(z) - np.nan_to_num(y))[mask] / 0.01

    return scipy_least_squares(residual, [0.5, 1.0, 0.0], xtol=1e-14, ftol=1e-14, gtol=1e-14).x


def test_shooting_fit_reaches_the_optimum_another_solver_finds():
    u, _, y = _first_order()
    sol = _shoot(u, y)
    np.testing.assert_allclose([*sol.theta, sol.z[0, 0]], _single_shooting_optimum(u, y, np.isfinite(y)), atol=1e-6)
    gappy = y.copy()
    gappy[10:20] = np.nan
    sol = _shoot(u, gappy, z_guess=np.nan_to_num(gappy, nan=0.0)[None, :])
    np.testing.assert_allclose([*sol.theta, sol.z[0, 0]], _single_shooting_optimum(u, gappy, np.isfinite(gappy)), atol=1e-6)


def test_simulation_goes_on_where_newton_fails():
    # z_new^2 + 1 = 0 has no real root: Newton does not converge, and the run still returns
    # (the validation fit of a model that cannot be stepped then shows it) instead of raising.
    zo, zn, uu, th = ca.SX.sym("zo"), ca.SX.sym("zn"), ca.SX.sym("u"), ca.SX.sym("th")
    step = ca.Function("s", [zo, zn, uu, th], [zn**2 + 1.0 + 0 * (zo + uu + th)])
    z = fit.simulate_steps(step, np.array([0.5]), np.zeros((1, 3)), np.array([0.0]))
    assert z.shape == (1, 4)


def test_to_scipy_keeps_empty_trailing_rows_and_columns():
    m = fit._to_scipy(ca.sparsify(ca.DM([[0, 2.0, 0], [0, 0, 0]])))
    assert m.shape == (2, 3) and m.nnz == 1


def test_least_squares_starts_where_asked_and_keeps_lower_bounds():
    # r = theta^2 - 1 has minima at -1 and +1 (and a stationary point at 0): from -0.9 it finds -1.
    theta = ca.MX.sym("theta", 1)
    res = ca.Function("r", [theta], [theta**2 - 1.0])
    assert fit.least_squares(res, np.array([-0.9]), [-10.0], [10.0]).theta[0] == pytest.approx(-1.0, abs=1e-8)
    assert fit.least_squares(res, np.array([0.9]), [-10.0], [10.0]).theta[0] == pytest.approx(1.0, abs=1e-8)
    # A lower bound above the unconstrained optimum holds: from 3, with theta >= 2, theta = 2.
    assert fit.least_squares(res, np.array([3.0]), [2.0], [10.0]).theta[0] == pytest.approx(2.0, abs=1e-7)


def test_null_directions_judged_against_the_largest_curvature():
    # Columns 1 and 3 collinear (inv fails: the pseudo-inverse), column 2 tiny: its curvature
    # 5e-14 is under 1e-14 of the largest (500), so it is a null direction (infinite variance).
    J = np.array([[10.0, 1e-7, 1.0], [20.0, 2e-7, 2.0]])
    assert np.isinf(fit._covariance(J, np.ones(2), 5)[1, 1])
    # All curvatures small (largest 5e-4): 1e-16 is 2e-13 of it, not null.
    J = np.array([[0.01, 1e-8 * np.sqrt(0.2), 0.001], [0.02, 2e-8 * np.sqrt(0.2), 0.002]])
    assert np.isfinite(fit._covariance(J, np.ones(2), 5)[1, 1])


def test_residual_stats_of_small_residuals():
    assert fit.residual_stats(0.01 * np.array([1.0, -1.0, 1.0, -1.0]))["lag1"] == pytest.approx(-0.75, rel=1e-12)


def test_stall_without_constraints_and_within_budget():
    # No model constraints (least_squares): a flat objective stops after the window.
    from msplab.identification.fitting import STALL_WINDOW, _Stall

    stall = _Stall(2, 0, budget=100.0)
    stops = [int(stall.eval([np.zeros(2), 5.0, np.zeros(0), np.zeros(2), np.zeros(0), np.zeros(0)])[0])
             for _ in range(STALL_WINDOW + 1)]
    assert stops[-1] == 1 and stall.stalled and not stall.over_budget


def test_solver_counts_and_times_are_reported():
    u, _, y = _first_order()
    for sol in (_shoot(u, y), _shoot(u, y, covariance=False)):
        assert sol.iterations >= 1 and 0 < sol.solve_time < 60.0
    theta = ca.MX.sym("theta", 1)
    assert 0 < fit.least_squares(ca.Function("r", [theta], [theta - 1.0]), [0.0], [-5.0], [5.0]).solve_time < 60.0
    # The tolerance is passed to IPOPT: a loose one stops in fewer iterations.
    assert _shoot(u, y, tol=1e-1).iterations < _shoot(u, y, tol=1e-12).iterations


def test_shooting_fit_tolerance_by_default():
    # 1e-8 unless given (the signature's, IPOPT's own default): the default run is the run
    # given 1e-8, iteration for iteration (IPOPT is deterministic), and a tolerance of 1
    # stops sooner on this log (6 iterations against 10, measured), so the two can differ.
    u, _, y = _first_order()
    default, given = _shoot(u, y), _shoot(u, y, tol=1e-8)
    assert default.iterations == given.iterations > _shoot(u, y, tol=1.0).iterations
    np.testing.assert_array_equal(default.theta, given.theta)


def test_shooting_fit_residuals_of_two_outputs_one_with_gaps():
    # Both states measured, the second (the first one node late) only at every other node, as
    # the chamber pressures of a nonlinear fit with two substeps: the residuals are (z - y) /
    # sigma of the measured entries, node by node.
    u, _, y = _first_order()
    zo, zn, uu, th = ca.SX.sym("zo", 2), ca.SX.sym("zn", 2), ca.SX.sym("u"), ca.SX.sym("th", 2)
    step = ca.Function("delayed", [zo, zn, uu, th], [ca.vertcat(zn[0] - th[0] * zo[0] - th[1] * uu, zn[1] - zo[0])])
    Y = np.vstack([y, np.r_[y[0], y[:-1]]])
    Y[1, 1::2] = np.nan
    sigma = np.array([0.01, 0.02])
    sol = fit.shooting_fit(step, u[None, :], Y, [0, 1], sigma, np.array([0.5, 1.0]),
                           (np.array([0.0, 0.0]), np.array([2.0, 2.0])), np.nan_to_num(Y, nan=0.0),
                           (np.array([-10.0, -10.0]), np.array([10.0, 10.0])))
    assert sol.status in fit.CONVERGED
    measured = np.isfinite(Y).T
    np.testing.assert_allclose(sol.residual, ((sol.z - Y) / sigma[:, None]).T[measured], rtol=0, atol=1e-9)
