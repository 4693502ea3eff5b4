"""Open-loop excitation designs: valve-voltage sequences at 100 Hz with a start position.

Each design says where the piston should start and keeps clear of the end stops for the
run it describes (the step and the ramps leave the stroke by design only if run longer
than their stated duration). :func:`run` plays a design on any :class:`Plant` (the twin
through :class:`TwinPlant` now, the hardware interface once it exists) with safety margins
to the end stops and returns the :class:`~msplab.identification.logs.Log`.

Designs: the step of fig. 5.6 (:func:`step`, :func:`valve_step`), the slow ramps of fig. 5.9
(:func:`ramp`), the random valve input within +-1 V of 5 V of 5.1.4 / 5.2.3
(:func:`random_valve`), :func:`prbs` and :func:`chirp`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from msplab.identification.logs import Log
from msplab.models.friction_function import to_valve
from msplab.twin import SAMPLE_TIME, Twin


@dataclass(frozen=True)
class Experiment:
    """A valve-command sequence and where it starts.

    Attributes
    ----------
    name : str
        Design name.
    u_valve : ndarray, shape (N,)
        Valve voltage held over each 10 ms sample, V.
    x0 : float
        Start position, m from the retracted end.
    guard : str
        How :func:`run` keeps clear of the end stops: ``"stop"`` (hold 5 V once the margin is
        reached; steps and ramps) or ``"mirror"`` (reflect the command about 5 V; random designs).
    """

    name: str
    u_valve: np.ndarray
    x0: float
    guard: str = "stop"

    @property
    def t(self) -> np.ndarray:
        """Sample times of the commands, s, shape (N,)."""
        return np.arange(len(self.u_valve)) * SAMPLE_TIME


def _samples(duration: float) -> int:
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} s: must be finite and > 0")
    return int(round(duration / SAMPLE_TIME))


def step(u: float, duration: float, V_hi: float, V_low: float, stroke: float = 1.2) -> Experiment:
    """The open-loop step of fig. 5.6: control input ``u`` (V) through the friction function.

    Starts 5 % of the stroke from the end it moves away from.
    """
    u_valve = float(to_valve(u, V_hi, V_low))
    return valve_step(u_valve, duration, stroke, name=f"step u={u:g} V")


def valve_step(u_valve: float, duration: float, stroke: float = 1.2, name: str | None = None) -> Experiment:
    """A raw valve-voltage step from 5 V to ``u_valve`` (V) held for ``duration`` (s)."""
    if not 0.0 <= u_valve <= 10.0:
        raise ValueError(f"u_valve = {u_valve!r} V: must be in [0, 10] V")
    x0 = 0.05 * stroke if u_valve >= 5.0 else 0.95 * stroke
    return Experiment(name or f"valve step {u_valve:g} V", np.full(_samples(duration), u_valve), x0)


def ramp(rate: float, direction: str, duration: float, stroke: float = 1.2) -> Experiment:
    """The slow valve ramp of fig. 5.9: from 5 V at ``rate`` (V/s) up or down, from mid-stroke."""
    if direction not in ("up", "down"):
        raise ValueError(f"direction = {direction!r}: allowed are 'up' and 'down'")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate = {rate!r} V/s: must be finite and > 0")
    sign = 1.0 if direction == "up" else -1.0
    t = np.arange(_samples(duration)) * SAMPLE_TIME
    if rate * t[-1] > 5.0:
        raise ValueError(
            f"ramp {direction} at {rate:g} V/s for {duration:g} s would pass "
            f"{5.0 + sign * rate * t[-1]:g} V: the valve command must stay in [0, 10] V "
            f"(at most {5.0 / rate:g} s at this rate)"
        )
    return Experiment(f"ramp {direction} {rate:g} V/s", 5.0 + sign * rate * t, stroke / 2)


def _levels(rng: np.random.Generator, n: int, hold: tuple[float, float], draw) -> np.ndarray:
    """Piecewise-constant sequence of ``n`` samples, each level held ``hold`` (s, min and max)."""
    lo, hi = (max(int(round(h / SAMPLE_TIME)), 1) for h in hold)
    if hi < lo:
        raise ValueError(f"hold = {hold!r} s: the maximum must not be below the minimum")
    out = np.empty(n)
    k = 0
    while k < n:
        length = int(rng.integers(lo, hi + 1))
        out[k : k + length] = draw()
        k += length
    return out


def random_valve(
    duration: float,
    amplitude: float = 1.0,
    hold: tuple[float, float] = (0.2, 0.8),
    seed: int | None = None,
    stroke: float = 1.2,
) -> Experiment:
    """The random valve input of sections 5.1.4 and 5.2.3: levels uniform in 5 +- ``amplitude`` V.

    Each level is held a random time in ``hold`` (s). The piston random-walks, so the design is
    run with the ``mirror`` guard (see :func:`run`) and starts at mid-stroke.
    """
    if not 0 < amplitude <= 5:
        raise ValueError(f"amplitude = {amplitude!r} V: must be in (0, 5] V")
    rng = np.random.default_rng(seed)
    u = _levels(rng, _samples(duration), hold, lambda: 5.0 + rng.uniform(-amplitude, amplitude))
    return Experiment(f"random +-{amplitude:g} V", u, stroke / 2, guard="mirror")


def random_control(
    duration: float,
    V_hi: float,
    V_low: float,
    amplitude: float = 1.0,
    hold: tuple[float, float] = (0.2, 0.8),
    seed: int | None = None,
    stroke: float = 1.2,
) -> Experiment:
    """The random *control* input of fig. 5.11: u uniform in +-``amplitude`` V through the friction function.

    Like :func:`random_valve`, but every level is passed through fig. 5.10 with the offsets
    ``V_hi``, ``V_low`` (V), so the valve is never held inside the offsets and the piston keeps
    moving (5.2.3 validates the linear model this way).
    """
    if not 0 < amplitude <= 5:
        raise ValueError(f"amplitude = {amplitude!r} V: must be in (0, 5] V")
    rng = np.random.default_rng(seed)
    u = _levels(rng, _samples(duration), hold, lambda: rng.uniform(-amplitude, amplitude))
    return Experiment(f"random u +-{amplitude:g} V", to_valve(u, V_hi, V_low), stroke / 2, guard="mirror")


def prbs(
    duration: float, amplitude: float = 1.0, hold: float = 0.3, seed: int | None = None, stroke: float = 1.2
) -> Experiment:
    """Pseudo-random binary sequence 5 +- ``amplitude`` V, switching at random on a ``hold`` (s) clock."""
    if not 0 < amplitude <= 5:
        raise ValueError(f"amplitude = {amplitude!r} V: must be in (0, 5] V")
    rng = np.random.default_rng(seed)
    u = _levels(rng, _samples(duration), (hold, hold), lambda: 5.0 + amplitude * rng.choice((-1.0, 1.0)))
    return Experiment(f"prbs +-{amplitude:g} V", u, stroke / 2, guard="mirror")


def chirp(
    duration: float, amplitude: float = 1.0, f0: float = 0.1, f1: float = 5.0, stroke: float = 1.2
) -> Experiment:
    """Linear chirp 5 + ``amplitude`` sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))) V, ``f0`` to ``f1`` Hz."""
    if not 0 < amplitude <= 5:
        raise ValueError(f"amplitude = {amplitude!r} V: must be in (0, 5] V")
    if not 0 < f0 < f1 <= 0.5 / SAMPLE_TIME:
        raise ValueError(f"f0 = {f0!r} Hz, f1 = {f1!r} Hz: need 0 < f0 < f1 <= 50 Hz")
    n = _samples(duration)
    t = np.arange(n) * SAMPLE_TIME
    phase = 2 * np.pi * (f0 * t + (f1 - f0) * t**2 / (2 * n * SAMPLE_TIME))
    return Experiment(f"chirp {f0:g}-{f1:g} Hz", 5.0 + amplitude * np.sin(phase), stroke / 2, guard="mirror")


def ramps(rate: float = 0.05, amplitude: float = 0.8, stroke: float = 1.2) -> Experiment:
    """Both ramps of fig. 5.9 in one run, for :func:`~msplab.identification.openloop.fit_ramps`.

    Up from 5 V to 5 + ``amplitude`` V at ``rate`` (V/s), 1 s at 5 V, then down to
    5 - ``amplitude`` V; starts at 15 % of the stroke so the up ramp has room.
    """
    if not 0 < amplitude <= 5:
        raise ValueError(f"amplitude = {amplitude!r} V: must be in (0, 5] V")
    up = ramp(rate, "up", amplitude / rate).u_valve
    down = ramp(rate, "down", amplitude / rate).u_valve
    u = np.concatenate([up, np.full(_samples(1.0), 5.0), down])
    return Experiment(f"ramps +-{amplitude:g} V at {rate:g} V/s", u, 0.15 * stroke)


def steps(
    n: int = 28,
    hold: tuple[float, float] = (0.4, 1.0),
    rest: float = 0.5,
    opening: tuple[float, float] = (0.8, 2.0),
    seed: int | None = None,
    stroke: float = 1.2,
) -> Experiment:
    """``n`` valve steps out and back: 5 V +- an opening uniform in ``opening`` (V), alternating in sign.

    Each step is held a random time in ``hold`` (s), with ``rest`` (s) at 5 V between steps; the
    openings are raw valve voltages (no friction function: the offsets are what is unknown), so
    some small ones may stay inside the dead band. Starts at mid-stroke with the ``mirror``
    guard. Read by :func:`msplab.identification.steps.fit_steps`.
    """
    if not 0 < opening[0] <= opening[1] <= 5:
        raise ValueError(f"opening = {opening!r} V: need 0 < low <= high <= 5 V")
    rng = np.random.default_rng(seed)
    parts = []
    for k in range(int(n)):
        length = _samples(rng.uniform(*hold))
        parts += [np.full(length, 5.0 + (1 - 2 * (k % 2)) * rng.uniform(*opening)), np.full(_samples(rest), 5.0)]
    return Experiment(f"{n} steps of {opening[0]:g}-{opening[1]:g} V", np.concatenate(parts), stroke / 2, guard="mirror")


DESIGNS = ("step", "steps", "ramp-up", "ramp-down", "ramps", "random", "random-u", "prbs", "chirp")
"""Names :func:`design` accepts (the ``msplab experiment`` names)."""


def design(
    name: str,
    duration: float | None = None,
    seed: int | None = None,
    V_hi: float = 0.59,
    V_low: float = 0.78,
    stroke: float = 1.2,
) -> Experiment:
    """An excitation design by name with default settings.

    ``step`` is u = 0.5 V through the friction function (``V_hi``, ``V_low``, V) for 5 s;
    ``steps`` is :func:`steps` (28 steps, about 35 s; the duration is ignored);
    ``ramp-up``/``ramp-down`` are 0.05 V/s ramps for 30 s, ``ramps`` is :func:`ramps` (33 s, the
    duration is ignored); ``random`` (:func:`random_valve`), ``random-u``
    (:func:`random_control` with ``V_hi``, ``V_low``), ``prbs`` and ``chirp``
    last 60 s. ``duration`` (s) overrides; ``seed`` seeds the random designs.
    """
    if name == "step":
        return step(0.5, duration or 5.0, V_hi, V_low, stroke)
    if name == "steps":
        return steps(seed=seed, stroke=stroke)
    if name in ("ramp-up", "ramp-down"):
        return ramp(0.05, name.split("-")[1], duration or 30.0, stroke)
    if name == "ramps":
        return ramps(stroke=stroke)
    if name == "random":
        return random_valve(duration or 60.0, seed=seed, stroke=stroke)
    if name == "random-u":
        return random_control(duration or 60.0, V_hi, V_low, seed=seed, stroke=stroke)
    if name == "prbs":
        return prbs(duration or 60.0, seed=seed, stroke=stroke)
    if name == "chirp":
        return chirp(duration or 60.0, stroke=stroke)
    raise ValueError(f"unknown experiment {name!r}; allowed: {', '.join(DESIGNS)}")


class Plant(Protocol):
    """What :func:`run` needs of a rig or a twin (duck-typed; the hardware interface may differ).

    Required: ``step(u_valve)`` holds the valve commands (V, one per cylinder) for one 10 ms
    sample and returns the measured positions (m, one per cylinder) at its end. Optional:
    ``n`` (number of cylinders, default 1), ``reset(positions)`` (place the pistons at rest;
    a rig without it must be positioned beforehand), ``pressures()`` -> (p_A, p_B) in Pa, one
    per cylinder, and ``supply_pressure()`` -> Pa. :class:`TwinPlant` is the reference.
    """

    def step(self, u_valve: Sequence[float]) -> np.ndarray: ...


@dataclass
class TwinPlant:
    """The digital twin as a :class:`Plant`, with pressure sensors.

    Parameters
    ----------
    twin : msplab.twin.Twin
        The twin (its encoder quantisation and noise apply to ``step``).
    pressure_noise_std : float
        Standard deviation of the chamber-pressure sensors, Pa.
    seed : int or None
        Seed of the pressure noise.
    """

    twin: Twin
    pressure_noise_std: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @property
    def n(self) -> int:
        """Number of cylinders."""
        return self.twin.n

    def step(self, u_valve: Sequence[float]) -> np.ndarray:
        """Hold ``u_valve`` (V, shape (n,)) one sample; measured positions (m, shape (n,))."""
        return self.twin.step(u_valve)

    def reset(self, positions: Sequence[float]) -> None:
        """Rest at ``positions`` (m, shape (n,)) with load-balancing pressures."""
        self.twin.reset(np.asarray(positions, float))

    def pressures(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (p_A, p_B), Pa, each shape (n,)."""
        z = self.twin.state
        p = np.stack([z[2 : 4 * self.n : 4], z[3 : 4 * self.n : 4]])
        if self.pressure_noise_std > 0:
            p = p + self._rng.normal(0.0, self.pressure_noise_std, p.shape)
        return p[0], p[1]

    def supply_pressure(self) -> float:
        """Pressure at the valves' supply ports, Pa."""
        z = self.twin.state
        return float(z[-1]) if self.twin.supply is not None else float(self.twin.actuators[0].P_supply)


def run(
    experiment: Experiment,
    plant: Plant,
    cylinder: int = 0,
    margin: float | None = None,
    stroke: float = 1.2,
    start: Sequence[float] | None = None,
) -> Log:
    """Run ``experiment`` on one cylinder of ``plant`` (the others held at 5 V) and log it.

    The first sample holds every valve at 5 V to read the start position. Safety margins to the
    end stops (``margin``, m; default 0.15 m for ``mirror`` designs, 0.05 m otherwise): once
    the reading of a ``mirror`` design passes ``stroke - margin``, every extending command is
    reflected about 5 V (u_valve -> 10 - u_valve) until the piston is back below mid-stroke,
    and likewise at the retracted end; a ``stop`` design
    holds 5 V for the rest of the run once the reading passes the margin in the direction it is
    driving. The log records the commands actually applied.

    Parameters
    ----------
    experiment : Experiment
        The design.
    plant : Plant
        Twin or rig (see :class:`Plant`).
    cylinder : int
        0-based cylinder the experiment drives.
    margin : float or None
        Distance to each end stop kept, m.
    stroke : float
        Cylinder stroke, m.
    start : sequence of float or None
        Start positions of all cylinders (m) for ``plant.reset``; default: the design's ``x0``
        for the driven cylinder, mid-stroke for the others.

    Returns
    -------
    Log
        One-cylinder log of the driven cylinder (pressures and supply if the plant has them).
    """
    n = int(getattr(plant, "n", 1))
    if not 0 <= cylinder < n:
        raise ValueError(f"cylinder = {cylinder}: the plant has {n} cylinders (0-based)")
    if margin is None:
        margin = 0.15 if experiment.guard == "mirror" else 0.05
    if hasattr(plant, "reset"):
        positions = np.full(n, stroke / 2) if start is None else np.asarray(start, float)
        if start is None:
            positions[cylinder] = experiment.x0
        plant.reset(positions)
    has_p = hasattr(plant, "pressures")
    has_ps = hasattr(plant, "supply_pressure")
    N = len(experiment.u_valve)
    u_log, y_log = np.empty(N), np.empty(N)
    pA, pB, ps = np.empty(N), np.empty(N), np.empty(N)
    command = np.full(n, 5.0)
    y = np.asarray(plant.step(command), float)[cylinder]
    forbidden, stopped = 0.0, False  # +1: no extending commands, -1: no retracting ones
    for k, u in enumerate(experiment.u_valve):
        if experiment.guard == "mirror":
            if y > stroke - margin:
                forbidden = 1.0
            elif y < margin:
                forbidden = -1.0
            elif forbidden * (y - stroke / 2) < 0:
                forbidden = 0.0
            if forbidden * (u - 5.0) > 0:
                u = 10.0 - u
        elif experiment.guard == "stop":
            stopped = stopped or (y > stroke - margin and u > 5.0) or (y < margin and u < 5.0)
            u = 5.0 if stopped else u
        y_log[k], u_log[k] = y, u
        if has_p:
            a, b = plant.pressures()
            pA[k], pB[k] = a[cylinder], b[cylinder]
        if has_ps:
            ps[k] = plant.supply_pressure()
        command[cylinder] = u
        y = np.asarray(plant.step(command), float)[cylinder]
    return Log(
        t=np.arange(N) * SAMPLE_TIME, u_valve=u_log[:, None], x=y_log[:, None],
        p_A=pA[:, None] if has_p else None, p_B=pB[:, None] if has_p else None,
        p_supply=ps if has_ps else None, source=f"{experiment.name} on cylinder {cylinder + 1}",
    )
