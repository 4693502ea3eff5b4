"""Speed of the MPC + EKF in Python: against do-mpc, the EKF step, a 600 s closed loop.

(a) do-mpc (``pip install -e '.[bench]'``) on the same problem as msplab's
    :class:`~msplab.mpc.linear_mpc.LinearMPC`: the discrete offset-augmented linear model
    ``z+ = Phi z + Gamma u`` of :func:`msplab.mpc.observer.augmented_matrices`, the same
    horizon, weights (position and velocity error against the preview and its central
    difference, ``r_rate`` as do-mpc's ``rterm`` on ``u_k - u_{k-1}``), input bounds and the
    stroke margin as do-mpc soft constraints. A recorded closed loop of the MPC on the twin
    (``benchmarks/bench_qpsol.py``'s :func:`record_run`) gives per sample the estimate, the
    preview and the previous control; do-mpc's ``make_step`` (IPOPT) solves each recorded
    problem in order (warm-started by do-mpc from its last solution) and its first control
    is compared with the MPC's QP solution. The two formulations differ in the stroke
    margin only (do-mpc penalises one slack linearly, on x_0..x_{N-1}; the MPC's slack is
    linear plus quadratic, on x_1..x_N): the comparison is valid on samples where the
    MPC's slack is 0 and counts the others. Times: do-mpc's ``make_step`` against the
    MPC's whole ``step`` (EKF, SLMC fallback, QP, friction function) in the closed loop.
    Issue 9: the Python MPC step at least 20x faster. The generated C step
    (``msplab codegen mpc``: the QP and the friction function, as ``make_step`` solves
    only the MPC) runs the same recorded problems in its example loop, double and float,
    in the same run: at least 100x faster than ``make_step``.
(b) The EKF's step (filterpy predict + update with the CasADi model) on the run's
    measurements: median and 99th percentile; issue 9: under 100 us.
(c) 600 s of ``sine-1.2`` closed loop on the twin with MPC + EKF, and with the SLMC as the
    baseline in the same process: real-time factor; issue 9: at least 20x. The MPC runs
    with its default 5 ms solve deadline, so on a loaded machine late solves fall back to
    the SLMC; their count is printed.

(d) The NMPC (:mod:`msplab.mpc.nonlinear_mpc`) on the same closed loop: its whole ``step``
    (pressure EKF, SLMC fallback, one RTI step) and the RTI solve alone, median and 99th
    percentile, beside the linear MPC's step of (a); the pressure EKF's step; and, on the
    first recorded NMPC problems, ``nlpsol`` with IPOPT and with fatrop on the same NLP
    (``NonlinearMPC.problem.nlp``, cold from the previous control) against one RTI step.
(e) 600 s of ``sine-1.2`` closed loop with NMPC + pressure EKF: real-time factor beside
    (c)'s SLMC and MPC.

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--duration S] [--loop-duration S] [--no-nmpc]``.
The machine is shared: the load average is printed beside the figures, and the targets
are judged on the ratios measured in this one run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_qpsol import Recorder, c_stdout_silenced, record_run  # noqa: E402

from msplab.codegen import build, run_program  # noqa: E402
from msplab.codegen.mpc import write_mpc_package  # noqa: E402
from msplab.models.friction_function import valve_expr  # noqa: E402
from msplab.models.parameters import SAMPLE_TIME  # noqa: E402
from msplab.mpc.linear_mpc import LinearMPC  # noqa: E402
from msplab.mpc.observer import EKF, augmented_matrices, linear_observer_model  # noqa: E402
from msplab.platform.scenarios import run_scenario  # noqa: E402

AGREEMENT = 1.0e-3
"""Largest |u_0(do-mpc) - u_0(msplab)| accepted, V: IPOPT stops at a KKT tolerance of 1e-8 on a
cost scaled up to 1e9, a QP active-set solver at machine precision; 1 mV of control is
0.65 mm/s of piston velocity (K_v = 0.65 m/(V s)), the tolerance issue 9 sets for float C."""


def _verdict(ok: bool) -> str:
    return "target met" if ok else "NOT met"


def _stats(seconds) -> tuple[float, float]:
    """(median, 99th percentile) in us."""
    a = np.asarray(seconds) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def do_mpc_controller(mpc: LinearMPC):
    """do-mpc's MPC of the problem ``mpc`` solves (module docstring), and its tvp setter.

    Returns
    -------
    (controller, set_preview) : do_mpc.controller.MPC, callable
        ``set_preview(z, r)`` loads the preview ``r`` (N + 1,) m with the velocity
        reference the MPC derives from it and from the estimate ``z`` (5,).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc

    s, N, dt = mpc.settings, mpc.settings.horizon, SAMPLE_TIME
    Phi, Gamma = augmented_matrices(mpc.model, dt)
    model = do_mpc.model.Model("discrete")
    z = model.set_variable("_x", "z", shape=(4, 1))
    u = model.set_variable("_u", "u")
    r = model.set_variable("_tvp", "r")
    rdot = model.set_variable("_tvp", "rdot")
    model.set_rhs("z", ca.mtimes(ca.DM(Phi), z) + ca.DM(Gamma) * u)
    model.setup()

    ctrl = do_mpc.controller.MPC(model)
    ctrl.settings.n_horizon = N
    ctrl.settings.t_step = dt
    ctrl.settings.store_full_solution = False
    ctrl.settings.nl_cons_single_slack = True
    ctrl.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
    stage = s.q_position * (z[0] - r) ** 2 + s.q_velocity * (z[1] - rdot) ** 2 + s.r_input * u**2
    terminal = s.q_position * (z[0] - r) ** 2 + s.q_velocity * (z[1] - rdot) ** 2
    ctrl.set_objective(lterm=stage, mterm=terminal)
    ctrl.set_rterm(u=s.r_rate)
    ctrl.bounds["lower", "_u", "u"] = -(5.0 - mpc.control.V_low)
    ctrl.bounds["upper", "_u", "u"] = 5.0 - mpc.control.V_hi
    ctrl.set_nl_cons("stroke_high", z[0], ub=mpc.stroke - s.stroke_margin, soft_constraint=True,
                     penalty_term_cons=s.slack_linear)
    ctrl.set_nl_cons("stroke_low", -z[0], ub=-s.stroke_margin, soft_constraint=True, penalty_term_cons=s.slack_linear)
    template = ctrl.get_tvp_template()

    def set_preview(z0: np.ndarray, ref: np.ndarray) -> None:
        points = np.concatenate([[z0[0]], ref[1:]])  # the MPC differences r_2 against the estimate
        for k in range(1, N + 1):
            ahead, behind, span = (points[k + 1], points[k - 1], 2 * dt) if k < N else (points[k], points[k - 1], dt)
            template["_tvp", k, "r"] = ref[k]
            template["_tvp", k, "rdot"] = (ahead - behind) / span
        template["_tvp", 0, "r"] = ref[0]

    ctrl.set_tvp_fun(lambda t: template)
    ctrl.setup()
    return ctrl, set_preview


def compare_do_mpc(rec: Recorder) -> dict:
    """do-mpc's make_step on every QP of ``rec``: times (s) and |u_0 - u_0(msplab)| (V)."""
    mpc = LinearMPC(rec.mpc.model, rec.mpc.settings, rec.mpc.control, rec.mpc.stroke)
    ctrl, set_preview = do_mpc_controller(mpc)
    first = rec.qps[0]
    gains = np.array([q.z[4] for q in rec.qps])
    if not np.all(gains == 1.0):
        raise ValueError(f"compare_do_mpc: the recorded QPs have velocity gains {gains.min():g}..{gains.max():g}; "
                         "do-mpc's problem is the g = 1 one (record with sigma_g=0)")
    ctrl.x0 = first.z[:4]
    ctrl.u0 = first.u_prev
    ctrl.set_initial_guess()
    times, diffs, binding = [], [], 0
    with c_stdout_silenced():
        for q in rec.qps:
            U, ok, _ = mpc.solve(q.z, q.r, q.u_prev)
            set_preview(q.z, q.r)
            ctrl.u0 = np.array([[q.u_prev]])
            start = time.perf_counter()
            u0 = float(ctrl.make_step(q.z[:4].reshape(-1, 1))[0, 0])
            times.append(time.perf_counter() - start)
            if not ok or U[-1] > 1e-12:
                binding += 1
                continue
            diffs.append(abs(u0 - U[0]))
    return {"times": np.array(times), "diffs": np.array(diffs), "binding": binding}


def generated_c(rec: Recorder, directory: Path) -> dict[str, dict]:
    """The generated ``mpc_step`` of ``rec``'s MPC, double and float, on every recorded QP.

    Returns
    -------
    dict
        Per precision: ``timing`` (the example loop's, ns per call) and ``max_abs_du``, the
        largest |u_valve(C) - u_valve(Python)| over the QPs the Python solver solved, V.
    """
    mpc = rec.mpc
    rows = np.array([np.concatenate([q.z, q.r, [q.u_prev]]) for q in rec.qps])
    solved = [mpc.solve(q.z, q.r, q.u_prev) for q in rec.qps]
    python = np.array([float(valve_expr(U[0], mpc.control.V_hi, mpc.control.V_low)) for U, _, _ in solved])
    ok = np.array([success for _, success, _ in solved])
    figures = {}
    for precision in ("double", "float"):
        package = write_mpc_package(mpc, directory / precision, precision)
        build(package)
        out, timing = run_program(package, rows)
        figures[precision] = {"timing": timing, "max_abs_du": float(np.max(np.abs(out[ok, 0] - python[ok])))}
    return figures


def ekf_times(rec: Recorder) -> tuple[np.ndarray, np.ndarray]:
    """Wall times (s) of the EKF's ``step`` and of its CasADi ``step_function`` on the run's data."""
    ekf = EKF(linear_observer_model(rec.mpc.model, rec.mpc.settings.tuning))
    step_fn = ekf.step_function()
    y, u = np.array(rec.y), np.concatenate([[0.0], rec.u[:-1]])
    filterpy_t, casadi_t = [], []
    ekf.step(y[0], 0.0)
    z, P = ekf.z, ekf.P
    for k in range(1, y.size):
        start = time.perf_counter()
        ekf.step(y[k], u[k])
        filterpy_t.append(time.perf_counter() - start)
        start = time.perf_counter()
        z, P = step_fn(z, P, u[k], y[k])
        casadi_t.append(time.perf_counter() - start)
    return np.array(filterpy_t), np.array(casadi_t)


def loop_speed(controller: str, duration: float) -> tuple[float, dict]:
    """(real-time factor, fallbacks) of ``duration`` s of sine-1.2 with ``controller`` on the twin."""
    start = time.perf_counter()
    result = run_scenario("sine-1.2", controller, duration=duration)
    return duration / (time.perf_counter() - start), result.summary["fallbacks"]


def nmpc_figures(duration: float, loop_duration: float, mpc_step: tuple[float, float], slmc_rtf: float, mpc_rtf: float,
                 n_nlp: int = 5) -> None:
    """Print (d) and (e) of the module docstring."""
    from msplab import twin
    from msplab.platform.controller import make_controller

    ctrl = make_controller("nmpc", "thesis")
    plant = twin.single("thesis")
    ref = 0.6 + 0.3 * np.sin(1.2 * np.arange(int(round(duration / SAMPLE_TIME)) + ctrl.preview) * SAMPLE_TIME)
    problems, solve = [], ctrl.solve

    def recording_solve(z, r, u_prev):
        problems.append(ctrl.parameters(z, r, u_prev))
        return solve(z, r, u_prev)

    ctrl.solve = recording_solve
    plant.reset(0.6)
    y = float(plant.measure(np.array([0.6]))[0])
    step_t = []
    for k in range(ref.size - ctrl.preview):
        start = time.perf_counter()
        u = ctrl.step(k * SAMPLE_TIME, y, ref[k : k + ctrl.preview])
        step_t.append(time.perf_counter() - start)
        y = float(plant.step([u])[0])
    step, rti = _stats(step_t[1:]), _stats(ctrl.solve_times)
    print(f"(d) NMPC on sine-1.2, {len(step_t)} samples, horizon {ctrl.settings.horizon} (fallbacks {dict(ctrl.fallbacks) or 'none'}):")
    print(f"    NonlinearMPC.step:             median {step[0]:9.1f} us   p99 {step[1]:9.1f} us   "
          f"({step[0] / mpc_step[0]:.1f} x the LinearMPC.step of (a))")
    print(f"    its RTI solve (QP data + daqp): median {rti[0]:8.1f} us   p99 {rti[1]:9.1f} us")
    ekf = make_controller("nmpc", "thesis").observer
    ekf.step(0.6, 0.0)
    ekf_t = []
    for k in range(1, 300):
        start = time.perf_counter()
        ekf.step(0.6 + 0.001 * math.sin(0.05 * k), 0.2 * math.sin(0.03 * k))
        ekf_t.append(time.perf_counter() - start)
    emed, ep99 = _stats(ekf_t)
    print(f"    pressure EKF step (filterpy + compiled RK4 model): median {emed:7.1f} us   p99 {ep99:7.1f} us")
    P = ctrl.problem
    for plugin, opts in (("ipopt", {"ipopt.print_level": 0, "ipopt.sb": "yes"}), ("fatrop", {"fatrop.print_level": 0})):
        try:
            with c_stdout_silenced():
                solver = ca.nlpsol("nmpc_" + plugin, plugin, P.nlp, {"print_time": False, **opts})
                times = []
                for p in problems[1 : 1 + n_nlp]:
                    x0 = np.append(np.full(P.horizon, p[5 + P.horizon]), 0.0)
                    start = time.perf_counter()
                    sol = solver(x0=x0, p=p, lbx=P.lbx, ubx=P.ubx, lbg=P.lbg, ubg=P.ubg)
                    times.append(time.perf_counter() - start)
        except RuntimeError as err:
            print(f"    nlpsol {plugin}: NOT measured ({str(err).splitlines()[-1]})")
            continue
        med = _stats(times)[0]
        print(f"    nlpsol {plugin:<6} on the same NLP, {len(times)} problems: median {med:9.1f} us "
              f"({med / rti[0]:.0f} x one RTI step)")
    start = time.perf_counter()
    result = run_scenario("sine-1.2", "nmpc", duration=loop_duration)
    rtf = loop_duration / (time.perf_counter() - start)
    print(f"(e) {loop_duration:g} s sine-1.2 on the twin: NMPC+pressure EKF {rtf:6.1f}x real time "
          f"(SLMC {slmc_rtf:.1f}x, MPC {mpc_rtf:.1f}x in (c)); fallbacks {result.summary['fallbacks'] or 'none'}")


def main() -> None:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="recorded closed loop for (a), (b), s (default 5)")
    parser.add_argument("--loop-duration", type=float, default=600.0, help="closed loop of (c), s (default 600)")
    parser.add_argument("--no-nmpc", action="store_true", help="skip (d) and (e), the NMPC")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores)")

    # the velocity gain held at 1 (sigma_g = 0): do-mpc is given the QP at g = 1, the same QP
    # (g is one of its parameters) and the same EKF dimensions as the default controller's
    rec = record_run("sine-1.2", args.duration, sigma_g=0.0)
    N = rec.mpc.settings.horizon
    ours = _stats(rec.step_times)
    print(f"(a) sine-1.2, {len(rec.qps)} samples, horizon {N}:")
    try:
        dm = compare_do_mpc(rec)
    except ImportError as err:
        dm = None
        print(f"    do-mpc NOT measured: {err} (pip install -e '.[bench]')")
    if dm is not None:
        theirs = _stats(dm["times"])
        ratio_med, ratio_p99 = theirs[0] / ours[0], theirs[1] / ours[1]
        print(f"    do-mpc make_step (IPOPT):      median {theirs[0]:9.1f} us   p99 {theirs[1]:9.1f} us")
    print(f"    msplab LinearMPC.step (daqp):  median {ours[0]:9.1f} us   p99 {ours[1]:9.1f} us   "
          f"(its QP solve: median {_stats(rec.mpc.solve_times)[0]:.1f} us)")
    if dm is not None:
        print(f"    ratio do-mpc / msplab:         median {ratio_med:9.1f} x    p99 {ratio_p99:9.1f} x   "
              f"(target >= 20x on the median: {_verdict(ratio_med >= 20)})")
        worst = float(np.max(dm["diffs"])) if dm["diffs"].size else math.nan
        print(f"    first control |u(do-mpc) - u(msplab)|: max {worst:.2e} V over {dm['diffs'].size} samples "
              f"(tolerance {AGREEMENT:g} V: {'agree' if worst <= AGREEMENT else 'DISAGREE'}); "
              f"{dm['binding']} samples with the stroke slack active or a failed QP not compared")

    with tempfile.TemporaryDirectory() as tmp:
        generated = generated_c(rec, Path(tmp))
    for precision, figures in generated.items():
        timing = figures["timing"]
        median, p99 = timing["median_ns"] / 1e3, timing["p99_ns"] / 1e3
        line = f"    generated C mpc_step ({precision}): median {median:9.1f} us   p99 {p99:9.1f} us   "
        if dm is not None:
            ratio = theirs[0] / median
            line += f"do-mpc / C on the median {ratio:7.0f} x (target >= 100x: {_verdict(ratio >= 100)}); "
        print(line + f"max |u_valve - Python| {figures['max_abs_du']:.1e} V, {timing['failures']} failed solves")

    fp, cs = ekf_times(rec)
    med, p99 = _stats(fp)
    cmed, cp99 = _stats(cs)
    print(f"(b) EKF step (filterpy + CasADi model): median {med:7.1f} us   p99 {p99:7.1f} us   "
          f"(target < 100 us: {_verdict(med < 100)} on the median, {_verdict(p99 < 100)} at p99)")
    print(f"    EKF step_function (one CasADi call): median {cmed:7.1f} us   p99 {cp99:7.1f} us   (no target)")

    slmc, _ = loop_speed("slmc", args.loop_duration)
    mpc, fallbacks = loop_speed("mpc", args.loop_duration)
    print(f"(c) {args.loop_duration:g} s sine-1.2 on the twin: SLMC {slmc:6.1f}x real time (baseline), "
          f"MPC+EKF {mpc:6.1f}x real time (target >= 20x: {_verdict(mpc >= 20)}); MPC/SLMC speed {mpc / slmc:.2f}; "
          f"MPC fallbacks {fallbacks or 'none'}")
    if not args.no_nmpc:
        nmpc_figures(args.duration, args.loop_duration, ours, slmc, mpc)
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
