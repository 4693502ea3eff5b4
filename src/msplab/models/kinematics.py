"""Platform kinematics: ship heave/pitch/roll <-> the three strokes (thesis 7.1-7.27).

Conventions
-----------
Ship attitude is an Euler 3-2-1 sequence (yaw, then ``pitch``, then ``roll``) in the ship
frame of thesis Table C.1 (x aft, y starboard, z up, right-hand rule). The platform's own
attitude is an Euler 3-1-2 sequence (yaw, then ``platform_roll``, then ``platform_pitch``)
whose angles point the opposite way (thesis fig. 7.3): the platform frame is the ship frame
turned half a revolution about z, so roll and pitch change sign and yaw does not. The
thesis writes theta/phi for *different* angles on the two sides; this module never does.

``heave`` is the platform heave H of (7.10): the centre-point height above h0 (Table B.3),
in m. Strokes ``p1, p2, p3`` are measured from the retracted end, in m (7.9).

Geometry (7.1)-(7.8), with the two constraint planes of fig. 7.4: cylinders 1 and 2 stand
at x = -L2 and x = +L2 of the front-view plane and carry the platform ends at
(b -/+ L1 cos(roll), h -/+ L1 sin(roll)); cylinder 3 stands at x = L4 of the side-view plane
and carries (L3 cos(pitch), h + a), with a = L3 sin(pitch) cos(roll) and the centre-point
sway b = L3 sin(pitch) sin(roll) (platform angles). The leg lengths (7.13) follow from these
points; the residual of the forward problem is built from the *same* expressions, so
(7.14)-(7.16) and (7.18)-(7.20) are never retyped. (The printed (7.20) has ``cos alpha``
for cos(pitch) and ``H^2`` for h^2; :mod:`tests.test_kinematics` checks the expansion.)

Corrections to the thesis text
------------------------------
(7.12) is garbled. With R = (7.11), the 3-1-2 extraction is
``platform_pitch = atan2(-r13, r33)``, ``platform_roll = asin(r23)``,
``platform_yaw = atan2(-r21, r22)``: only its middle line was wrong.
(7.26)-(7.27) are consistent as printed: (7.26) is the platform's attitude seen in the ship
frame and (7.27) the standard 3-2-1 extraction from it. Because the realised attitude is the
commanded one times a pure yaw, roll and pitch round-trip exactly and the only residue is
the 3-2-1 yaw ``atan2(sin(pitch) sin(roll), cos(roll))``, which the platform cannot remove.
The text after (7.10) says h = h0 at zero stroke; with Table B.3 that holds to 2 mm only:
H = 0 needs p1 = p2 = 1.96 mm and p3 = 0.58 mm (``tests/test_kinematics.py`` by hand).
The first guess (7.23) takes an arcsin that leaves [-1, 1] for strokes implying a pitch
beyond 90 degrees; its argument is limited there (such strokes then fail the lock-down).

Speed
-----
Everything is a CasADi SX expression built once per geometry and evaluated on whole time
series with ``Function.map``. The forward problem uses CasADi's ``fast_newton`` rootfinder
from the first guess (7.23) on chunks of samples (one block-diagonal Newton system per
chunk), mapped over the chunks on :data:`THREADS` threads. Interpreted, 60,000 samples take
about 0.1 s; from :data:`JIT_MIN_SAMPLES` samples on the chunk solver is compiled once by
:mod:`msplab.compiled` (if a C compiler is found; the library is cached across processes,
so only the first process on a machine pays the compile) and they take about 0.03-0.05 s
(``benchmarks/bench_kinematics.py``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from msplab.compiled import compile_function, compiling_enabled
from msplab.models.parameters import PlatformGeometry, preset

STROKE_RANGE = (0.0, 1.2)
"""Usable piston stroke, m (FESTO DNC-63-1200, thesis 3.2)."""

STROKE_MARGIN = 0.01
"""Clearance a stroke reference keeps from either end stop, m (the platform controller
demands it; the ship-motion pipeline limits heave to keep it)."""

LOCKDOWN = math.radians(30.0)
"""Roll and pitch lock-down, rad (thesis 3.7: "limited electronically to a maximum of +-30 degrees")."""

ANGLE_TOL = 1e-12
"""Rounding allowed beyond the lock-down, rad."""

STROKE_TOL = 1e-7
"""Rounding allowed beyond a stroke limit, m (reference files keep 1e-9 m and 1e-9 rad)."""

CHUNK = 100
"""Samples per rootfinder call in :func:`forward` (one block-diagonal Newton system each)."""

JIT_CHUNK = 10
"""Samples per rootfinder call when :func:`forward` runs compiled (short compile, fast code)."""

JIT_MIN_SAMPLES = 20_000
"""From this many samples on, :func:`forward` compiles its solver by default (if a C compiler is found)."""

THREADS = min(2, os.cpu_count() or 1)
"""Threads :func:`forward` spreads its chunks over."""

RESIDUAL_TOL = 1e-12
"""Largest accepted |P_i(h, roll, pitch)^2 - (p0 + p_i)^2| after the forward solve, m^2."""


class WorkspaceError(ValueError):
    """A pose or stroke series outside the platform's workspace (strokes or lock-down)."""


@dataclass(frozen=True)
class ForwardResult:
    """Ship-frame motion the platform shows for given strokes; arrays of the strokes' shape.

    Attributes
    ----------
    heave : ndarray
        Platform heave H = h - h0 (7.25), m.
    pitch, roll : ndarray
        Ship 3-2-1 pitch and roll (7.27), rad.
    yaw : ndarray
        Ship 3-2-1 yaw the platform cannot remove (7.27), rad.
    sway : ndarray
        Centre-point sway b (7.8), m, along the front-view plane's x axis.
    """

    heave: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    yaw: np.ndarray
    sway: np.ndarray


def _geometry(geometry: PlatformGeometry | None) -> PlatformGeometry:
    return preset("thesis").geometry if geometry is None else geometry


# --- symbolic building blocks ------------------------------------------------------------


def platform_attitude_sx(pitch, roll):
    """Ship 3-2-1 pitch/roll -> platform 3-1-2 angles, (7.11) and corrected (7.12).

    Parameters
    ----------
    pitch, roll : casadi.SX or float
        Ship pitch and roll, rad.

    Returns
    -------
    platform_roll, platform_pitch, platform_yaw : casadi.SX
        The platform's 3-1-2 angles, rad; ``platform_yaw`` is what the platform would need
        but cannot make.
    """
    # (7.11): R321(0, -pitch, -roll), the ship attitude written in the platform frame.
    r13 = ca.sin(pitch)
    r21 = ca.sin(pitch) * ca.sin(roll)
    r22 = ca.cos(roll)
    r23 = -ca.cos(pitch) * ca.sin(roll)
    r33 = ca.cos(pitch) * ca.cos(roll)
    return ca.asin(r23), ca.atan2(-r13, r33), ca.atan2(-r21, r22)


def ship_attitude_sx(platform_roll, platform_pitch):
    """Platform 3-1-2 roll/pitch (zero yaw) -> ship 3-2-1 angles, (7.26)-(7.27).

    Parameters
    ----------
    platform_roll, platform_pitch : casadi.SX or float
        Platform 3-1-2 angles, rad.

    Returns
    -------
    pitch, roll, yaw : casadi.SX
        Ship 3-2-1 angles the platform shows, rad.
    """
    # (7.26): R312(0, -platform_roll, -platform_pitch), the platform attitude in the ship frame.
    r11 = ca.cos(platform_pitch)
    r12 = ca.sin(platform_roll) * ca.sin(platform_pitch)
    r13 = ca.cos(platform_roll) * ca.sin(platform_pitch)
    r23 = -ca.sin(platform_roll)
    r33 = ca.cos(platform_roll) * ca.cos(platform_pitch)
    return -ca.asin(r13), ca.atan2(r23, r33), ca.atan2(r12, r11)


def _leg_offsets_sx(platform_roll, platform_pitch, geometry: PlatformGeometry):
    """Per leg, the horizontal span dx_i and the height c_i of its top above h: P_i^2 = dx_i^2 + (h + c_i)^2.

    From the constraint planes (7.1)-(7.8); lower joints at (-L2, 0), (+L2, 0) (front view)
    and (L4, 0) (side view).
    """
    g = geometry
    a = g.L3 * ca.sin(platform_pitch) * ca.cos(platform_roll)  # (7.7)
    b = g.L3 * ca.sin(platform_pitch) * ca.sin(platform_roll)  # (7.8)
    dx = ca.vertcat(
        b - g.L1 * ca.cos(platform_roll) + g.L2,  # x1 = b - L1 cos(roll)    (7.1), from -L2
        b + g.L1 * ca.cos(platform_roll) - g.L2,  # x2 = b + L1 cos(roll)    (7.3), from +L2
        g.L3 * ca.cos(platform_pitch) - g.L4,  # x3 = L3 cos(pitch)        (7.5), from L4
    )
    c = ca.vertcat(-g.L1 * ca.sin(platform_roll), g.L1 * ca.sin(platform_roll), a)  # (7.2), (7.4), (7.6)
    return dx, c


def leg_lengths_sx(h, platform_roll, platform_pitch, geometry: PlatformGeometry):
    """Total actuator lengths P1..P3 from the constraint planes, (7.1)-(7.8) and (7.13).

    Parameters
    ----------
    h : casadi.SX or float
        Centre-point height h = h0 + H (7.10), m.
    platform_roll, platform_pitch : casadi.SX or float
        Platform 3-1-2 angles, rad.
    geometry : PlatformGeometry
        Table B.3.

    Returns
    -------
    casadi.SX, shape (3, 1)
        P1, P2, P3 in m.
    """
    return ca.sqrt(leg_lengths_squared_sx(h, platform_roll, platform_pitch, geometry))


def leg_lengths_squared_sx(h, platform_roll, platform_pitch, geometry: PlatformGeometry):
    """P1^2, P2^2, P3^2 (m^2), shape (3, 1): the left-hand sides of (7.14)-(7.16) squared."""
    dx, c = _leg_offsets_sx(platform_roll, platform_pitch, geometry)
    return dx**2 + (h + c) ** 2


@lru_cache(maxsize=8)
def inverse_function(geometry: PlatformGeometry | None = None) -> ca.Function:
    """``inverse(heave, pitch, roll) -> (p1, p2, p3)`` as a CasADi Function, (7.9)-(7.17).

    Parameters
    ----------
    geometry : PlatformGeometry, optional
        Table B.3 (default: the thesis preset).

    Returns
    -------
    casadi.Function
        Inputs ``heave`` (m), ``pitch``, ``roll`` (ship 3-2-1, rad), all scalar; outputs
        ``p1``, ``p2``, ``p3`` (m). Also ``platform_roll``, ``platform_pitch`` and
        ``platform_yaw`` (rad), and ``sway`` b (m).
    """
    g = _geometry(geometry)
    heave, pitch, roll = ca.SX.sym("heave"), ca.SX.sym("pitch"), ca.SX.sym("roll")
    p_roll, p_pitch, p_yaw = platform_attitude_sx(pitch, roll)
    strokes = leg_lengths_sx(g.h0 + heave, p_roll, p_pitch, g) - g.p0  # (7.10), (7.17)
    sway = g.L3 * ca.sin(p_pitch) * ca.sin(p_roll)
    return ca.Function(
        "inverse",
        [heave, pitch, roll],
        [strokes[0], strokes[1], strokes[2], p_roll, p_pitch, p_yaw, sway],
        ["heave", "pitch", "roll"],
        ["p1", "p2", "p3", "platform_roll", "platform_pitch", "platform_yaw", "sway"],
    )


FORWARD_OUTPUTS = ("heave", "pitch", "roll", "yaw", "sway", "residual")
"""Rows of :func:`forward_chunk_function`'s output."""


@lru_cache(maxsize=8)
def forward_chunk_function(geometry: PlatformGeometry | None = None, chunk: int = CHUNK) -> ca.Function:
    """Forward kinematics of ``chunk`` samples in one CasADi call (7.18)-(7.27).

    The residual (7.18)-(7.20) is built once in SX from :func:`leg_lengths_sx` and handed to
    CasADi's ``fast_newton`` rootfinder for a whole chunk at once (a block-diagonal Newton
    system), started from the first guess (7.23).

    Returns
    -------
    casadi.Function
        Input ``strokes`` (3 x chunk, m); output ``y`` (6 x chunk) with rows
        :data:`FORWARD_OUTPUTS`: heave (m), ship pitch, roll, yaw (rad), sway b (m) and the
        largest |residual| of the three equations (m^2).
    """
    g = _geometry(geometry)
    x, lengths = ca.SX.sym("x", 3), ca.SX.sym("P", 3)  # x = (h, platform_roll, platform_pitch)
    residual = ca.Function(
        "residual", [x, lengths], [leg_lengths_squared_sx(x[0], x[1], x[2], g) - lengths**2]
    ).map(chunk)
    xs, ps = ca.SX.sym("x", 3, chunk), ca.SX.sym("P", 3, chunk)
    solver = ca.rootfinder(
        "forward_newton", "fast_newton",
        {"x": ca.vec(xs), "p": ca.vec(ps), "g": ca.vec(residual(xs, ps))},
        {"abstol": 1e-12, "abstolStep": 1e-12, "max_iter": 50, "error_on_fail": False},  # a failed solve shows in `worst`
    )
    # (7.23) first guess; the arcsin argument is limited to [-1, 1] for strokes implying a
    # pitch beyond 90 degrees - those fail the lock-down check afterwards, nothing is hidden.
    s = ca.SX.sym("strokes", 3)
    P = s + g.p0  # (7.9)
    h_first = (P[0] + P[1]) / 2
    sin_roll = ca.fmin(ca.fmax((P[1] - P[0]) / (2 * g.L1), -1), 1)
    sin_pitch = ca.fmin(ca.fmax((P[2] - h_first) / g.L3, -1), 1)
    guess = ca.Function("guess", [s], [ca.vertcat(h_first, ca.asin(sin_roll), ca.asin(sin_pitch))]).map(chunk)
    sol = ca.SX.sym("sol", 3)
    pitch, roll, yaw = ship_attitude_sx(sol[1], sol[2])  # (7.26)-(7.27)
    shown = ca.Function("shown", [sol], [ca.vertcat(
        sol[0] - g.h0, pitch, roll, yaw, g.L3 * ca.sin(sol[2]) * ca.sin(sol[1]))]).map(chunk)  # (7.25), (7.8)
    strokes = ca.MX.sym("strokes", 3, chunk)
    P = strokes + g.p0
    x_sol = ca.reshape(solver(ca.vec(guess(strokes)), ca.vec(P)), 3, chunk)
    res = ca.fabs(residual(x_sol, P))
    worst = ca.fmax(ca.fmax(res[0, :], res[1, :]), res[2, :])
    return ca.Function("forward_chunk", [strokes], [ca.vertcat(shown(x_sol), worst)], ["strokes"], ["y"])


@lru_cache(maxsize=8)
def compiled_forward_chunk_function(geometry: PlatformGeometry | None = None) -> ca.Function:
    """:func:`forward_chunk_function` of :data:`JIT_CHUNK` samples, compiled to C.

    Through :func:`msplab.compiled.compile_function`: compiled once per machine and
    geometry (about half a second), then loaded from the cache by every process; the
    interpreted Function (warned once) where no C compiler is found.
    """
    return compile_function(forward_chunk_function(geometry, JIT_CHUNK))


def _forward_solver(geometry: PlatformGeometry | None, n: int, jit: bool | None) -> tuple[ca.Function, int]:
    """The chunk function :func:`forward` uses for ``n`` samples, and its chunk size."""
    if jit is None:
        jit = n >= JIT_MIN_SAMPLES and compiling_enabled()
    if jit:
        return compiled_forward_chunk_function(geometry), JIT_CHUNK
    return forward_chunk_function(geometry, CHUNK), CHUNK


@lru_cache(maxsize=32)
def _mapped(fun: ca.Function, n: int, threads: int = 1) -> ca.Function:
    """``fun.map(n)``, cached; with ``threads`` > 1 evaluated on that many threads."""
    return fun.map(n, "thread", threads) if threads > 1 else fun.map(n)


def _call(fun: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """Evaluate a dense CasADi Function on numpy arrays through its buffer interface.

    Inputs and outputs are bound as column-major numpy memory, with no DM conversion
    either way (which would cost as much as the solve on long series).
    """
    buf, evaluate = fun.buffer()
    flat = []  # 1-D column-major copies, kept alive until evaluate()
    for i, a in enumerate(args):
        if np.shape(a) != fun.size_in(i):
            raise ValueError(f"{fun.name()} input {i}: shape {np.shape(a)}, expected {fun.size_in(i)}")
        flat.append(np.ascontiguousarray(np.ravel(a, order="F"), dtype=float))
        buf.set_arg(i, memoryview(flat[-1]))
    out = [np.empty(fun.nnz_out(i)) for i in range(fun.n_out())]
    for i, o in enumerate(out):
        buf.set_res(i, memoryview(o))
    evaluate()
    return [o.reshape(fun.size_out(i), order="F") for i, o in enumerate(out)]


@lru_cache(maxsize=8)
def stroke_jacobian_function(geometry: PlatformGeometry | None = None) -> ca.Function:
    """d(heave, pitch, roll)/d(p1, p2, p3) at a pose, by CasADi AD (fig. 7.6).

    The inverse kinematics is differentiated symbolically and the 3x3 Jacobian inverted
    (implicit function theorem): column j says how an error in stroke j moves the
    simulated heave (m/m), pitch and roll (rad/m).

    Returns
    -------
    casadi.Function
        Inputs ``heave`` (m), ``pitch``, ``roll`` (rad); output ``J`` (3x3), rows heave,
        pitch, roll and columns p1, p2, p3.
    """
    inv = inverse_function(geometry)
    q = ca.SX.sym("q", 3)
    strokes = ca.vertcat(*inv(q[0], q[1], q[2])[:3])
    jac = ca.inv(ca.jacobian(strokes, q))
    return ca.Function("stroke_jacobian", [q[0], q[1], q[2]], [jac], ["heave", "pitch", "roll"], ["J"])


# --- numpy API ---------------------------------------------------------------------------


def _rows(*arrays, names) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Broadcast inputs to one shape and flatten; reject non-finite values by sample."""
    arrays = np.broadcast_arrays(*[np.asarray(a, dtype=float) for a in arrays])
    shape = arrays[0].shape
    flat = [a.reshape(-1) for a in arrays]
    for name, a in zip(names, flat):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"{name}[{bad[0]}] = {a[bad[0]]}: must be finite ({bad.size} such samples)")
    return shape, flat


def _raise_outside(
    name: str, values: np.ndarray, low: float, high: float, unit: str, scale: float = 1.0, tol: float = 0.0
) -> None:
    """WorkspaceError naming the first sample of ``values`` outside [low, high] (+- tol) and by how much."""
    excess = np.maximum(low - values, values - high)
    bad = np.flatnonzero(excess > tol)
    if bad.size:
        i = bad[0]
        side = "below" if values[i] < low else "above"
        raise WorkspaceError(
            f"sample {i}: {name} = {values[i] * scale:.6g} {unit} is {side} the allowed "
            f"[{low * scale:.6g}, {high * scale:.6g}] {unit} by {excess[i] * scale:.6g} {unit} "
            f"({bad.size} of {values.size} samples outside)"
        )


def check_attitude(pitch, roll) -> None:
    """Raise :class:`WorkspaceError` if ship pitch or roll (rad) leaves the lock-down.

    :data:`ANGLE_TOL` of rounding is allowed, so a pose commanded at the limit passes the
    check again after a forward solve.
    """
    for name, values in (("pitch", np.ravel(pitch)), ("roll", np.ravel(roll))):
        _raise_outside(name, values, -LOCKDOWN, LOCKDOWN, "deg", scale=180.0 / math.pi, tol=ANGLE_TOL)


def check_strokes(p1, p2, p3) -> None:
    """Raise :class:`WorkspaceError` if any stroke (m) leaves :data:`STROKE_RANGE`."""
    for name, values in (("p1", np.ravel(p1)), ("p2", np.ravel(p2)), ("p3", np.ravel(p3))):
        _raise_outside(name, values, *STROKE_RANGE, "m")


def inverse(heave, pitch, roll, geometry: PlatformGeometry | None = None):
    """Strokes for ship heave, pitch and roll (7.1-7.17), vectorised.

    Parameters
    ----------
    heave : array_like
        Platform heave H (7.10), m above the centre height h0.
    pitch, roll : array_like
        Ship 3-2-1 pitch and roll (yaw ignored), rad; broadcast with ``heave``.
    geometry : PlatformGeometry, optional
        Table B.3 (default: the thesis preset).

    Returns
    -------
    p1, p2, p3 : ndarray
        Strokes in m, each of the broadcast input shape.

    Raises
    ------
    WorkspaceError
        If pitch or roll exceeds the +-30 degree lock-down or a stroke leaves [0, 1.2] m;
        the message names the first offending sample and by how much.
    """
    shape, (heave, pitch, roll) = _rows(heave, pitch, roll, names=("heave", "pitch", "roll"))
    check_attitude(pitch, roll)
    out = _call(_mapped(inverse_function(geometry), heave.size), heave[None], pitch[None], roll[None])
    strokes = [o.reshape(shape) for o in out[:3]]
    check_strokes(*strokes)
    return tuple(strokes)


def forward(p1, p2, p3, geometry: PlatformGeometry | None = None, jit: bool | None = None) -> ForwardResult:
    """Ship-frame heave, pitch, roll, yaw and sway for three stroke series (7.18-7.27).

    Newton's method (CasADi ``fast_newton``) on (7.18)-(7.20) from the first guess (7.23),
    then the 3-1-2 -> 3-2-1 conversion (7.26)-(7.27).

    Parameters
    ----------
    p1, p2, p3 : array_like
        Strokes, m, broadcast to one shape.
    geometry : PlatformGeometry, optional
        Table B.3 (default: the thesis preset).
    jit : bool, optional
        Run the solver compiled to C (True; :mod:`msplab.compiled`, cached across
        processes), interpreted (False), or decide by size (None: compiled from
        :data:`JIT_MIN_SAMPLES` samples on if a C compiler is found). The results agree to
        rounding.

    Returns
    -------
    ForwardResult
        Arrays of the broadcast stroke shape.

    Raises
    ------
    WorkspaceError
        If a stroke leaves [0, 1.2] m, the solve does not converge, or the resulting roll or
        pitch exceeds the lock-down; the message names the first offending sample.
    """
    shape, strokes = _rows(p1, p2, p3, names=("p1", "p2", "p3"))
    check_strokes(*strokes)
    n = strokes[0].size
    solver, chunk = _forward_solver(geometry, n, jit)
    chunks = -(-n // chunk)
    # samples laid out chunk by chunk; the last chunk is filled by repeating the last sample
    block = np.pad(np.vstack(strokes), ((0, 0), (0, chunks * chunk - n)), mode="edge")
    block = block.reshape(3, chunks, chunk).transpose(0, 2, 1).reshape(3, chunk * chunks)
    (y,) = _call(_mapped(solver, chunks, THREADS), block)
    rows = len(FORWARD_OUTPUTS)
    y = y.reshape(rows, chunk, chunks).transpose(0, 2, 1).reshape(rows, -1)[:, :n]
    heave, pitch, roll, yaw, sway, worst = y
    bad = np.flatnonzero(~(worst <= RESIDUAL_TOL))
    if bad.size:
        i = bad[0]
        raise WorkspaceError(
            f"sample {i}: no pose found for strokes ({strokes[0][i]:.6g}, {strokes[1][i]:.6g}, "
            f"{strokes[2][i]:.6g}) m; residual {worst[i]:.3g} m^2 exceeds {RESIDUAL_TOL:g} m^2"
        )
    check_attitude(pitch, roll)
    return ForwardResult(*(np.reshape(v, shape) for v in (heave, pitch, roll, yaw, sway)))


def stroke_jacobian(heave, pitch, roll, geometry: PlatformGeometry | None = None) -> np.ndarray:
    """How stroke errors move the simulated heave, pitch and roll (fig. 7.6).

    Parameters
    ----------
    heave : array_like
        Platform heave, m.
    pitch, roll : array_like
        Ship 3-2-1 pitch and roll, rad; broadcast with ``heave`` to n samples.

    Returns
    -------
    ndarray, shape (n, 3, 3)
        ``J[k, i, j]`` = d(heave, pitch, roll)[i] / d p_j at sample k, in m/m and rad/m.
    """
    _, (heave, pitch, roll) = _rows(heave, pitch, roll, names=("heave", "pitch", "roll"))
    check_attitude(pitch, roll)
    n = heave.size
    (jac,) = _call(_mapped(stroke_jacobian_function(geometry), n), heave[None], pitch[None], roll[None])
    return jac.reshape(3, n, 3).transpose(1, 0, 2)


@dataclass(frozen=True)
class Coupling:
    """Undesired sway and yaw over a roll x pitch grid (fig. 7.7).

    Attributes
    ----------
    roll, pitch : ndarray, shapes (n_roll,), (n_pitch,)
        Grid axes, rad.
    sway : ndarray, shape (n_roll, n_pitch)
        Centre-point sway b, m.
    yaw : ndarray, shape (n_roll, n_pitch)
        Ship 3-2-1 yaw the platform shows, rad.
    """

    roll: np.ndarray
    pitch: np.ndarray
    sway: np.ndarray
    yaw: np.ndarray


def coupling(roll, pitch, heave: float = 0.6, geometry: PlatformGeometry | None = None) -> Coupling:
    """Sway and yaw the platform shows for commanded roll x pitch (fig. 7.7).

    The strokes for each grid pose are solved forward again, so the figures are what the
    platform shows, not what was asked for. In this model they do not depend on heave;
    the thesis's figure uses 0.6 m.

    Parameters
    ----------
    roll, pitch : array_like, shapes (n_roll,), (n_pitch,)
        Ship roll and pitch axes, rad.
    heave : float
        Platform heave, m.

    Returns
    -------
    Coupling
    """
    roll, pitch = np.ravel(roll).astype(float), np.ravel(pitch).astype(float)
    rr, pp = np.meshgrid(roll, pitch, indexing="ij")
    shown = forward(*inverse(heave, pp, rr, geometry), geometry=geometry)
    return Coupling(roll, pitch, shown.sway, shown.yaw)


@lru_cache(maxsize=8)
def heave_limits_function(geometry: PlatformGeometry | None = None) -> ca.Function:
    """Lowest and highest platform heave the strokes allow at a given ship pitch and roll.

    Each leg's length grows with h, and P_i^2 = dx_i^2 + (h + c_i)^2 gives h in closed form
    for a given length: the heave range is where all three strokes are within
    :data:`STROKE_RANGE`.

    Returns
    -------
    casadi.Function
        Inputs ``pitch``, ``roll`` (ship 3-2-1, rad) and ``margin`` (m kept from both stroke
        ends); outputs ``lowest``, ``highest`` (m).
    """
    g = _geometry(geometry)
    pitch, roll, margin = ca.SX.sym("pitch"), ca.SX.sym("roll"), ca.SX.sym("margin")
    p_roll, p_pitch, _ = platform_attitude_sx(pitch, roll)
    dx, c = _leg_offsets_sx(p_roll, p_pitch, g)
    ends = (STROKE_RANGE[0] + margin, STROKE_RANGE[1] - margin)
    h_at = [ca.sqrt((g.p0 + stroke) ** 2 - dx**2) - c - g.h0 for stroke in ends]
    lowest = ca.mmax(h_at[0])
    highest = ca.mmin(h_at[1])
    return ca.Function(
        "heave_limits", [pitch, roll, margin], [lowest, highest], ["pitch", "roll", "margin"], ["lowest", "highest"]
    )


def heave_limits(
    pitch, roll, geometry: PlatformGeometry | None = None, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Heave range the strokes allow at each sample's ship pitch and roll.

    Parameters
    ----------
    pitch, roll : array_like
        Ship 3-2-1 pitch and roll, rad, broadcast to one shape.
    margin : float
        Clearance kept from both stroke ends, m.

    Returns
    -------
    lowest, highest : ndarray
        Platform heave (m) at which the first stroke reaches ``margin`` and 1.2 m - ``margin``.
    """
    shape, (pitch, roll) = _rows(pitch, roll, names=("pitch", "roll"))
    margins = np.full((1, pitch.size), float(margin))
    out = _call(_mapped(heave_limits_function(geometry), pitch.size), pitch[None], roll[None], margins)
    return tuple(o.reshape(shape) for o in out)


def mid_heave(geometry: PlatformGeometry | None = None) -> float:
    """Platform heave, m, at which p1 = p2 = mid-stroke (0.6 m) with zero roll and pitch.

    From (7.14) at zero attitude: P1 = sqrt((L2 - L1)^2 + h^2) with P1 = p0 + 0.6 m.
    """
    g = _geometry(geometry)
    mid_length = g.p0 + 0.5 * (STROKE_RANGE[0] + STROKE_RANGE[1])
    return math.sqrt(mid_length**2 - (g.L2 - g.L1) ** 2) - g.h0
