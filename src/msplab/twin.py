"""The digital twin: the nonlinear actuator model(s) integrated as the rig runs.

One actuator on an ideal supply, or the platform's three on the shared supply line of
:mod:`msplab.models.supply`. Each valve command is held for one 10 ms sample (the
nodes' zero-order hold); the encoder is quantised to 15 pi / 128 mm (the count nearest
the true position) with optional Gaussian noise, and read at 100 Hz.

Integration scheme
------------------
Backward (implicit) Euler with ``substeps`` steps per 10 ms sample (default 5, h = 2 ms),
each step solved by CasADi's ``rootfinder`` ("fast_newton", the previous state as the
initial guess). Implicit Euler is L-stable: it carries the stiff parts of this model
without a tiny step — the stiff end stops, the fast pressure modes of a nearly empty
chamber — and with the stick-slip friction of :mod:`msplab.models.piston` taken at the
velocity the step starts from (Moreau's velocity-level time-stepping) it needs no event
location: a step whose momentum stays below the static limit ends exactly at rest. Its first-order error at h = 2 ms is below 1 % of the steady
velocity (``tests/test_twin.py`` compares it with h = 0.2 ms). Whole runs are one
CasADi call: the step is lifted with ``mapaccum`` over the substeps and again over the
samples, so 600 s cost about a second. Each step also reports its Newton residual; a
sample that did not converge (a hard end-stop impact, say) is redone with ten times the
substeps, and one that still fails raises :class:`TwinError` naming the sample.

Compiled
--------
The sample Function is generated as C and compiled (:mod:`msplab.compiled`): 2-4 times
as fast as CasADi's virtual machine, and the same numbers to 1e-13 m
(``benchmarks/bench_twin.py``, ``tests/test_compiled.py``). :meth:`Twin.step` evaluates it
through CasADi's buffer interface on bound numpy arrays (no DM conversions). The
parameters a campaign varies (:data:`RUNTIME_FIELDS`: supply pressure, masses, load,
friction, valve constant and dead band; the shared line's :data:`SUPPLY_FIELDS`) are
inputs of the compiled sample; the rest (geometry, gas, smoothing and contact constants)
are baked into the C code. One library thus serves every parameter set that shares the
structure (number of actuators, shared supply or not, substeps, friction law) and the
baked-in values: it is compiled once per machine and cached (keyed by the source's hash,
which holds the baked-in values), and a campaign varying mass or friction over thousands
of cases compiles nothing. On the virtual machine (``compiled=False``, or no compiler)
every value is baked in, as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from types import SimpleNamespace
from typing import Sequence

import casadi as ca
import numpy as np

from msplab.compiled import BufferedCall, compile_function, compiling_enabled
from msplab.models.actuator import equilibrium_pressures, rhs_expr
from msplab.models.parameters import SAMPLE_TIME, ActuatorParameters, Parameters, SupplyParameters, resolve
from msplab.models.supply import line_pressure_derivative_expr

ENCODER_STEP = 15.0 * np.pi / 128.0 * 1e-3
"""Encoder resolution, m per count (15 pi / 128 mm)."""
_SCALE = (1.0, 1.0, 1.0e5, 1.0e5)
_RESIDUAL_TOL = 1.0e-6
FINE_FACTOR = 10
"""A sample whose Newton iterations fail is redone with this many times more substeps."""
RUN_CHUNK = 1000
"""Samples per CasADi call in :meth:`Twin.simulate`: a failed sample wastes at most this many."""


RUNTIME_FIELDS: tuple[str, ...] = (
    "P_supply", "mass_piston", "mass_load", "F_load", "F_static", "F_coulomb", "beta", "Cv",
    "u_overlap", "u_null", "u_edge", "leak_fraction",
)
"""Actuator parameters the compiled sample takes as inputs, in this order per actuator: the
ones a campaign varies. The others (geometry, gas, smoothing and contact constants) are
baked into the generated code, whose hash keys the cache."""
SUPPLY_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(SupplyParameters))
"""Supply-line parameters the sample takes as inputs (a shared supply only)."""


SAMPLE_MEMO = 16
"""Sample Functions a process keeps (least recently used dropped first)."""
_SAMPLES: dict[tuple, ca.Function] = {}
"""Sample Functions built in this process, by structure and baked-in values (see ``Twin._sample_function``)."""


class TwinError(RuntimeError):
    """The integration failed (Newton did not converge) at a named sample."""


@dataclass
class TwinResult:
    """What a twin run did, sample by sample (N samples, n actuators).

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Sample times, s; row 0 is the initial state.
    x, xdot, p_A, p_B : ndarray, shape (N + 1, n)
        True position (m), velocity (m/s) and chamber pressures (Pa).
    y : ndarray, shape (N + 1, n)
        Measured (quantised, noisy) position, m.
    u_valve : ndarray, shape (N, n)
        Valve commands held over each sample, V.
    p_supply : ndarray, shape (N + 1,)
        Pressure at the valves' supply ports, Pa.
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    p_A: np.ndarray
    p_B: np.ndarray
    y: np.ndarray
    u_valve: np.ndarray
    p_supply: np.ndarray


@dataclass
class Twin:
    """Digital twin of ``n`` actuators; build one with :func:`single` or :func:`platform`.

    Parameters
    ----------
    actuators : sequence of ActuatorParameters
        One entry per cylinder.
    supply : SupplyParameters or None
        The shared line; None feeds every valve its own constant P_supply.
    substeps : int
        Implicit-Euler steps per 10 ms sample.
    friction : str
        ``"stick-slip"`` (default) or ``"smooth"``.
    noise_std : float
        Standard deviation of the encoder noise before quantisation, m.
    quantise : bool
        Quantise the measurement to the encoder step.
    seed : int or None
        Seed of the noise generator (encoder noise and lost frames).
    frame_loss : float
        Probability that a sample's encoder frame is lost in :meth:`step` (the closed
        loop): the reading returned is the previous one, as a controller that got no new
        frame holds its last measurement. In [0, 1).
    compiled : bool
        Run the sample compiled to C (:mod:`msplab.compiled`, the virtual machine where no
        compiler is found); False runs it on CasADi's virtual machine.
    """

    actuators: Sequence[ActuatorParameters]
    supply: SupplyParameters | None = None
    substeps: int = 5
    friction: str = "stick-slip"
    noise_std: float = 0.0
    quantise: bool = True
    seed: int | None = None
    frame_loss: float = 0.0
    compiled: bool = True
    _compile: bool = field(init=False, repr=False)
    _theta: np.ndarray = field(init=False, repr=False)
    _step: BufferedCall = field(init=False, repr=False)
    _step_fine: BufferedCall = field(init=False, repr=False)
    _sample: ca.Function = field(init=False, repr=False)
    _sample_fine: ca.Function = field(init=False, repr=False)
    _runs: dict = field(init=False, repr=False, default_factory=dict)
    _rng: np.random.Generator = field(init=False, repr=False)
    _state: np.ndarray = field(init=False, repr=False)
    _last_reading: np.ndarray | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        self.actuators = tuple(self.actuators)
        if not self.actuators:
            raise ValueError("Twin needs at least one actuator")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"Twin.substeps = {self.substeps!r}: must be an integer >= 1")
        if not self.noise_std >= 0:
            raise ValueError(f"Twin.noise_std = {self.noise_std!r} m: must be >= 0")
        if not 0.0 <= self.frame_loss < 1.0:
            raise ValueError(f"Twin.frame_loss = {self.frame_loss!r}: must be a probability in [0, 1)")
        self._compile = self.compiled and compiling_enabled()
        runtime, supply_runtime = (RUNTIME_FIELDS, SUPPLY_FIELDS) if self._compile else ((), ())
        self._theta = np.array(
            [float(getattr(a, name)) for a in self.actuators for name in runtime]
            + ([float(getattr(self.supply, name)) for name in supply_runtime] if self.supply is not None else [])
        )
        self._sample = self._sample_function(self.substeps)
        self._sample_fine = self._sample_function(self.substeps * FINE_FACTOR)
        self._step = BufferedCall(self._sample)
        self._step_fine = BufferedCall(self._sample_fine)
        self._rng = np.random.default_rng(self.seed)
        self.reset()

    @property
    def n(self) -> int:
        """Number of actuators."""
        return len(self.actuators)

    @property
    def n_states(self) -> int:
        """Length of the full state: 4 per actuator, plus the line pressure if shared."""
        return 4 * self.n + (1 if self.supply is not None else 0)

    def _symbols(self) -> tuple[list[SimpleNamespace], SimpleNamespace | None, ca.SX]:
        """Actuator and supply parameters with the run-time ones as SX symbols, and their column.

        Compiled, :data:`RUNTIME_FIELDS` and :data:`SUPPLY_FIELDS` are symbols (one library
        for every value); on the virtual machine every value is a number (constant-folded).
        """
        fields_a, fields_s = (RUNTIME_FIELDS, SUPPLY_FIELDS) if self._compile else ((), ())
        spaces, thetas = [], []
        for params in self.actuators:
            p, theta = params.symbolic(fields_a)
            p.mass = p.mass_piston + p.mass_load
            spaces.append(p)
            thetas.append(theta)
        supply = None
        if self.supply is not None:
            values = {name: getattr(self.supply, name) for name in SUPPLY_FIELDS}
            symbols = [ca.SX.sym(name) for name in fields_s]
            values.update(zip(fields_s, symbols))
            supply = SimpleNamespace(**values)
            thetas += symbols
        return spaces, supply, ca.vertcat(*thetas)  # one (possibly empty) column per actuator

    def _sample_function(self, substeps: int) -> ca.Function:
        """The sample Function, shared by every twin of the same structure and baked-in values."""
        runtime = set(RUNTIME_FIELDS) if self._compile else set()
        baked = tuple(
            tuple((f.name, getattr(a, f.name)) for f in fields(ActuatorParameters) if f.name not in runtime)
            for a in self.actuators
        )
        supply = None if self.supply is None else (() if self._compile else tuple(vars(self.supply).items()))
        key = (baked, supply, self.friction, substeps, self._compile)
        fun = _SAMPLES.pop(key, None)
        if fun is None:
            fun = self._build_sample(substeps)
        _SAMPLES[key] = fun  # most recently used last
        while len(_SAMPLES) > SAMPLE_MEMO:
            del _SAMPLES[next(iter(_SAMPLES))]
        return fun

    def _build_sample(self, substeps: int) -> ca.Function:
        spaces, supply, theta = self._symbols()

        def rhs(z, u, z_start, h):
            """The state derivative of all actuators (and the line)."""
            parts, drawn = [], 0
            p_line = z[4 * self.n] if supply is not None else None
            for i, p in enumerate(spaces):
                p_s = p_line if p_line is not None else p.P_supply
                ds, mdot = rhs_expr(z[4 * i : 4 * i + 4], u[i], p_s, p, self.friction, (z_start[4 * i + 1], h))
                parts.append(ds)
                drawn = drawn + mdot
            if supply is not None:
                parts.append(line_pressure_derivative_expr(p_line, drawn, supply, spaces[0]))
            return ca.vertcat(*parts)

        scale = list(_SCALE) * self.n + ([1.0e5] if self.supply is not None else [])
        sample = implicit_euler_sample(rhs, theta, self.n_states, self.n, substeps, scale)
        z, u, th = ca.MX.sym("z", self.n_states), ca.MX.sym("u", self.n), ca.MX.sym("theta", theta.numel())
        supply_tag = "shared" if self.supply is not None else "own"
        name = f"twin_{self.n}_{supply_tag}_{self.friction.replace('-', '_')}_{substeps}"
        fun = ca.Function(
            name, [z, u, th], sample(z, u, th), ["z", "u_valve", "theta"], ["z_next", "residual"]
        )
        return compile_function(fun) if self._compile else fun

    def _run(self, n_samples: int) -> ca.Function:
        """The sample Function lifted over ``n_samples`` samples (cached by length)."""
        run = self._runs.get(n_samples)
        if run is None:
            run = self._runs[n_samples] = self._sample.mapaccum("run", n_samples)
        return run

    def initial_state(self, x0: float | Sequence[float] = 0.6) -> np.ndarray:
        """Rest at ``x0`` (m, one value or one per actuator) with load-balancing pressures."""
        x0 = np.broadcast_to(np.asarray(x0, float), (self.n,))
        parts = []
        for params, x in zip(self.actuators, x0):
            p_A, p_B = equilibrium_pressures(params)
            parts += [x, 0.0, p_A, p_B]
        if self.supply is not None:
            parts.append(self.supply.P_source)
        return np.array(parts, float)

    def reset(self, state: np.ndarray | float | Sequence[float] | None = None) -> None:
        """Set the state: a full state vector, or positions for :meth:`initial_state`."""
        if state is None:
            state = 0.6
        state = np.asarray(state, float)
        self._state = state.copy() if state.shape == (self.n_states,) else self.initial_state(state)
        self._last_reading = None

    @property
    def state(self) -> np.ndarray:
        """The current full state (copy), shape (n_states,)."""
        return self._state.copy()

    def measure(self, x: np.ndarray) -> np.ndarray:
        """Encoder reading of true positions ``x`` (m), any shape."""
        y = np.asarray(x, float)
        if self.noise_std > 0:
            y = y + self._rng.normal(0.0, self.noise_std, y.shape)
        if self.quantise:
            y = np.round(y / ENCODER_STEP) * ENCODER_STEP
        return y

    def _check_commands(self, u_valve: np.ndarray) -> np.ndarray:
        u = np.asarray(u_valve, float)
        if u.ndim == 1 and self.n == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n:
            raise ValueError(
                f"u_valve has shape {np.shape(u_valve)}: expected (N,) or (N, {self.n}) volts"
            )
        if u.size and not (np.isfinite(u).all() and u.min() >= 0.0 and u.max() <= 10.0):
            bad = np.argwhere(~np.isfinite(u) | (u < 0.0) | (u > 10.0))
            k, i = bad[0]
            raise ValueError(
                f"u_valve[{k}, {i}] = {float(u[k, i])!r} V: valve commands must be finite and in [0, 10] V"
            )
        return u

    def step(self, u_valve: float | Sequence[float]) -> np.ndarray:
        """Hold ``u_valve`` (V, one per actuator) for one sample; return the measured positions (m)."""
        u = self._check_commands(np.atleast_1d(np.asarray(u_valve, float))[None, :])[0]
        self._state = self._advance_one(self._state, u)
        if self.frame_loss > 0.0 and self._last_reading is not None and self._rng.random() < self.frame_loss:
            return self._last_reading.copy()
        self._last_reading = self.measure(self._state[0 : 4 * self.n : 4])
        return self._last_reading.copy()

    def _advance_one(self, z: np.ndarray, u: np.ndarray, where: str = "") -> np.ndarray:
        """One sample from ``z`` under ``u``, redone with finer substeps if Newton failed."""
        for sample in (self._step, self._step_fine):
            z_next, err = sample(z, u, self._theta)
            if err[0] <= _RESIDUAL_TOL:
                return z_next.copy()
        raise TwinError(
            f"implicit step did not converge{where} (residual {float(err[0]):.3g}) "
            f"at u_valve = {u} V, state {z}"
        )

    def simulate(self, u_valve: np.ndarray, state: np.ndarray | float | None = None) -> TwinResult:
        """Run a whole valve-command sequence (shape (N,) or (N, n), V) from ``state``.

        The run starts from :meth:`reset` (``state``) and leaves the twin at its end.
        """
        u = self._check_commands(u_valve)
        self.reset(state)
        n_samples = u.shape[0]
        z = np.empty((n_samples + 1, self.n_states))
        z[0] = self._state
        k = 0
        while k < n_samples:
            m = min(RUN_CHUNK, n_samples - k)
            z_run, err = self._run(m)(z[k], u[k : k + m].T, self._theta)
            err = np.asarray(err, float).ravel()
            bad = np.flatnonzero(err > _RESIDUAL_TOL)
            good = bad[0] if bad.size else len(err)
            z[k + 1 : k + 1 + good] = np.asarray(z_run, float)[:, :good].T
            k += good
            if bad.size:
                z[k + 1] = self._advance_one(z[k], u[k], f" at sample {k} (t = {k * SAMPLE_TIME:.2f} s)")
                k += 1
        self._state = z[-1].copy()
        x = z[:, 0 : 4 * self.n : 4]
        p_supply = (
            z[:, -1] if self.supply is not None else np.full(len(z), self.actuators[0].P_supply)
        )
        return TwinResult(
            t=np.arange(n_samples + 1) * SAMPLE_TIME,
            x=x,
            xdot=z[:, 1 : 4 * self.n : 4],
            p_A=z[:, 2 : 4 * self.n : 4],
            p_B=z[:, 3 : 4 * self.n : 4],
            y=self.measure(x),
            u_valve=u,
            p_supply=p_supply,
        )


def single(params: Parameters | str | None = None, **options) -> Twin:
    """Twin of one actuator on a constant supply (``options`` as :class:`Twin`)."""
    return Twin([resolve(params).actuator], None, **options)


def implicit_euler_residual(rhs, theta: ca.SX, nz: int, nu: int, substeps: int, scale) -> ca.Function:
    """The scaled residual of one implicit-Euler step, h = :data:`SAMPLE_TIME` / ``substeps``.

    ``residual(z_new[nz], [z_old; u; theta]) = (z_new - z_old - h rhs(z_new, u, z_old, h)) / scale``
    (SX), zero on the twin's step (arguments as :func:`implicit_euler_sample`).
    """
    h = SAMPLE_TIME / substeps
    z_old, z_new, u = ca.SX.sym("z_old", nz), ca.SX.sym("z_new", nz), ca.SX.sym("u", nu)
    residual = (z_new - z_old - h * rhs(z_new, u, z_old, h)) / ca.DM(list(scale))
    return ca.Function("residual", [z_new, ca.vertcat(z_old, u, theta)], [residual])


def implicit_euler_sample(rhs, theta: ca.SX, nz: int, nu: int, substeps: int, scale) -> ca.Function:
    """One sample of ``substeps`` implicit-Euler steps with the inputs held (the twin's scheme).

    Parameters
    ----------
    rhs : callable
        ``rhs(z_new, u, z_start, h) -> dz/dt`` as SX, ``z_start`` the state the step starts
        from (the stick-slip friction's velocity) and ``h`` the step (s).
    theta : casadi.SX
        Column of the free-parameter symbols ``rhs`` uses (may be empty).
    nz, nu : int
        Sizes of the state and the input.
    substeps : int
        Steps per :data:`SAMPLE_TIME`.
    scale : sequence of float
        State scale of the Newton residual (m, m/s, Pa ... per entry).

    Returns
    -------
    casadi.Function
        ``sample(z[nz], u[nu], theta) -> (z_next[nz], residual)``; ``residual`` is the largest
        scaled Newton residual of the substeps. Each step is solved by ``rootfinder``
        ("fast_newton" from the previous state) on :func:`implicit_euler_residual`.
    """
    g = implicit_euler_residual(rhs, theta, nz, nu, substeps, scale)
    solve = ca.rootfinder(
        "implicit_euler", "fast_newton", g, {"max_iter": 30, "abstol": 1e-10, "error_on_fail": False}
    )
    z, uu, th = ca.MX.sym("z", nz), ca.MX.sym("u", nu), ca.MX.sym("theta", theta.numel())
    z_next = solve(z, ca.vertcat(z, uu, th))
    err = ca.norm_inf(g(z_next, ca.vertcat(z, uu, th)))
    step = ca.Function("step", [z, uu, th], [z_next, err])
    steps = step.mapaccum("substeps", substeps)
    z_all, err_all = steps(z, ca.repmat(uu, 1, substeps), ca.repmat(th, 1, substeps))
    return ca.Function("sample", [z, uu, th], [z_all[:, -1], ca.mmax(err_all)], ["z", "u", "theta"], ["z_next", "residual"])


def actuator_step(
    params: ActuatorParameters, free: Sequence[str] = (), substeps: int = 5, friction: str = "stick-slip"
) -> ca.Function:
    """One actuator's implicit-Euler step of the twin as a residual, parameters left free, for
    identification (which makes every step's state a decision variable).

    ``residual(z_new[4], [z_old[4]; u[2]; theta]) -> r[4]`` (SX) with ``z = (x, xdot, p_A, p_B)``
    (SI), ``u = (u_valve [V], p_supply [Pa])``, ``theta`` the ``free`` parameters (names of
    :class:`ActuatorParameters` fields, or ``mass``) in that order, h = 10 ms / ``substeps``;
    ``r`` is in the twin's Newton scale (m, m/s, bar, bar) and zero on the twin's step.
    """
    p, theta = params.symbolic(tuple(free))

    def rhs(z, u, z_start, h):
        return rhs_expr(z, u[0], u[1], p, friction, stick=(z_start[1], h))[0]

    return implicit_euler_residual(rhs, theta, 4, 2, substeps, _SCALE)


def cylinder_actuators(params: Parameters) -> tuple[ActuatorParameters, ...]:
    """The platform twin's three actuators: valve dead bands moved to Table 7.1's offsets.

    The parameter set's actuator opens at its single-actuator offsets (``params.control``:
    V_hi up, V_low down). Cylinder i's offsets (``params.cylinders[i]``) differ by
    ``dV_hi``, ``dV_low``; to first order the valve's opening points are
    ``5 + u_null +- u_overlap``, so the cylinder gets
    ``u_overlap + (dV_hi + dV_low)/2`` and ``u_null + (dV_hi - dV_low)/2``. Read back
    through the ramp test of fig. 5.9 they give Table 7.1's offsets to 0.03 V
    (``tests/test_platform_controller.py``).

    Parameters
    ----------
    params : Parameters
        Its ``actuator``, ``control`` and ``cylinders``.

    Returns
    -------
    tuple of three ActuatorParameters
    """
    base, ref = params.actuator, params.control
    out = []
    for cyl in params.cylinders:
        d_hi, d_low = cyl.V_hi - ref.V_hi, cyl.V_low - ref.V_low
        out.append(replace(base, u_overlap=max(base.u_overlap + 0.5 * (d_hi + d_low), 0.0),
                           u_null=base.u_null + 0.5 * (d_hi - d_low)))
    return tuple(out)


def platform(
    params: Parameters | str | None = None,
    actuators: Sequence[ActuatorParameters] | None = None,
    shared_supply: bool = True,
    **options,
) -> Twin:
    """Twin of the platform's three actuators, on the shared supply line by default.

    ``actuators`` gives each cylinder its own parameters (three entries); by default they
    are :func:`cylinder_actuators` (the set's actuator with Table 7.1's offsets).
    """
    params = resolve(params)
    actuators = tuple(actuators) if actuators is not None else cylinder_actuators(params)
    if len(actuators) != 3:
        raise ValueError(f"platform twin needs 3 actuators, got {len(actuators)}")
    return Twin(actuators, params.supply if shared_supply else None, **options)
