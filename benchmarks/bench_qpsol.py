"""The MPC's QP through every ``casadi.qpsol`` plugin this CasADi ships (prints a table).

A closed-loop run of the linear MPC (``make_controller("mpc")``, default settings, no
solve deadline so that machine load cannot change the trajectory) on the twin records the
QP of every sample: the EKF estimate ``z``, the preview ``r`` and the previous control
``u_prev``. Each plugin then re-solves the recorded QPs in order through
:meth:`~msplab.mpc.linear_mpc.LinearMPC.solve`, with the MPC's own warm start (the last
solution shifted one sample), and the table gives per plugin: median and 99th percentile
of the solve's wall time, iterations where the plugin reports them, failed solves,
``max |u_0 - u_0(daqp)|`` over the solves that succeeded, and whether
``Function.generate`` gives C that compiles (gcc, against the headers in
``<casadi>/include`` and the plugin's static library in ``<casadi>``) and, loaded back with
``casadi.external``, gives the Python solution on a few recorded QPs.

The plugins of :data:`msplab.mpc.linear_mpc.SOLVERS` run through ``LinearMPC`` with the
MPC's own option set; the others (``hpipm``, ``piqp``, ``ipqp``, ``fatrop``, ``superscs``,
``nlpsol`` with IPOPT) on the same QP, built from the same expressions with quiet
options. ``hpipm`` and ``fatrop`` are OCP solvers that expect the states among the
variables; the MPC's QP is condensed (controls and one slack only), which ``hpipm``
refuses and ``fatrop`` takes as a single stage. The commercial plugins (gurobi, cplex,
mosek, xpress) and the LP-only ones (clp, cbc) are listed as they fail.

Found when written (casadi 3.8.2): ``osqp`` with the MPC's options (its default
tolerances, 1e-3) misses daqp's first control by up to 1.3 V on nearly every QP; with
``eps_abs = eps_rel = 1e-9`` it comes within 2e-5 V at ten times the time.

Run: ``.venv/bin/python benchmarks/bench_qpsol.py [--duration S] [--scenario NAME]``.
Timings are wall times on a shared machine: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from msplab import twin
from msplab.models.parameters import resolve
from msplab.mpc.linear_mpc import SOLVERS, LinearMPC
from msplab.platform.loop import run
from msplab.platform.scenarios import get_scenario

CASADI_DIR = os.path.dirname(ca.__file__)
"""Where the casadi package keeps its plugins, static libraries and ``include/``."""

EXTRA_PLUGINS = {
    "hpipm": {},
    "piqp": {},
    "ipqp": {"print_iter": False, "print_header": False, "print_info": False},
    "osqp": {"osqp": {"verbose": False}},
    "fatrop": {"fatrop": {"print_level": 0}},
    "superscs": {"superscs": {"verbose": 0}},
    "nlpsol": {"nlpsol": "ipopt", "nlpsol_options": {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}},
    "clp": {},
    "cbc": {},
    "gurobi": {},
    "cplex": {},
    "mosek": {},
    "xpress": {},
}
"""Plugins outside :data:`SOLVERS`, with the options that keep them quiet."""

LINK_LIBRARIES = {"daqp": ["-ldaqpstat"], "osqp": ["-losqpstatic"]}
"""Static libraries (in the casadi package) the generated C of a plugin links against."""

BUDGET = 30.0
"""Wall time one plugin may spend on the recorded QPs, s (a slow or failing plugin stops early)."""

CODEGEN_SAMPLES = 20
"""Recorded QPs the compiled C is checked on."""


@dataclass(frozen=True)
class RecordedQP:
    """One sample's QP data: estimate (5,), preview (N + 1,) m, previous control V."""

    z: np.ndarray
    r: np.ndarray
    u_prev: float


class Recorder:
    """A LinearMPC behind the controller protocol that keeps, per step, the QP data of the
    step's solve (if it solved one), the measurement, the control and the step's wall time.

    Attributes
    ----------
    qps : list of RecordedQP
    y, u, step_times : list of float
        Measured position m, control V (after the step), wall time of ``step`` s.
    """

    def __init__(self, mpc: LinearMPC) -> None:
        self.mpc = mpc
        self.preview = mpc.preview
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self.qps: list[RecordedQP] = []
        self.y: list[float] = []
        self.u: list[float] = []
        self.step_times: list[float] = []

    def step(self, t, y, r):
        u_prev, solves = self.mpc.u, self.mpc.solves
        start = time.perf_counter()
        out = self.mpc.step(t, y, r)
        self.step_times.append(time.perf_counter() - start)
        self.y.append(float(y))
        self.u.append(self.mpc.u)
        if self.mpc.solves > solves:
            self.qps.append(RecordedQP(self.mpc.estimate.copy(), np.array(r[: self.preview], float), u_prev))
        return out


def record_run(scenario: str = "sine-1.2", duration: float = 10.0, params=None, **options) -> Recorder:
    """A closed loop of ``duration`` s of ``scenario`` on the twin of ``params`` with the MPC
    (``options`` as :class:`MPCSettings`; no deadline), recorded."""
    params = resolve(params)
    recorder = Recorder(LinearMPC.from_params(params, **{"deadline": math.inf, **options}))
    sc = get_scenario(scenario)
    t = np.arange(int(round(duration / twin.SAMPLE_TIME))) * twin.SAMPLE_TIME
    run(recorder, twin.single(params), sc.reference(t, params))
    return recorder


def captured_qp(params=None, **options) -> dict:
    """The QP dict (``x``, ``p``, ``f``, ``g``) the MPC hands to ``casadi.qpsol``."""
    return LinearMPC.from_params(params, fallback="closed", **options).problem.qp


@contextlib.contextmanager
def c_stdout_silenced():
    """Send file descriptor 1 to /dev/null: some plugins' C code prints banners and iterates."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _iterations(stats: dict) -> int | None:
    """Iterations of the last solve, where the plugin reports them (qpsol's ``iter_count`` is -1 otherwise)."""
    for key in ("iter_count", "qp_iteration_count"):
        if stats.get(key, -1) >= 0:
            return int(stats[key])
    return None


@dataclass
class PluginResult:
    """What one plugin did on the recorded QPs (times in s, controls in V)."""

    plugin: str
    status: str
    times: np.ndarray | None = None
    iterations: list[int] | None = None
    failures: int = 0
    u0: np.ndarray | None = None
    codegen: str = ""

    @property
    def solved(self) -> int:
        """QPs attempted (fewer than recorded when the time budget ran out)."""
        return 0 if self.times is None else self.times.size


def _controller(plugin: str, qp: dict, params, options: dict) -> LinearMPC:
    """A LinearMPC whose QP goes through ``plugin`` (its own options for :data:`SOLVERS`)."""
    if plugin in SOLVERS:
        return LinearMPC.from_params(params, fallback="closed", **{**options, "solver": plugin})
    ctrl = LinearMPC.from_params(params, fallback="closed", **options)
    solver = ca.qpsol("mpc_qp", plugin, qp, {"error_on_fail": False, **EXTRA_PLUGINS[plugin]})
    ctrl.problem = replace(ctrl.problem, solver=solver)
    return ctrl


def solve_all(plugin: str, qps: list[RecordedQP], qp: dict, budget: float = BUDGET, params=None, **options) -> PluginResult:
    """Re-solve ``qps`` in order with ``plugin`` (warm-started as the MPC does), stopping once
    the solves have taken ``budget`` s of wall time (:attr:`PluginResult.solved` says how far)."""
    try:
        ctrl = _controller(plugin, qp, params, options)
    except RuntimeError as err:
        text = str(err)
        missing = re.search(r"Plugin '(\w+)' is not found", text)
        reason = "plugin library not loadable (commercial solver absent)" if missing else text.strip().splitlines()[-1]
        return PluginResult(plugin, f"refused at construction: {reason.strip()[:80]}")
    times, iters, u0, failures = [], [], [], 0
    for q in qps:
        U, ok, seconds = ctrl.solve(q.z, q.r, q.u_prev)
        times.append(seconds)
        n = _iterations(ctrl.problem.solver.stats())
        if n is not None:
            iters.append(n)
        u0.append(U[0] if ok else math.nan)
        failures += not ok
        if sum(times) > budget:
            break
    result = PluginResult(plugin, "ok", np.array(times), iters, failures, np.array(u0))
    result.codegen = codegen_check(plugin, ctrl, qps[:: max(1, len(qps) // CODEGEN_SAMPLES)])
    return result


def codegen_check(plugin: str, ctrl: LinearMPC, qps: list[RecordedQP]) -> str:
    """Generate C of ``ctrl``'s QP solver, compile it with gcc, and compare it with Python on ``qps``."""
    solver, P = ctrl.problem.solver, ctrl.problem
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("mpc_qp.c", {"with_header": True})
        try:
            gen.add(solver)
            gen.generate(tmp + os.sep)
        except RuntimeError:
            return "generate refused"
        lib = os.path.join(tmp, "mpc_qp.so")
        cmd = ["gcc", "-O2", "-fPIC", "-shared", os.path.join(tmp, "mpc_qp.c"), "-o", lib, f"-I{CASADI_DIR}/include",
               f"-L{CASADI_DIR}", *LINK_LIBRARIES.get(plugin, []), "-lm", "-Wl,--no-undefined"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            if "Code generation not supported" in done.stderr:
                return "no C: generated file is an #error"
            missing = re.search(r"fatal error: (\S+): No such file", done.stderr)
            return f"gcc fails: {missing.group(1)} not shipped" if missing else "gcc fails"
        compiled = ca.external("mpc_qp", lib)
        worst = 0.0
        for q in qps:
            args = dict(x0=np.zeros(P.horizon + 1), p=np.concatenate([q.z, q.r[1:], [q.u_prev]]), lbx=P.lbx,
                        ubx=P.ubx, lbg=P.lbg, ubg=P.ubg)
            worst = max(worst, abs(float(solver(**args)["x"][0]) - float(compiled(**args)["x"][0])))
        return f"compiles, |du| {worst:.0e} V"


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:8.3f}"


def table(results: list[PluginResult], reference: np.ndarray) -> str:
    """The printed table (times in ms, controls in V); ``reference`` is daqp's u_0 per QP."""
    head = (f"{'plugin':<10}{'solved':>7}{'median ms':>10}{'p99 ms':>9}{'iter':>6}{'failed':>7}"
            f"{'max|u-u_daqp|':>14}{'>1mV':>6}  generated C")
    lines = [head, "-" * (len(head) + 30)]
    for res in results:
        if res.times is None:
            lines.append(f"{res.plugin:<10}  {res.status}")
            continue
        it = f"{np.median(res.iterations):6.0f}" if res.iterations else f"{'-':>6}"
        ref = reference[: res.solved]
        ok = np.isfinite(res.u0) & np.isfinite(ref)
        du = np.abs(res.u0[ok] - ref[ok])
        diff = f"{np.max(du):14.1e}{int(np.sum(du > 1e-3)):6d}" if ok.any() else f"{'-':>14}{'-':>6}"
        lines.append(
            f"{res.plugin:<10}{res.solved:7d}{_ms(np.median(res.times)):>10}{_ms(np.percentile(res.times, 99)):>9}"
            f"{it}{res.failures:7d}{diff}  {res.codegen}"
        )
    return "\n".join(lines)


def main() -> None:
    """Record, re-solve with every plugin, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sine-1.2", help="scenario whose reference the MPC tracks")
    parser.add_argument("--duration", type=float, default=10.0, help="closed-loop length, s (default 10)")
    parser.add_argument("--budget", type=float, default=BUDGET, help=f"wall time per plugin, s (default {BUDGET:g})")
    parser.add_argument("--horizon", type=int, default=None, help="MPC horizon (default: MPCSettings')")
    args = parser.parse_args()
    options = {} if args.horizon is None else {"horizon": args.horizon}
    load = os.getloadavg()
    qps = record_run(args.scenario, args.duration, **options).qps
    qp = captured_qp(**options)
    horizon = qps[0].r.size - 1
    print(f"MPC QP along {args.duration:g} s of {args.scenario}: {len(qps)} QPs, horizon {horizon}, "
          f"{qp['x'].numel()} variables, {qp['g'].numel()} constraint rows; casadi {ca.__version__}")
    with c_stdout_silenced():
        results = [solve_all(plugin, qps, qp, args.budget, **options) for plugin in (*SOLVERS, *EXTRA_PLUGINS)]
    reference = results[0].u0
    print(table(results, reference))
    print("iter: median iterations where the plugin reports them; >1mV: QPs whose u_0 differs from daqp's by more "
          "than 1e-3 V; generated C: gcc -O2 against <casadi>/include and the plugin's static library, then the "
          f"compiled solver against Python on {CODEGEN_SAMPLES} recorded QPs")
    print(f"load average at start {load[0]:.1f}, at end {os.getloadavg()[0]:.1f} (2 cores); times are wall "
          "times of LinearMPC.solve (CasADi call included)")
    fastest = min((r for r in results if r.times is not None and r.failures == 0), key=lambda r: np.median(r.times))
    print(f"fastest plugin with no failure: {fastest.plugin}; the MPC's default is daqp "
          f"({'the same' if fastest.plugin == 'daqp' else 'NOT the fastest here'})")


if __name__ == "__main__":
    main()
