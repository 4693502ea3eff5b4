"""The SLMC's sample (:mod:`msplab.platform.slmc`) as one CasADi Function, for C generation.

``slmc_step(y, r0, state, gains) -> (u_valve, state_next, u, sigma)`` is
:meth:`msplab.platform.slmc.SLMC.step` written once on SX, with the same friction function
(:func:`~msplab.models.friction_function.valve_expr`) and the same discretised
filter-and-differentiate blocks (:func:`~msplab.platform.slmc.derivative_filter`):

inputs
    ``y`` measured position (m), ``r0`` reference now (m), ``state`` (:data:`STATE`),
    ``gains`` (:data:`GAINS`: the control variables a node receives over the bus, so one
    generated library serves the three cylinders of Table 7.1).
outputs
    ``u_valve`` (V, [0, 10]), ``state_next``, ``u`` (control input before the friction
    function, V, 0 while reference monitoring holds), ``sigma`` (switching function, m/s^2).

The controller's state
----------------------
``y_prev`` (m), ``v`` (m/s) and ``a`` (m/s^2) of the last sample, ``r_prev`` (m), the
reference-monitoring count ``same`` and the ``started`` flag (0 after a reset). The Python
controller keeps the last velocity twice (``_v_prev``, the second filter's input, and
``velocity``, the first filter's output); they are the same number, held once here.
``same`` stops counting at ``hold_steps + 1`` (only ``same > hold_steps`` matters), so it
stays exact in single precision on a run of any length. Before the first sample
(``started = 0``) the filters start at rest at the measured position and the reference
counts as changed, as the Python controller does after :meth:`~msplab.platform.slmc.SLMC.reset`.

The other settings (filter cut-offs, sample period, discretisation, saturation, friction
function on/off, reference monitoring and its band, tolerance and count) are compiled in:
:func:`compiled_settings` names them, and a loaded library refuses settings that differ.
"""

from __future__ import annotations

from dataclasses import asdict

import casadi as ca
import numpy as np

from msplab import twin
from msplab.codegen.package import Package, run_program, write_package
from msplab.models.friction_function import valve_expr
from msplab.models.parameters import VALVE_CLOSED, Parameters, resolve
from msplab.platform.loop import run
from msplab.platform.slmc import SLMC, SLMCSettings, derivative_filter

GAINS = ("c1", "c2", "phi", "V", "V_hi", "V_low")
"""Entries of the ``gains`` input: :class:`SLMCSettings` fields that stay tunable at run time."""
STATE = ("y_prev", "v", "a", "r_prev", "same", "started")
"""Entries of the ``state`` input and the ``state_next`` output (module docstring)."""
NAME = "slmc_step"
"""Name of the Function and of its C symbol."""
TOLERANCE = {"double": 1e-9, "float": 1e-3}
"""Largest accepted |u_valve(C) - u_valve(Python)| along a closed-loop run, V, per precision
(issue 9: equal to 1e-9 in double, within 1e-3 V in float)."""


def compiled_settings(settings: SLMCSettings) -> dict:
    """The :class:`SLMCSettings` fields compiled into :func:`slmc_function` (all but :data:`GAINS`)."""
    return {k: v for k, v in asdict(settings).items() if k not in GAINS}


def gains(settings: SLMCSettings) -> np.ndarray:
    """The ``gains`` input for ``settings``, shape (6,), in the order of :data:`GAINS`."""
    return np.array([float(getattr(settings, name)) for name in GAINS])


def initial_state() -> np.ndarray:
    """The ``state`` after a reset, shape (6,) (``started = 0``; the rest is not read)."""
    return np.zeros(len(STATE))


def slmc_function(settings: SLMCSettings, name: str = NAME) -> ca.Function:
    """One SLMC sample as a CasADi Function on SX (module docstring for the signature).

    Parameters
    ----------
    settings : SLMCSettings
        The controller; its :data:`GAINS` fields are only the defaults of :func:`gains`.
    name : str
        Function name (the C symbol of the generated code).

    Returns
    -------
    casadi.Function
        ``(y[m], r0[m], state(6), gains(6)) -> (u_valve[V], state_next(6), u[V], sigma[m/s^2])``.
    """
    s = settings
    b0v, b1v, a1v = derivative_filter(s.w1, s.dt, s.discretisation)
    b0a, b1a, a1a = derivative_filter(s.w2, s.dt, s.discretisation)
    y, r0 = ca.SX.sym("y"), ca.SX.sym("r0")
    state, gain = ca.SX.sym("state", len(STATE)), ca.SX.sym("gains", len(GAINS))
    y_prev, v_prev, a_prev, r_prev, same, started = ca.vertsplit(state)
    c1, c2, phi, V, V_hi, V_low = ca.vertsplit(gain)

    y_prev = ca.if_else(started, y_prev, y)
    v = b0v * y + b1v * y_prev - a1v * v_prev
    a = b0a * v + b1a * v_prev - a1a * a_prev
    unchanged = ca.logic_and(started, ca.fabs(r0 - r_prev) <= s.hold_tolerance)
    same = ca.if_else(unchanged, ca.fmin(same + 1, s.hold_steps + 1), 1)
    error = r0 - y
    sigma = -c1 * error + c2 * v + a
    ratio = sigma / phi
    if s.saturation == "modified":
        ratio = ca.sign(ratio) * (ca.fabs(ratio) + s.modified_gain * ratio * ratio)
    u = -V * ca.fmin(ca.fmax(ratio, -1.0), 1.0)
    u_valve = valve_expr(u, V_hi, V_low) if s.friction_function else VALVE_CLOSED + u
    if s.reference_monitoring:
        held = ca.logic_and(same > s.hold_steps, ca.fabs(error) < s.hold_band)
        u_valve = ca.if_else(held, VALVE_CLOSED, u_valve)
        u = ca.if_else(held, 0.0, u)
    state_next = ca.vertcat(y, v, a, r0, same, 1)
    return ca.Function(
        name, [y, r0, state, gain], [u_valve, state_next, u, sigma],
        ["y", "r0", "state", "gains"], ["u_valve", "state_next", "u", "sigma"],
    )


def write_slmc_package(settings: SLMCSettings, out, precision: str = "double") -> Package:
    """The C package of :func:`slmc_function` (:func:`~msplab.codegen.package.write_package`).

    The example loop reads ``y, r0`` (m) per line and prints ``u_valve, u, sigma``; the state
    is fed back, the gains are ``settings``'s. The manifest's ``meta`` holds the compiled-in
    settings (:func:`compiled_settings`) and the gains.

    Parameters
    ----------
    settings : SLMCSettings
    out : str or Path
        Directory.
    precision : str
        ``"double"`` or ``"float"``.

    Returns
    -------
    Package
    """
    return write_package(
        slmc_function(settings), out, stream=("y", "r0"), feedback={"state": "state_next"},
        initial={"state": initial_state(), "gains": gains(settings)}, print_outputs=("u_valve", "u", "sigma"),
        precision=precision,
        meta={"controller": "slmc", "compiled": compiled_settings(settings), "gains": dict(zip(GAINS, gains(settings)))},
    )


def check_reference(params: Parameters, duration: float) -> np.ndarray:
    """Reference of :func:`check_package`, m, shape (N,): a 0.3 m sine at 1.2 rad/s about
    mid-stroke for the first half (the valve saturates at the turns), then held (reference
    monitoring closes the valve)."""
    t = np.arange(int(round(duration / twin.SAMPLE_TIME))) * twin.SAMPLE_TIME
    mid = 0.5 * params.actuator.stroke
    r = mid + 0.3 * np.sin(1.2 * t)
    r[t >= 0.5 * duration] = r[t < 0.5 * duration][-1]
    return r


def check_package(package: Package, settings: SLMCSettings, params: Parameters | str | None = None,
                  duration: float = 20.0) -> dict:
    """Replay a closed loop of the Python SLMC on the twin through the built example loop.

    The Python :class:`~msplab.platform.slmc.SLMC` with ``settings`` closes the loop on the
    single-actuator twin of ``params`` along :func:`check_reference`; its measured
    positions and references are piped through the package's program, whose valve
    voltages must equal the Python ones within :data:`TOLERANCE`.

    Returns
    -------
    dict
        ``samples``, ``max_abs_du`` (V), ``tolerance`` (V), ``passed`` and the program's
        ``timing`` (ns per call).
    """
    params = resolve(params)
    reference = check_reference(params, duration)
    loop = run(SLMC(settings), twin.single(params), reference)
    outputs, timing = run_program(package, np.column_stack([loop.y[:, 0], reference]))
    du = float(np.max(np.abs(outputs[:, 0] - loop.u_valve[:, 0])))
    tolerance = TOLERANCE[package.precision]
    return {"samples": len(reference), "max_abs_du": du, "tolerance": tolerance, "passed": du <= tolerance,
            "timing": timing}


__all__ = ["GAINS", "NAME", "STATE", "TOLERANCE", "check_package", "check_reference", "compiled_settings", "gains", "initial_state", "slmc_function", "write_slmc_package"]
