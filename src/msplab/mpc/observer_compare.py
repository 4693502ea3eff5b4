"""The EKF against the SLMC's filter-and-differentiate chain, on the twin's true motion.

A single-actuator scenario runs closed loop on the nonlinear twin (:func:`run_scenario`,
any controller in the loop). The same encoder readings then go to

- the EKF of :mod:`msplab.mpc.observer` on the design parameter set's linear model, with
  the MPC's tuning by default, run through :meth:`~msplab.mpc.observer.EKF.step` (filterpy,
  what the MPC runs); its input is the control ``u`` recovered from the logged
  valve commands through the inverse of the friction function (fig. 5.10), held over the
  sample before, as the MPC feeds it;
- the SLMC's two Tustin stages (:func:`msplab.platform.slmc.derivative_filter` at the
  design set's ``w1`` and ``w2``, run by ``scipy.signal.lfilter`` from rest at the first
  reading, as :class:`~msplab.platform.slmc.SLMC` starts);
- with ``pressure=True``, also the pressure EKF of :mod:`msplab.mpc.pressure_observer` on the
  design set's nonlinear actuator (the NMPC's tuning, the same control input), observer
  ``"pressure-ekf"``: its acceleration is the piston law (5.16, smooth friction) at its
  estimate, and its chamber pressures are scored against the twin's (``pressures``, bar).
  ``pressure_sensors=True`` gives it the chamber pressures as a log would: the twin's, plus
  white noise of :attr:`~msplab.mpc.pressure_observer.PressureTuning.pressure_noise`
  (seed :data:`SENSOR_SEED`).

Truth
-----
The twin's state is not in the loop's log; the run's valve commands are replayed through
the same twin (:meth:`msplab.twin.Twin.simulate`) from the same initial state, and the
replay's positions must equal the loop's to :data:`REPLAY_TOLERANCE`, else
:class:`ObserverCompareError`. The true velocity at sample k is the twin's velocity state
at t_k (the instant the encoder is read); the true acceleration is its central difference
``(v[k+1] - v[k-1]) / (2 dt)`` (``numpy.gradient``, one-sided at the ends): centred, so
it adds no lag, and it averages the acceleration over the 20 ms around t_k, which blurs
the steps that stick-slip and the 10 ms valve hold make.

Scores (per estimate, over the scenario's metrics window)
---------------------------------------------------------
- ``lag_ms``: the constant shift that best aligns estimate and truth
  (:func:`msplab.platform.metrics.best_delay` both ways, up to :data:`MAX_LAG`; positive:
  the estimate follows the truth late, negative: it leads).
- ``rms``: RMS of ``estimate - truth``; ``rms_aligned``: the same after the shift.
- ``rms_noise``: RMS of the part of ``estimate - truth`` above :data:`NOISE_CUTOFF`
  (4th-order Butterworth high-pass, zero phase, ``scipy.signal.sosfiltfilt``): the
  quantisation noise the estimator lets through, plus any true motion faster than that
  which it does not follow.

Velocity is reported in mm/s, acceleration in m/s^2.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy import signal

from msplab import twin
from msplab.models.friction_function import to_control
from msplab.models.linear import linear_model
from msplab.models.parameters import Parameters, resolve
from msplab.mpc.linear_mpc import MPCSettings
from msplab.mpc.observer import EKF, ObserverTuning, linear_observer_model
from msplab.platform import metrics
from msplab.platform.scenarios import DT, get_scenario, run_scenario
from msplab.platform.slmc import SLMC, derivative_filter

MAX_LAG = 0.3
"""Largest lag (either sign) searched, s."""
NOISE_CUTOFF = 3.0
"""Cut-off of the noise high-pass, Hz: ten times the fastest single-actuator reference
(2 rad/s, 0.32 Hz), below the SLMC filters' 8 and 16 Hz."""
REPLAY_TOLERANCE = 1.0e-9
"""Largest |x_replay - x_loop| accepted, m."""
QUANTITIES = {"velocity": ("mm/s", 1e3), "acceleration": ("m/s^2", 1.0)}
"""Estimated quantities: unit of the scores and its factor from SI."""
OBSERVERS = ("ekf", "slmc")
"""The estimators always compared; ``"pressure-ekf"`` joins them with ``pressure=True``."""
SENSOR_SEED = 9
"""Seed of the synthetic pressure sensors' noise."""


class ObserverCompareError(ValueError):
    """A scenario the comparison cannot run (a platform scenario), or a replay that differs."""


@dataclass(frozen=True)
class EstimateScore:
    """How one estimate matches the truth (units of :data:`QUANTITIES`; lag in ms)."""

    lag_ms: float
    rms: float
    rms_aligned: float
    rms_noise: float


@dataclass
class ObserverComparison:
    """One comparison run.

    Attributes
    ----------
    summary : dict
        JSON-ready: scenario, controller, params, plant_params, window_s, noise_cutoff_hz,
        truth (how it was taken), units, and per observer and quantity the
        :class:`EstimateScore` fields.
    t : ndarray, shape (N,)
        Sample times, s.
    truth : dict
        ``"velocity"`` m/s and ``"acceleration"`` m/s^2, shape (N,) each.
    estimates : dict
        Per observer (:data:`OBSERVERS`, and ``"pressure-ekf"``) the same two arrays.
    start : int
        First sample of the metrics window.
    """

    summary: dict
    t: np.ndarray
    truth: dict
    estimates: dict
    start: int


def signed_lag(estimate: np.ndarray, truth: np.ndarray, start: int, max_lag: float = MAX_LAG) -> metrics.DelayFit:
    """The shift that best aligns ``estimate`` with ``truth`` (same grid): positive when the
    estimate is late, in [-max_lag, max_lag] s; its ``rms`` is that of the aligned difference.

    :func:`msplab.platform.metrics.best_delay` searches delays of one sign and interpolates
    the signal it shifts. The truth is advanced by ``max_lag`` first, so that one search over
    [0, 2 max_lag] covers both signs and only the truth is ever interpolated (shifting the
    noisy estimate by a fractional sample would average its noise away and bias the fit
    towards half-sample shifts).
    """
    n = int(round(max_lag / DT))
    fit = metrics.best_delay(estimate[:-n], truth[n:], DT, 2 * max_lag, max(start - n, 0))
    return replace(fit, delay=fit.delay - n * DT)


def score(estimate: np.ndarray, truth: np.ndarray, start: int, scale: float = 1.0) -> EstimateScore:
    """The scores of the module docstring, from sample ``start`` on, times ``scale``."""
    fit = signed_lag(estimate, truth, start)
    error = estimate - truth
    sos = signal.butter(4, NOISE_CUTOFF, "highpass", fs=1.0 / DT, output="sos")
    noise = signal.sosfiltfilt(sos, error[start:])
    return EstimateScore(fit.delay * 1e3, metrics.rms(error[start:]) * scale, fit.rms * scale, metrics.rms(noise) * scale)


def slmc_chain(y: np.ndarray, params: Parameters) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (m/s) and acceleration (m/s^2) of the SLMC's filters over readings ``y`` (m)."""
    s = SLMC.from_params(params).settings
    b0, b1, a1 = derivative_filter(s.w1, s.dt, s.discretisation)
    c0, c1, d1 = derivative_filter(s.w2, s.dt, s.discretisation)
    v = signal.lfilter([b0, b1], [1.0, a1], y - y[0])
    return v, signal.lfilter([c0, c1], [1.0, d1], v)


def ekf_estimates(y: np.ndarray, u: np.ndarray, params: Parameters, tuning: ObserverTuning) -> np.ndarray:
    """EKF estimates (N, 4) over readings ``y`` (m), with ``u[k]`` (V) held after sample k:
    :meth:`EKF.step` from rest at the first reading, as the MPC runs it."""
    ekf = EKF(linear_observer_model(linear_model(params.linear), tuning))
    held = np.concatenate([[0.0], u[:-1]])
    return np.array([ekf.step(y[k], held[k]) for k in range(y.size)])


def compare_observers(
    scenario: str = "sine-1.2",
    controller: str = "slmc",
    params: Parameters | str | None = None,
    plant_params: Parameters | str | None = None,
    duration: float | None = None,
    tuning: ObserverTuning | None = None,
    progress: bool = False,
    pressure: bool = False,
    pressure_sensors: bool = False,
) -> ObserverComparison:
    """Run ``scenario`` with ``controller`` on the twin and score both estimators (module docstring).

    Parameters
    ----------
    scenario : str
        A single-actuator scenario name.
    controller : str
        The controller in the loop (``"slmc"``, ``"mpc"``, ...).
    params : Parameters, str or None
        Design set of the controller and of both estimators (None: ``"thesis"``).
    plant_params : Parameters, str or None
        The twin's set (None: ``params``).
    duration : float or None
        Run length, s (None: the scenario's).
    tuning : ObserverTuning or None
        The EKF's noise figures (None: the MPC's, :class:`MPCSettings`).
    progress : bool
        Progress bar for the closed loop.
    pressure : bool
        Also score the pressure EKF (module docstring).
    pressure_sensors : bool
        Give the pressure EKF the chamber pressures (module docstring); implies ``pressure``.

    Raises
    ------
    ObserverCompareError
        For a platform scenario, or a replay that does not reproduce the loop.
    """
    sc = get_scenario(scenario)
    if sc.kind != "single":
        raise ObserverCompareError(
            f"observer comparison: scenario {sc.name!r} is a {sc.kind} scenario; allowed: single-actuator scenarios"
        )
    params = resolve(params)
    plant = params if plant_params is None else resolve(plant_params)
    tuning = MPCSettings().tuning if tuning is None else tuning
    run = run_scenario(sc, controller, params, duration, progress, plant_params=plant)
    loop = run.loop
    if sc.mass_load:
        plant = replace(plant, actuator=replace(plant.actuator, mass_load=plant.actuator.mass_load + sc.mass_load))
    u_valve = loop.u_valve[:, 0]
    replay = twin.single(plant).simulate(u_valve, float(loop.x[0, 0]))
    gap = float(np.max(np.abs(replay.x[:-1, 0] - loop.x[:, 0])))
    if not gap <= REPLAY_TOLERANCE:
        raise ObserverCompareError(
            f"observer comparison on {sc.name}: the twin's replay of the valve commands differs from the loop "
            f"by {gap:.3g} m (allowed {REPLAY_TOLERANCE:g} m); the true velocity cannot be trusted"
        )
    y = loop.y[:, 0]
    start = int(round(sc.skip / DT))
    truth = {"velocity": replay.xdot[:-1, 0]}
    truth["acceleration"] = np.gradient(truth["velocity"], DT)
    u = to_control(u_valve, params.control.V_hi, params.control.V_low)
    z = ekf_estimates(y, u, params, tuning)
    v, a = slmc_chain(y, params)
    estimates = {"ekf": {"velocity": z[:, 1], "acceleration": z[:, 2]}, "slmc": {"velocity": v, "acceleration": a}}
    extra = {}
    if pressure or pressure_sensors:
        zp, extra = _pressure_ekf(y, u, params, replay, pressure_sensors, start)
        estimates["pressure-ekf"] = zp
    scores = {
        name: {q: asdict(score(est[q], truth[q], start, QUANTITIES[q][1])) for q in QUANTITIES}
        for name, est in estimates.items()
    }
    summary = {
        "scenario": sc.name,
        "controller": controller,
        "params": params.name,
        "plant_params": plant.name,
        "window_s": [start * DT, y.size * DT],
        "noise_cutoff_hz": NOISE_CUTOFF,
        "units": {q: unit for q, (unit, _) in QUANTITIES.items()},
        "truth": {
            "velocity": "twin velocity state at each encoder reading (replayed valve commands)",
            "acceleration": "central difference of the true velocity, (v[k+1] - v[k-1]) / 20 ms",
        },
        "ekf_tuning": asdict(tuning),
        "observers": scores,
        "tracking": run.summary["axes"]["x"],
        **extra,
    }
    return ObserverComparison(summary, loop.t, truth, estimates, start)


def _pressure_ekf(y, u, params: Parameters, replay, sensors: bool, start: int) -> tuple[dict, dict]:
    """The pressure EKF's velocity and acceleration over readings ``y`` with controls ``u``, and
    the summary entries of its pressures against the replay's (module docstring)."""
    from msplab.models.piston import piston
    from msplab.mpc.nonlinear_mpc import NMPCSettings
    from msplab.mpc.pressure_observer import measurement, pressure_ekf, pressures

    tuning = NMPCSettings().tuning
    ekf = pressure_ekf(params.actuator, params.control, tuning, sensors)
    held = np.concatenate([[0.0], u[:-1]])
    p_true = np.column_stack([replay.p_A[:-1, 0], replay.p_B[:-1, 0]])
    if sensors:
        noisy = p_true + np.random.default_rng(SENSOR_SEED).normal(0.0, tuning.pressure_noise, p_true.shape)
        meas = [measurement(y[k], *noisy[k]) for k in range(y.size)]
    else:
        meas = y
    z = np.array([ekf.step(meas[k], held[k]) for k in range(y.size)])
    p_est = pressures(z)
    acc = piston(params.actuator, "smooth").map(y.size)(z[:, 0], z[:, 1], p_est[:, 0], p_est[:, 1])[0]
    err = (p_est - p_true)[start:] / 1e5
    extra = {
        "pressure_sensors": sensors,
        "pressure_tuning": asdict(tuning),
        "pressures": {
            name: {"rms_bar": metrics.rms(err[:, i]), "mean_bar": float(np.mean(err[:, i]))}
            for i, name in enumerate(("p_A", "p_B"))
        },
    }
    return {"velocity": z[:, 1], "acceleration": np.asarray(acc, float).ravel()}, extra


def plot_comparison(result: ObserverComparison, path: str, zoom: float = 3.0) -> None:
    """Velocity and acceleration: truth and both estimates, and their errors; the whole
    window on the left, its first ``zoom`` s on the right. Saved to ``path``."""
    from msplab.commands.common import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(4, 2, figsize=(12, 9), sharex="col")
    k0 = result.start
    k1 = min(result.t.size, k0 + int(round(zoom / DT)))
    scores = result.summary["observers"]
    for row, q in enumerate(QUANTITIES):
        unit, scale = QUANTITIES[q]
        for col, span in enumerate((slice(k0, None), slice(k0, k1))):
            t = result.t[span]
            ax, ex = axes[2 * row, col], axes[2 * row + 1, col]
            ax.plot(t, result.truth[q][span] * scale, "k", lw=1.2, label="twin (true)")
            for name in scores:
                est = result.estimates[name][q][span] * scale
                s = scores[name][q]
                ax.plot(t, est, lw=0.8, label=f"{name}: lag {s['lag_ms']:.0f} ms")
                ex.plot(t, est - result.truth[q][span] * scale, lw=0.7,
                        label=f"{name}: RMS {s['rms']:.3g}, noise {s['rms_noise']:.3g} {unit}")
            ax.set_ylabel(f"{q} ({unit})")
            ex.set_ylabel(f"error ({unit})")
            ax.legend(loc="upper right", fontsize=7)
            ex.legend(loc="upper right", fontsize=7)
    for col in range(2):
        axes[-1, col].set_xlabel("time (s)")
    summary = result.summary
    fig.suptitle(f"{summary['scenario']} ({summary['controller']} in the loop, plant {summary['plant_params']}): "
                 f"EKF vs SLMC filters; right: first {zoom:g} s of the window")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
