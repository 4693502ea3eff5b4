"""C packages of the MPC and of its EKF observer (:mod:`msplab.mpc`), from their ``step_function``.

``mpc_step(z, r, u_prev, U0, lam_x0, lam_g0) -> (u_valve, u, U, lam_x, lam_g)``
    :meth:`msplab.mpc.linear_mpc.LinearMPC.step_function`: the QP of one sample and the
    friction function (no observer, no reference monitoring, no fallback). The example
    loop reads ``z`` (4), the preview ``r`` (N + 1, m) and ``u_prev`` (V) per line, prints
    ``u_valve, u`` and feeds the solution and multipliers back as the next warm start.
    The QP solver's own C comes along: ``qrqp`` is self-contained, ``daqp`` links the
    ``libdaqpstat.a`` that ships inside the casadi package; the other plugins generate no
    C. A solve that fails (daqp's iteration limit :attr:`MPCSettings.max_iter
    <msplab.mpc.linear_mpc.MPCSettings.max_iter>`, an infeasible QP) makes the C function
    return non-zero (the example loop counts it in ``failures``): the caller falls back.

    The float build (``precision="float"``, daqp only) solves the rescaled QP of
    :mod:`msplab.mpc.qp_scaling` with DAQP compiled from its sources in single precision
    (:mod:`msplab.codegen.daqp_source`; the package holds them under ``daqp/``): casadi's
    ``libdaqpstat.a`` is double only. qrqp has no float build: its C compares against fixed
    1e-12 and 1e-14 thresholds (``casadi_qrqp.hpp``), below float's resolution, and even on
    the rescaled QP with its tolerances at 1e-4 it failed 16-17 of 1500 closed-loop solves at
    horizon 20 and missed the double controls by up to 3.2 V.
``ekf_step(z, P, u, y) -> (z_next, P_next)``
    :meth:`msplab.mpc.observer.EKF.step_function`: one predict with the control ``u`` (V)
    held over the last sample and one update with the position ``y`` (m). The example loop
    reads ``u, y`` per line, prints ``z_next`` and feeds ``z`` and ``P`` back; it starts
    from the filter's present estimate (the Python filter's first sample after a reset
    only sets the position, so start the loop after it).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from msplab import twin
from msplab.codegen.daqp_source import daqp_sources
from msplab.codegen.package import CodegenError, Package, build, run_program, write_package
from msplab.codegen.slmc import TOLERANCE, check_reference
from msplab.models.parameters import Parameters, resolve
from msplab.mpc.linear_mpc import LinearMPC, solver_options
from msplab.mpc.qp_scaling import scale_problem
from msplab.mpc.observer import EKF, STATE_NAMES

SOLVER_LIBRARIES = {"qrqp": (), "daqp": ("libdaqpstat.a",)}
"""QP plugins whose solver generates C, and the casadi-shipped libraries their code links."""


def float_step_function(mpc: LinearMPC) -> ca.Function:
    """``mpc.step_function`` on the rescaled QP (:mod:`msplab.mpc.qp_scaling`) solved by daqp."""
    scaled = scale_problem(mpc.problem, "daqp", solver_options(mpc.settings), mpc.stroke)
    return mpc.step_function(scaled)


def write_mpc_package(mpc: LinearMPC, out: str | Path, precision: str = "double") -> Package:
    """The C package of ``mpc.step_function()`` (module docstring).

    Raises
    ------
    CodegenError
        For a QP plugin that generates no C (or no float C), or a float build without
        DAQP's sources (:func:`~msplab.codegen.daqp_source.source_directory`).
    """
    solver = mpc.settings.solver
    if solver not in SOLVER_LIBRARIES:
        raise CodegenError(
            f"MPC solver {solver!r} generates no C: allowed for code generation {', '.join(SOLVER_LIBRARIES)}"
        )
    if precision == "float" and solver != "daqp":
        raise CodegenError(
            f"no float build of the MPC with {solver!r}: its C compares against 1e-12 thresholds a float cannot "
            "resolve and fails its solves; the float MPC is built with daqp (in single precision)"
        )
    meta = {"controller": "mpc", "settings": {k: v if v != math.inf else "inf" for k, v in asdict(mpc.settings).items()}}
    if precision == "float":
        step, link = float_step_function(mpc), {"sources": daqp_sources("float")}
        meta["qp"] = "rescaled (msplab.mpc.qp_scaling)"
    else:
        step, link = mpc.step_function(), {"casadi_libraries": SOLVER_LIBRARIES[solver]}
    return write_package(
        step, out, stream=("z", "r", "u_prev"),
        feedback={"U0": "U", "lam_x0": "lam_x", "lam_g0": "lam_g"}, print_outputs=("u_valve", "u"),
        precision=precision, meta=meta, **link,
    )


def write_ekf_package(ekf: EKF, out: str | Path, precision: str = "double") -> Package:
    """The C package of ``ekf.step_function()``, starting from ``ekf``'s estimate and covariance."""
    return write_package(
        ekf.step_function(), out, stream=("u", "y"), feedback={"z": "z_next", "P": "P_next"},
        initial={"z": ekf.z, "P": ekf.P}, print_outputs=("z_next",), precision=precision,
        meta={"controller": "ekf"},
    )


@dataclass
class MPCRecord:
    """A closed loop of the Python MPC + EKF on the twin, sample by sample (N samples, horizon H).

    Attributes
    ----------
    y : ndarray, shape (N,)
        Measured positions, m.
    u_prev : ndarray, shape (N,)
        Control held over the sample before, V (the EKF's predict input).
    z : ndarray, shape (N, 5)
        The EKF's estimate after its update, as the QP got it.
    r : ndarray, shape (N, H + 1)
        Reference previews, m.
    u_valve : ndarray, shape (N,)
        Valve voltages the MPC returned, V.
    solved : ndarray of bool, shape (N,)
        The command is the QP's (not held by reference monitoring, no fallback).
    """

    y: np.ndarray
    u_prev: np.ndarray
    z: np.ndarray
    r: np.ndarray
    u_valve: np.ndarray
    solved: np.ndarray


def record_mpc_loop(mpc: LinearMPC, plant_params: Parameters | str | None, reference: np.ndarray) -> MPCRecord:
    """Run ``mpc`` on the single-actuator twin of ``plant_params`` along ``reference`` (m, (N,)) from rest at r[0]."""
    plant = twin.single(resolve(plant_params))
    ref = np.asarray(reference, float)
    padded = np.concatenate([ref, np.repeat(ref[-1:], mpc.preview)])
    plant.reset(float(ref[0]))
    mpc.reset()
    y = float(plant.measure(plant.state[0:1])[0])
    rows: dict[str, list] = {name: [] for name in ("y", "u_prev", "z", "r", "u_valve", "solved")}
    for k in range(len(ref)):
        preview = padded[k : k + mpc.preview]
        u_prev, fallbacks = mpc.u, sum(mpc.fallbacks.values())
        u_valve = float(mpc.step(k * twin.SAMPLE_TIME, y, preview))
        for name, value in (("y", y), ("u_prev", u_prev), ("z", mpc.estimate.copy()), ("r", preview),
                            ("u_valve", u_valve), ("solved", not mpc.held and sum(mpc.fallbacks.values()) == fallbacks)):
            rows[name].append(value)
        y = float(plant.step(u_valve)[0])
    return MPCRecord(**{name: np.asarray(value) for name, value in rows.items()})


def check_mpc_package(package: Package, mpc: LinearMPC, params: Parameters | str | None = None,
                      duration: float = 20.0) -> dict:
    """Replay a closed loop of the Python MPC on the twin through the built example loop.

    The samples the QP decided (:attr:`MPCRecord.solved`) must give the Python valve
    voltage within :data:`~msplab.codegen.slmc.TOLERANCE`; the example loop gets every
    sample's estimate, preview and previous control, so its warm start follows along.

    Returns
    -------
    dict
        ``samples``, ``compared`` (QP-decided samples), ``max_abs_du`` (V), ``tolerance``,
        ``passed``, ``failures`` (C solves that returned an error) and ``timing`` (ns per call).
    """
    params = resolve(params)
    record = record_mpc_loop(mpc, params, check_reference(params, duration))
    outputs, timing = run_program(package, np.column_stack([record.z, record.r, record.u_prev]))
    du = float(np.max(np.abs(outputs[record.solved, 0] - record.u_valve[record.solved]), initial=0.0))
    tolerance = TOLERANCE[package.precision]
    return {"samples": len(record.y), "compared": int(record.solved.sum()), "max_abs_du": du, "tolerance": tolerance,
            "passed": du <= tolerance and timing["failures"] == 0 and record.solved.any(),
            "failures": timing["failures"], "timing": timing}


def check_ekf_package(package: Package, mpc: LinearMPC, params: Parameters | str | None = None,
                      duration: float = 20.0) -> dict:
    """Replay the EKF of a closed loop of the Python MPC through a C build of the same filter.

    The package's own loop starts from its filter's initial state; the check builds one more
    package (same precision, in a temporary directory) starting from the Python filter's state
    after the loop's first sample, then compares every later estimate: in double every state
    to 1e-9; in float the offset ``d`` within 1e-3 V (it enters the control one to one, as
    :data:`~msplab.codegen.slmc.TOLERANCE` allows a float controller) and the position within a
    hundredth of an encoder step.

    Returns
    -------
    dict
        ``samples``, ``max_abs_dz`` (per state), ``tolerance`` (per state checked), ``passed`` and
        ``timing`` of the package's own build of the loop (ns per call).
    """
    params = resolve(params)
    record = record_mpc_loop(mpc, params, check_reference(params, duration))
    ekf = EKF(mpc.observer.model)
    ekf.step(record.y[0], record.u_prev[0])
    with tempfile.TemporaryDirectory() as tmp:
        replay = write_ekf_package(ekf, Path(tmp) / "ekf", package.precision)
        build(replay)
        outputs, _ = run_program(replay, np.column_stack([record.u_prev[1:], record.y[1:]]))
    expected = np.array([ekf.step(y, u) for y, u in zip(record.y[1:], record.u_prev[1:])])
    dz = np.max(np.abs(outputs - expected), axis=0)
    _, timing = run_program(package, np.column_stack([record.u_prev, record.y]))
    if package.precision == "double":
        tolerance = dict.fromkeys(STATE_NAMES, TOLERANCE["double"])
    else:
        tolerance = {"x": 0.01 * twin.ENCODER_STEP, "d": TOLERANCE["float"]}
    errors = dict(zip(STATE_NAMES, dz.tolist()))
    return {"samples": len(record.y), "max_abs_dz": errors, "tolerance": tolerance,
            "passed": all(errors[name] <= tol for name, tol in tolerance.items()), "timing": timing}


__all__ = ["MPCRecord", "check_ekf_package", "check_mpc_package", "float_step_function", "record_mpc_loop", "SOLVER_LIBRARIES",
           "write_ekf_package", "write_mpc_package"]
