"""The one control loop: any controller of the protocol on any :class:`PlatformInterface`.

Per sample k: ``read()`` the measurement, hold back implausible jumps
(:class:`~msplab.hardware.firmware.GlitchGuard`), step the controller on the strokes and
the reference preview ``r[k : k + preview]``, check its output, ``write()`` it. In
reference-position mode (``controller=None``) the loop sends the reference preview and
the nodes' onboard SLMC closes the loop; with the nodes' reference buffer it streams the
reference rows in the nodes' time, one per sample plus whatever the buffer lacks after the PC
fell behind (:meth:`~msplab.hardware.interface.PlatformInterface.reference_backlog`), so a late
PC leaves no hole in the platform's motion while it is less than the buffer late.

Timing
------
On a real-time interface the loop keeps its own 10 ms schedule: absolute deadlines
``t_0 + k T`` on ``time.perf_counter``, each slept out with ``time.sleep`` (Linux's
high-resolution timers wake within about 0.1 ms; a busy-wait spin would hold the GIL and
starve a twin node or bus thread in the same process), with ``t_0`` :data:`PHASE` after a
fresh broadcast arrived so that the PC's update follows the nodes' broadcast as the
thesis's loop does; ``read`` then waits up to :data:`GRACE` for positions that are late
(thread or link jitter), and those that do not come count as missing. A sample whose deadline is already a whole period
past is an overrun: counted, and the schedule restarts from now (no burst of catch-up
samples). On a simulated-time interface (the in-process twin, a lockstep twin node)
``read`` itself advances time and the loop runs as fast as it can.

Safety
------
- A controller error or a command that is non-finite or outside [0, 10] V is rejected
  before the bus: every valve is commanded closed for that sample (counted, logged).
- A cylinder whose position has not arrived for more than 20 ms is commanded closed.
- ``stop(k, measurement) -> True`` triggers the emergency stop; the loop then logs
  :data:`ESTOP_SAMPLES` more samples without commanding and ends.
- Whatever happens, the nodes are disarmed at the end (valves closed).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from msplab.hardware.firmware import HOLD_SAMPLES, SAMPLE_TIME, GlitchGuard
from msplab.hardware.interface import (
    Command,
    CommandError,
    LinkError,
    Measurement,
    PlatformInterface,
    check_command,
)
from msplab.hardware.protocol import VALVE_CLOSED, Mode
from msplab.platform.controller import Controller, ControllerError

ESTOP_SAMPLES = 5
"""Samples logged after an emergency stop before the loop ends."""
PHASE = 0.5e-3
"""Real time: the loop's deadlines lie this long after the arrival of the nodes' broadcast, s."""
GRACE = 3.0e-3
"""Real time: how long past its deadline ``read`` waits for the sample's positions, s."""
FIRST_MEASUREMENT_TIMEOUT = 2.0
"""Real time: how long the loop waits for the nodes' first positions, s."""


class CylinderControllers:
    """One controller per cylinder behind the controller protocol (strokes in, valves out).

    Parameters
    ----------
    controllers : sequence of Controller
        Controllers of the cylinders, in the interface's order.
    """

    def __init__(self, controllers: Sequence[Controller]) -> None:
        self.controllers = tuple(controllers)
        self.preview = max(int(getattr(c, "preview", 1)) for c in self.controllers)

    def reset(self) -> None:
        """Reset every cylinder's controller."""
        for c in self.controllers:
            c.reset()

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Valve voltages (V, shape (n,)) for strokes ``y`` (m, (n,)) and preview ``r`` (m, (P, n))."""
        return np.array([float(c.step(t, y[i], r[:, i])) for i, c in enumerate(self.controllers)])


@dataclass
class RunLog:
    """Everything a run did, sample by sample (N samples, n cylinders, m reference columns).

    Attributes
    ----------
    cylinders : tuple of int
        Node ids of the columns.
    t : ndarray, shape (N,)
        Sample times on the nodes' clock, s (t_0 + k T, t_0 the first position's time).
    tick : ndarray of int, shape (N,)
        Newest node sample the measurement came from (-1: none yet).
    y : ndarray, shape (N, n)
        Strokes as read, m (the latest received; NaN before the first).
    y_used : ndarray, shape (N, n)
        Strokes the controller was given (glitches and missing samples held), m.
    r : ndarray, shape (N, m)
        Reference row of each sample (units of the reference).
    u : ndarray, shape (N, n)
        Valve voltages written, V (NaN: none written, as in reference mode).
    u_applied : ndarray, shape (N, n)
        Valve voltage the nodes held over [t_k, t_k+1), V, as they reported it with the
        next position (NaN where that report never arrived).
    fresh, glitch, timing_violation, watchdog_trip, lockdown, estop : ndarray of bool, shape (N, n)
        Per sample and cylinder: position arrived; held back as a glitch; and the nodes'
        status bits.
    rejected : ndarray of bool, shape (N,)
        The controller's output was rejected (valves closed instead).
    wall : ndarray, shape (N,)
        ``time.perf_counter()`` at the start of each sample, s.
    busy : ndarray, shape (N,)
        Time spent in read, controller and write, s.
    faults : dict
        Counts of everything that went wrong (interface and loop).
    events : list of (float, str)
        Time-stamped notes (rejections, lock-down, emergency stop).
    realtime : bool
        The interface ran at the wall-clock rate (``wall`` and ``busy`` are then timing;
        in simulated time they only say how fast the twin integrated).
    """

    cylinders: tuple
    t: np.ndarray
    tick: np.ndarray
    y: np.ndarray
    y_used: np.ndarray
    r: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    fresh: np.ndarray
    glitch: np.ndarray
    timing_violation: np.ndarray
    watchdog_trip: np.ndarray
    lockdown: np.ndarray
    estop: np.ndarray
    rejected: np.ndarray
    wall: np.ndarray
    busy: np.ndarray
    faults: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    realtime: bool = False

    def trimmed(self, n: int) -> "RunLog":
        """The first ``n`` samples (an emergency stop ends a run early)."""
        kw = {name: getattr(self, name) for name in self.__dataclass_fields__}
        for name, value in kw.items():
            if isinstance(value, np.ndarray):
                kw[name] = value[:n]
        return RunLog(**kw)


def _sleep_until(deadline: float) -> None:
    while (remaining := deadline - time.perf_counter()) > 0.0:
        time.sleep(remaining)


def _first_measurement(interface: PlatformInterface) -> Measurement:
    """Real time: wait for a sample in which every cylinder's position arrived (just now)."""
    give_up = time.perf_counter() + FIRST_MEASUREMENT_TIMEOUT
    seen = -1
    while True:
        m = interface.read()
        if np.all(np.isfinite(m.strokes)):
            if seen >= 0 and m.tick > seen and m.fresh.all():
                return m
            seen = m.tick
        if time.perf_counter() > give_up:
            missing = [c for c, s in zip(interface.cylinders, m.strokes) if not math.isfinite(s)]
            raise LinkError(f"no position from node(s) {missing} within {FIRST_MEASUREMENT_TIMEOUT} s of arming")
        time.sleep(SAMPLE_TIME / 50)


def run(
    interface: PlatformInterface,
    controller: Controller | None,
    reference: np.ndarray,
    duration: float | None = None,
    stop: Callable[[int, Measurement], bool] | None = None,
    progress: bool = False,
    observe: Callable[[int, RunLog], None] | None = None,
) -> RunLog:
    """Run ``controller`` on ``interface`` along ``reference`` at 100 Hz.

    Parameters
    ----------
    interface : PlatformInterface
        Activated here and deactivated (disarmed) at the end, whatever happens.
    controller : Controller or None
        Gets ``y`` as a float for one cylinder, shape (n,) otherwise, and the preview as
        (P,) for a one-column reference, (P, m) otherwise; returns valve voltage(s), V.
        None: reference-position mode, the nodes' onboard SLMC tracks ``reference``
        (strokes, m; the interface must be in reference mode).
    reference : array_like, shape (N,) or (N, m)
        Reference per 10 ms sample (m for strokes; whatever the controller takes).
    duration : float or None
        Run length, s (at most the reference's); None: the whole reference.
    stop : callable or None
        ``stop(k, measurement) -> bool``; True triggers the emergency stop.
    progress : bool
        Show a tqdm progress bar.
    observe : callable or None
        ``observe(k, log)`` after sample k is written (rows 0..k of ``log`` are filled; the
        live monitor's hook). It runs inside the sample: keep it short on a real-time link.

    Returns
    -------
    RunLog

    Raises
    ------
    ValueError
        For a reference of the wrong shape or too short, or (reference mode) a reference
        outside the stroke.
    LinkError, NodeMissingError
        If the nodes cannot be reached.
    """
    ref = np.asarray(reference, float)
    if ref.ndim not in (1, 2) or ref.shape[0] == 0:
        raise ValueError(f"reference has shape {ref.shape}: expected (N,) or (N, m) with N >= 1")
    flat = ref.ndim == 1
    ref2 = ref[:, None] if flat else ref
    n_samples = ref2.shape[0] if duration is None else int(round(duration / SAMPLE_TIME))
    if not 1 <= n_samples <= ref2.shape[0]:
        raise ValueError(
            f"duration {duration!r} s is {n_samples} samples: must be 1 to {ref2.shape[0]} (the reference's length)"
        )
    n = len(interface.cylinders)
    onboard = controller is None
    if onboard:
        if interface.mode != Mode.REFERENCE:
            raise ValueError("controller=None (onboard SLMC) needs an interface in reference mode")
        if ref2.shape[1] != n:
            raise ValueError(f"reference has {ref2.shape[1]} columns: the onboard mode needs one stroke per cylinder ({n})")
        check_command(Command(reference=ref2[:n_samples]), n, Mode.REFERENCE, interface.params.actuator.stroke)
        preview = 1
    else:
        preview = int(getattr(controller, "preview", 1))
    padded = np.concatenate([ref2, np.repeat(ref2[-1:], preview, axis=0)])

    nan = np.full((n_samples, n), np.nan)
    false = np.zeros((n_samples, n), bool)
    log = RunLog(
        cylinders=interface.cylinders, t=np.full(n_samples, np.nan), tick=np.full(n_samples, -1),
        y=nan.copy(), y_used=nan.copy(), r=ref2[:n_samples].copy(), u=nan.copy(), u_applied=nan.copy(),
        fresh=false.copy(), glitch=false.copy(), timing_violation=false.copy(), watchdog_trip=false.copy(),
        lockdown=false.copy(), estop=false.copy(), rejected=np.zeros(n_samples, bool),
        wall=np.full(n_samples, np.nan), busy=np.full(n_samples, np.nan), realtime=interface.realtime,
    )
    counts: Counter = Counter()
    guards = [GlitchGuard() for _ in range(n)]
    held = np.full(n, np.nan)
    stale = np.zeros(n, int)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, unit="sample", leave=False)
    stopped_at = None
    end = n_samples
    streamed = 0  # reference rows sent in onboard mode
    active = False
    try:
        interface.activate()
        active = True
        if controller is not None:
            controller.reset()
        first = _first_measurement(interface) if interface.realtime else None
        t_next = time.perf_counter() + PHASE
        t0 = None
        was_locked = False
        for k in range(n_samples):
            if interface.realtime:
                if time.perf_counter() > t_next + SAMPLE_TIME:
                    counts["overruns"] += 1
                    t_next = time.perf_counter()
                _sleep_until(t_next)
                t_next += SAMPLE_TIME
            log.wall[k] = time.perf_counter()
            m = first if first is not None else interface.read(GRACE)
            first = None
            if t0 is None and m.tick >= 0:
                t0 = m.t - k * SAMPLE_TIME
            log.t[k] = (t0 if t0 is not None else 0.0) + k * SAMPLE_TIME
            _record(log, k, m)
            if k > 0:
                log.u_applied[k - 1] = [s.valve if s is not None and f else np.nan for s, f in zip(m.status, m.fresh)]
            locked = bool(log.lockdown[k].any())
            if locked != was_locked:
                log.events.append((log.t[k], "lock-down entered" if locked else "lock-down left"))
                counts["lockdowns"] += int(locked)
                was_locked = locked
            if stopped_at is not None:
                if k >= stopped_at + ESTOP_SAMPLES:
                    end = k + 1
                    break
                continue
            if stop is not None and stop(k, m):
                interface.emergency_stop()
                counts["estops"] += 1
                log.events.append((log.t[k], "emergency stop"))
                stopped_at = k
                continue
            for i in range(n):
                y_i = m.strokes[i] if m.fresh[i] else math.nan
                stale[i] = 0 if m.fresh[i] else stale[i] + 1
                if math.isfinite(y_i):
                    used, glitch = guards[i](y_i)
                    log.glitch[k, i] = glitch
                    counts["glitches"] += int(glitch)
                    held[i] = used
            log.y_used[k] = held
            if onboard:
                rows = np.minimum(np.arange(streamed, streamed + 1 + interface.reference_backlog()), len(padded) - 1)
                interface.write(Command(reference=padded[rows]))
                streamed += rows.size
            else:
                u = _controller_output(controller, log, k, held, padded[k : k + preview], flat, n, counts)
                closing = stale > HOLD_SAMPLES
                if closing.any():
                    counts["stale_closed"] += int(closing.sum())
                    u = np.where(closing, VALVE_CLOSED, u)
                log.u[k] = u
                interface.write(Command(valve=u))
            log.busy[k] = time.perf_counter() - log.wall[k]
            if observe is not None:
                observe(k, log)
            if bar is not None:
                bar.update(1)
        if end == n_samples and stopped_at is None:
            if interface.realtime:
                _sleep_until(t_next)
            last = interface.read()
            log.u_applied[end - 1] = [s.valve if s is not None and f else np.nan for s, f in zip(last.status, last.fresh)]
    finally:
        if bar is not None:
            bar.close()
        if active:
            interface.deactivate()
    log = log.trimmed(end) if end < n_samples else log
    faults = Counter(interface.counters)
    faults.update(counts)
    faults["timing_violations"] = int(log.timing_violation.sum())
    faults["watchdog_trips"] = int(log.watchdog_trip.sum())
    faults["rejected"] = int(log.rejected.sum())
    log.faults = dict(sorted(faults.items()))
    return log


def _record(log: RunLog, k: int, m: Measurement) -> None:
    log.tick[k] = m.tick
    log.y[k] = m.strokes
    log.fresh[k] = m.fresh
    for name in ("timing_violation", "watchdog_trip", "lockdown", "estop"):
        getattr(log, name)[k] = m.flag(name) & m.fresh


def _controller_output(controller, log, k, y, preview, flat, n, counts) -> np.ndarray:
    """The controller's valve voltages for sample k, or all closed if they are rejected."""
    closed = np.full(n, VALVE_CLOSED)
    if not np.all(np.isfinite(y)):
        counts["no_measurement"] += 1
        return closed
    r = preview[:, 0] if flat else preview
    try:
        u = controller.step(float(log.t[k]), float(y[0]) if n == 1 else y.copy(), r)
        return check_command(Command(valve=u), n, Mode.VALVE, 0.0).valve
    except (ControllerError, CommandError) as err:
        log.rejected[k] = True
        log.events.append((float(log.t[k]), f"command rejected, valves closed: {err}"))
        return closed
