"""Generated C of the MPC's QP step and of its EKF step (issue 9), against the Python MPC + EKF.

Source of every number: the Python :class:`msplab.mpc.linear_mpc.LinearMPC` (its QP through
``casadi.qpsol``, its observer through filterpy) along a closed loop on a twin whose
parameters are off from the design model's (mass +30 %, friction x1.5, 6 bar). The QP is
strictly convex, so its solution does not depend on the warm start: the C step must give
the Python valve voltage to 1e-9 V wherever the QP decided it, and the float build (the
rescaled QP, DAQP in single precision) within 1e-3 V (issue 9). The EKF must give the same
estimates to 1e-9 in double; in float the offset within 1e-3 V (it enters the control one
to one) and the position within a hundredth of an encoder step.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from msplab import twin
from msplab.cli import main
from msplab.codegen import CodegenError, build, run_program, write_package
from msplab.codegen.daqp_source import daqp_sources
from msplab.codegen.mpc import float_step_function, record_mpc_loop, write_ekf_package, write_mpc_package
from msplab.models.friction_function import valve_expr
from msplab.mpc.linear_mpc import solver_options
from msplab.mpc.observer import EKF
from msplab.mpc.qp_scaling import scale_problem
from msplab.platform import make_controller



def qp_mpc(**options):
    # what the QP decides alone: no reference monitoring, no deadline fallback
    return make_controller("mpc", "thesis", horizon=20, reference_monitoring=False, deadline=float("inf"), **options)


@pytest.fixture(scope="module")
def loop(far, sine_and_steps):
    mpc = qp_mpc()
    return mpc, record_mpc_loop(mpc, far, sine_and_steps(15.0))


def test_c_mpc_step_equals_the_python_qp(loop, tmp_path):
    mpc, record = loop
    package = write_mpc_package(mpc, tmp_path / "mpc")
    build(package, cflags="-O1")
    out, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    assert record.solved.mean() > 0.95 and timing["failures"] == 0
    assert np.max(np.abs(out[record.solved, 0] - record.u_valve[record.solved])) <= 1e-9
    # the run is not trivial: both valve directions, and the valve at full opening
    u = record.u_valve
    assert np.any(u > 5.0) and np.any(u < 5.0) and np.any((u == 10.0) | (u == 0.0))


@pytest.mark.heavy
def test_c_mpc_step_with_qrqp_equals_the_python_qp(far, sine_and_steps, tmp_path):
    mpc = qp_mpc(solver="qrqp")
    record = record_mpc_loop(mpc, far, sine_and_steps(8.0))
    package = write_mpc_package(mpc, tmp_path / "mpc")
    build(package, cflags="-O1")
    out, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    assert timing["failures"] == 0
    assert np.max(np.abs(out[record.solved, 0] - record.u_valve[record.solved])) <= 1e-9


@pytest.mark.parametrize("precision", ["double", "float"])
def test_c_ekf_step_equals_the_python_filter(loop, tmp_path, precision):
    mpc, record = loop
    ekf = EKF(mpc.observer.model)
    ekf.step(record.y[0], record.u_prev[0])  # the first sample after a reset only sets the position
    package = write_ekf_package(ekf, tmp_path / precision, precision)
    build(package, cflags="-O1")
    out, _ = run_program(package, np.column_stack([record.u_prev[1:], record.y[1:]]))
    expected = np.array([ekf.step(y, u) for y, u in zip(record.y[1:], record.u_prev[1:])])
    error = np.max(np.abs(out - expected), axis=0)
    if precision == "double":
        assert np.all(error <= 1e-9)
    else:
        assert error[0] <= 0.01 * twin.ENCODER_STEP and error[3] <= 1e-3
        assert error.max() > 1e-12  # single precision really ran
    # the filter's estimate is the closed loop's: the MPC got the same z from it
    np.testing.assert_allclose(expected, record.z[1:], rtol=0, atol=1e-12)


def test_rescaled_qp_gives_the_same_controls_in_double(loop):
    # the float build's QP (msplab.mpc.qp_scaling) is the same problem: same controls to 1e-9 V
    mpc, record = loop
    scaled = scale_problem(mpc.problem, "daqp", solver_options(mpc.settings), mpc.stroke)
    u = np.array([scaled.solve(z, r, u_prev) for z, r, u_prev in zip(record.z, record.r, record.u_prev)], dtype=object)
    assert all(ok for _, ok in u[record.solved])
    valve = np.array([valve_expr(U[0], mpc.control.V_hi, mpc.control.V_low) for U, _ in u], float)
    assert np.max(np.abs(valve[record.solved] - record.u_valve[record.solved])) <= 1e-9
    # and it is what float needs: the Hessian's condition number (eigenvalues at mid-stroke)
    # drops from the slack's 2e9 against the controls' ~4e3 to the controls' own spread
    qp, (Dx, R) = mpc.problem.qp, (scaled.x_scale, scaled.row_scale)
    hessian = ca.Function("h", [qp["p"]], [ca.hessian(qp["f"], qp["x"])[0]])
    H = np.array(hessian(np.concatenate([record.z[0], record.r[0, 1:], [0.0]])))
    cond = np.linalg.cond(H), np.linalg.cond(Dx[:, None] * H * Dx[None, :])
    assert cond[0] > 1e6 and cond[1] < 1e3 and R.min() > 0


def test_c_float_mpc_within_a_millivolt_of_the_python_qp(loop, tmp_path):
    mpc, record = loop
    package = write_mpc_package(mpc, tmp_path / "float", "float")
    assert (package.directory / "daqp" / "src" / "daqp.c").is_file() and package.manifest["sources"]["name"] == "daqp"
    build(package, cflags="-O1")
    out, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    du = np.abs(out[record.solved, 0] - record.u_valve[record.solved])
    assert timing["failures"] == 0 and du.max() <= 1e-3
    assert du.max() > 1e-9  # single precision really ran


def test_daqp_sources_in_double_equal_the_python_qp(loop, tmp_path):
    # the float build's DAQP is newer than casadi's: compiled in double it gives casadi's answer to 1e-9 V
    mpc, record = loop
    package = write_package(float_step_function(mpc), tmp_path / "double", stream=("z", "r", "u_prev"),
                            feedback={"U0": "U", "lam_x0": "lam_x", "lam_g0": "lam_g"}, print_outputs=("u_valve",),
                            sources=daqp_sources("double"))
    build(package, cflags="-O1")
    out, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    assert timing["failures"] == 0
    assert np.max(np.abs(out[record.solved, 0] - record.u_valve[record.solved])) <= 1e-9


def test_c_float_mpc_reports_a_solve_past_its_iteration_limit(far, sine_and_steps, tmp_path):
    # daqp's iteration limit is max_iter; a solve that reaches it returns non-zero from the C
    # step (counted by the example loop) as the Python solve reports it failed (its SLMC fallback)
    mpc = qp_mpc(max_iter=2)
    record = record_mpc_loop(mpc, far, sine_and_steps(6.0))
    failed = int((~record.solved).sum())
    assert failed > 0 and mpc.fallbacks["solver"] == failed
    package = write_mpc_package(mpc, tmp_path / "limit", "float")
    build(package, cflags="-O1")
    _, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    assert timing["failures"] == failed


def test_mpc_packages_refuse_what_cannot_work(loop, tmp_path):
    with pytest.raises(CodegenError, match="no float build of the MPC with 'qrqp'"):
        write_mpc_package(qp_mpc(solver="qrqp"), tmp_path / "f", "float")
    with pytest.raises(CodegenError, match="'qpoases' generates no C"):
        write_mpc_package(make_controller("mpc", "thesis", horizon=5, solver="qpoases"), tmp_path / "o")


def test_cli_codegen_ekf_builds_and_checks(tmp_path, capsys):
    assert main(["codegen", "ekf", "--out", str(tmp_path / "ekf"), "--float", "--build", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["function"] == "ekf_step" and result["check"]["passed"]
    assert result["check"]["max_abs_dz"]["d"] <= 1e-3
    assert main(["codegen", "mpc", "--out", str(tmp_path / "mpc"), "--solver", "highs"]) == 2
    assert "generates no C" in capsys.readouterr().err
    assert main(["codegen", "mpc", "--out", str(tmp_path / "q"), "--solver", "qrqp", "--float"]) == 2
    assert "no float build of the MPC with 'qrqp'" in capsys.readouterr().err
    assert main(["codegen", "slmc", "--out", str(tmp_path / "s"), "--horizon", "20"]) == 2
