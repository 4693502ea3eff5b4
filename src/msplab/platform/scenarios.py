"""The thesis's closed-loop experiments as named scenarios on the nonlinear digital twin.

Single actuator (chapter 6; positions from the retracted end, mid-stroke 0.6 m):

=================  ====================================================================
``step``           0.1 m and 0.3 m steps up and down about mid-stroke (fig. 6.5), 16 s
``sine-W``         0.6 + 0.3 sin(W t) m, W = 0.5, 1.2, 2.0 rad/s, 30 s (figs. 6.6-6.9)
``sine-ramp-W``    amplitude rising linearly from 0 to 0.4 m over 60 s (figs. 6.11-6.13)
``mass-10kg``      ``sine-1.2`` with a 10 kg load mass (``mass_load = 10``, fig. 6.14)
``stroke-limit``   0.6 + 0.6 sin(1.2 t) m, 20 s: the reference reaches both end stops, so a
                   controller that keeps the stroke margin must leave it (not the thesis's)
``ship-heave``     mid-stroke + ship heave, 120 s (fig. 6.15)
=================  ====================================================================

Platform (chapter 7.2, three actuators on the shared supply line, heave about the mid
heave of :func:`msplab.models.kinematics.mid_heave`):

=====================  ================================================================
``platform-steps``     heave +0.1 m, pitch +5 deg, roll +5 deg steps, one after the other
                       (figs. 7.9-7.11), 19 s
``platform-sine-1.2``  heave 0.15 m, pitch 5 deg, roll 5 deg at 1.2 rad/s together,
                       phases 0, 120, 240 deg (figs. 7.12-7.14 ran them one at a time), 30 s
``platform-ship``      ship heave, pitch and roll, 120 s (figs. 8.7-8.9)
=====================  ================================================================

Ship motion: the thesis's IMT corvette record is not public. The references are a
synthetic corvette record (:func:`msplab.platform.ship_synth.synthesise`, "rough" sea,
seed 1) through the thesis's processing of fig. 8.3 (:func:`msplab.platform.ship_pipeline.prepare`):
heave filtered into the platform's 1 m range about its mid heave, pitch and roll as the
ship moved. See :func:`ship_reference`.

Platform cylinders: Table 7.1's per-cylinder offsets were tuned to three real cylinders
that differed. The twin's cylinders are the parameter set's actuator with its valve dead
band moved so that its offsets are Table 7.1's (:func:`msplab.twin.cylinder_actuators`); otherwise
cylinders 1 and 2's controllers would open inside the twin's dead band or overshoot it.

Metrics are taken from ``skip`` seconds on (the start-up transient from rest is not
tracking); the reference delay is searched over 0-1 s (:mod:`msplab.platform.metrics`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from msplab import twin
from msplab.models import kinematics
from msplab.models.parameters import Parameters, resolve
from msplab.platform import metrics
from msplab.platform.controller import make_controller
from msplab.platform.loop import LoopResult, run
from msplab.platform.platform_controller import PlatformController

DT = twin.SAMPLE_TIME
"""Sample period, s."""

MAX_DELAY = 1.0
"""Largest reference delay the aligned metrics search, s."""

STEP_BAND = 0.05
"""Settling band of the step metrics, fraction of the step size (at least two encoder counts)."""

SHIP_SEA = "rough"
"""Sea state of the synthetic ship record (:data:`msplab.platform.ship_synth.SEA_STATES`;
the thesis's corvette data are from "relatively rough sea conditions", Table 2.1)."""
SHIP_SEED = 1
"""Seed of the synthetic ship record."""
SHIP_FILTER_MARGIN = 60.0
"""Extra record length synthesised for what the pipeline's filters trim at both ends, s."""
SHIP_MIN_RECORD = 300.0
"""Shortest record synthesised, s: the pipeline fits its high-pass to the heave statistics
of the whole record, so short scenario runs take the start of the same 300 s reference."""


_CHANNELS = itertools.count()
"""Numbers for the virtual-bus channels of ``backend="can"`` runs (one bus per run)."""


class ScenarioError(ValueError):
    """An unknown scenario or an option it does not take."""


@dataclass(frozen=True)
class Scenario:
    """One named closed-loop experiment.

    Attributes
    ----------
    name : str
        What ``msplab scenario NAME`` takes.
    description : str
        One line, with the thesis figure it reproduces.
    kind : str
        ``"single"`` (one actuator, reference in m) or ``"platform"`` (reference columns
        heave m, pitch rad, roll rad).
    duration : float
        Default length, s.
    reference : callable
        ``reference(t, params) -> array`` of shape (N,) (single) or (N, 3) (platform).
    skip : float
        Metrics start this long after t = 0, s.
    mass_load : float
        Load mass added to every actuator, kg.
    steps : bool
        The reference is piecewise constant: report overshoot and settling per step.
    """

    name: str
    description: str
    kind: str
    duration: float
    reference: Callable[[np.ndarray, Parameters], np.ndarray]
    skip: float = 3.0
    mass_load: float = 0.0
    steps: bool = False


def _mid(params: Parameters) -> float:
    return 0.5 * params.actuator.stroke


def _steps(t: np.ndarray, times: list[float], levels: list[float], start: float) -> np.ndarray:
    """Piecewise-constant signal: ``start`` until ``times[0]``, then ``levels[i]`` from ``times[i]``."""
    out = np.full(t.shape, start)
    for when, level in zip(times, levels):
        out[t >= when - 1e-9] = level
    return out


def _sine(omega: float, amplitude: float = 0.3) -> Callable[[np.ndarray, Parameters], np.ndarray]:
    return lambda t, p: _mid(p) + amplitude * np.sin(omega * t)


def _sine_ramp(omega: float, amplitude: float = 0.4, ramp: float = 60.0):
    return lambda t, p: _mid(p) + amplitude * np.minimum(t / ramp, 1.0) * np.sin(omega * t)


def _single_steps(t: np.ndarray, p: Parameters) -> np.ndarray:
    m = _mid(p)
    return _steps(t, [1.0, 4.0, 7.0, 10.0, 13.0], [m + 0.1, m - 0.1, m, m + 0.3, m], m)


def ship_reference(t: np.ndarray, geometry=None) -> np.ndarray:
    """Platform reference (heave m, pitch rad, roll rad), shape (N, 3), of a synthetic ship.

    A corvette in a :data:`SHIP_SEA` sea (seed :data:`SHIP_SEED`, heave quantised like the
    thesis's INS) from :func:`msplab.platform.ship_synth.synthesise`, processed as fig. 8.3
    by :func:`msplab.platform.ship_pipeline.prepare` (record point -> flight deck, LPF and
    linear-phase HPF, +-2 sigma of heave in the 1 m range, pitch and roll delayed by the
    filters' group delay) with the platform controller's stroke margin; the first N samples.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times from 0 at 100 Hz, s.
    geometry : PlatformGeometry, optional
        Table B.3 (default: the thesis preset).

    Returns
    -------
    ndarray, shape (N, 3)
    """
    from msplab.platform import ship_pipeline, ship_synth

    hs, tp = ship_synth.SEA_STATES[SHIP_SEA]
    length = max(float(t[-1]) + SHIP_FILTER_MARGIN, SHIP_MIN_RECORD)
    motion = ship_synth.synthesise(hs, tp, length, seed=SHIP_SEED, quantise=True)
    ref = ship_pipeline.prepare(motion, ship_pipeline.PipelineSettings(), geometry).reference
    if ref.time.size < t.size:
        raise ScenarioError(
            f"ship reference: the pipeline left {ref.time.size} samples, {t.size} needed; raise "
            f"SHIP_FILTER_MARGIN ({SHIP_FILTER_MARGIN:g} s)"
        )
    return np.column_stack([ref.heave, ref.pitch, ref.roll])[: t.size]


def _ship_heave(t: np.ndarray, p: Parameters) -> np.ndarray:
    return _mid(p) + ship_reference(t, p.geometry)[:, 0] - kinematics.mid_heave(p.geometry)


def _platform_steps(t: np.ndarray, p: Parameters) -> np.ndarray:
    h = kinematics.mid_heave(p.geometry)
    five = math.radians(5.0)
    return np.column_stack([
        _steps(t, [1.0, 4.0], [h + 0.1, h], h),
        _steps(t, [7.0, 10.0], [five, 0.0], 0.0),
        _steps(t, [13.0, 16.0], [five, 0.0], 0.0),
    ])


def _platform_sine(omega: float):
    def reference(t: np.ndarray, p: Parameters) -> np.ndarray:
        five = math.radians(5.0)
        return np.column_stack([
            kinematics.mid_heave(p.geometry) + 0.15 * np.sin(omega * t),
            five * np.sin(omega * t + 2 * math.pi / 3),
            five * np.sin(omega * t + 4 * math.pi / 3),
        ])

    return reference


def _platform_ship(t: np.ndarray, p: Parameters) -> np.ndarray:
    return ship_reference(t, p.geometry)


def _catalogue() -> dict[str, Scenario]:
    out = [
        Scenario("step", "0.1 m and 0.3 m steps about mid-stroke (fig. 6.5)", "single", 16.0,
                 _single_steps, skip=0.0, steps=True),
    ]
    for w in (0.5, 1.2, 2.0):
        out.append(Scenario(f"sine-{w}", f"0.3 m sine at {w} rad/s about mid-stroke (figs. 6.6-6.9)",
                            "single", 30.0, _sine(w)))
    for w, fig in ((0.5, "6.11"), (1.2, "6.12"), (2.0, "6.13")):
        out.append(Scenario(f"sine-ramp-{w}", f"sine at {w} rad/s, amplitude 0 -> 0.4 m over 60 s (fig. {fig})",
                            "single", 60.0, _sine_ramp(w)))
    out += [
        Scenario("mass-10kg", "sine-1.2 with a 10 kg load mass (fig. 6.14)", "single", 30.0, _sine(1.2),
                 mass_load=10.0),
        Scenario("stroke-limit", "0.6 m sine at 1.2 rad/s about mid-stroke: runs into the stroke margin at both ends",
                 "single", 20.0, _sine(1.2, amplitude=0.6)),
        Scenario("ship-heave", "synthetic rough-sea ship heave (fig. 8.3 processing) about mid-stroke (fig. 6.15)", "single", 120.0, _ship_heave),
        Scenario("platform-steps", "heave 0.1 m, pitch 5 deg, roll 5 deg steps (figs. 7.9-7.11)", "platform",
                 19.0, _platform_steps, skip=0.0, steps=True),
        Scenario("platform-sine-1.2", "heave 0.15 m, pitch and roll 5 deg at 1.2 rad/s (figs. 7.12-7.14)",
                 "platform", 30.0, _platform_sine(1.2)),
        Scenario("platform-ship", "synthetic rough-sea ship heave, pitch, roll on the platform (figs. 8.7-8.9)", "platform",
                 120.0, _platform_ship),
    ]
    return {s.name: s for s in out}


SCENARIOS: dict[str, Scenario] = _catalogue()
"""Every named scenario, by name."""


def scenario_names() -> list[str]:
    """Names of the scenarios, in catalogue order."""
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; :class:`ScenarioError` lists the allowed names."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; allowed: {', '.join(SCENARIOS)}") from None


@dataclass
class ScenarioResult:
    """A scenario run and what it scored.

    Attributes
    ----------
    scenario : Scenario
    loop : LoopResult
        The samples (reference, measurements, valve commands).
    axes : dict
        Per axis name: the measured output and the reference, shape (N,) each, in the
        axis's units (m; rad for pitch and roll), as ``(output, reference)``.
    summary : dict
        JSON-ready metrics (see :func:`run_scenario`).
    """

    scenario: Scenario
    loop: LoopResult
    axes: dict[str, tuple[np.ndarray, np.ndarray]]
    summary: dict[str, Any] = field(default_factory=dict)


ANGLE_AXES = ("pitch", "roll")
"""Axes reported in degrees."""
STROKE_AXES = ("p1", "p2", "p3")
"""The platform's stroke axes (and valve names), cylinders 1, 2, 3."""


def axis_summary(name: str, y: np.ndarray, r: np.ndarray, start: int) -> dict[str, float]:
    """JSON metrics of one axis from sample ``start`` on: mm for strokes and heave, degrees
    for ``pitch`` and ``roll`` (``y``, ``r`` in m or rad, shape (N,))."""
    angle = name in ANGLE_AXES
    m = metrics.axis_metrics(y, r, DT, start, MAX_DELAY, scale=180.0 / math.pi if angle else 1e3)
    unit = "deg" if angle else "mm"
    return {
        f"rms_{unit}": m.rms,
        f"rms_aligned_{unit}": m.rms_aligned,
        "delay_s": m.delay,
        f"peak_{unit}": m.peak,
        f"peak_aligned_{unit}": m.peak_aligned,
    }


def _valve_summary(u: np.ndarray, start: int) -> dict[str, float]:
    a = metrics.valve_activity(u[start:], DT)
    return {
        "reversals_per_s": a.reversals_per_s,
        "chatter_s": a.chatter_time,
        "chatter_fraction": a.chatter_fraction,
        "closed_fraction": a.closed_fraction,
    }


BACKENDS = ("loop", "twin", "can")
"""How :func:`run_scenario` runs: ``"loop"`` the in-process loop of :mod:`msplab.platform.loop`
on the twin; ``"twin"`` the hardware loop (:mod:`msplab.hardware.loop`) over
:class:`~msplab.hardware.interface.TwinPlatform` (the nodes' firmware, DAC and status bits,
in-process); ``"can"`` the hardware loop over :class:`~msplab.hardware.can_platform.CanPlatform`
on a python-can ``virtual`` bus to the twin node, in lockstep: what would run on the rig."""


def _fallbacks(ctrl: Any) -> dict[str, int]:
    """Samples a controller (or the platform's three) fell back, by reason (empty for the SLMC)."""
    inner = getattr(ctrl, "cylinders", None) or getattr(ctrl, "controllers", None) or (ctrl,)
    total: dict[str, int] = {}
    for c in inner:
        for reason, count in getattr(c, "fallbacks", {}).items():
            total[reason] = total.get(reason, 0) + int(count)
    return total


def _margin_violation(y: np.ndarray, stroke: float) -> float:
    """How far (mm) the measured strokes ``y`` went past the stroke margin band, 0 if never."""
    lo, hi = kinematics.STROKE_MARGIN, stroke - kinematics.STROKE_MARGIN
    return 1e3 * max(0.0, float(lo - np.min(y)), float(np.max(y) - hi))


def _hardware_loop(
    backend: str, ctrl: Any, plant_params: Parameters, ref: np.ndarray, x0, single: bool, progress: bool,
    twin_options: dict[str, Any],
) -> LoopResult:
    """Run ``ctrl`` through the hardware loop on the twin (``backend`` "twin" or "can")."""
    from msplab.hardware import loop as hardware_loop
    from msplab.hardware.interface import TwinPlatform

    rig = dict(rig_cylinders=1, cylinders=(1,)) if single else {}
    node = None
    if backend == "twin":
        interface = TwinPlatform(plant_params, x0=x0, **rig, **twin_options)
    else:
        from msplab.hardware.can_platform import BusConfig, CanPlatform
        from msplab.hardware.firmware import TwinRig
        from msplab.hardware.node import TwinNode

        config = BusConfig("virtual", f"msplab-scenario-{next(_CHANNELS)}")
        node = TwinNode(config, TwinRig(plant_params, 1 if single else 3, x0=x0, **twin_options), clock="lockstep").start()
        interface = CanPlatform(config, plant_params, cylinders=(1,) if single else (1, 2, 3), lockstep=True)
    try:
        log = hardware_loop.run(interface, ctrl, ref, progress=progress)
    finally:
        interface.close()
        if node is not None:
            node.stop()
    if log.faults.get("rejected") or log.faults.get("stale_closed"):
        raise ScenarioError(f"hardware loop on the {backend} backend: faults {log.faults}")
    u = np.where(np.isfinite(log.u_applied), log.u_applied, log.u)
    return LoopResult(log.t - log.t[0], log.r, log.y_used, np.full_like(log.y_used, np.nan), u)


def run_scenario(
    scenario: str | Scenario,
    controller: str = "slmc",
    params: Parameters | str | None = None,
    duration: float | None = None,
    progress: bool = False,
    plant_params: Parameters | str | None = None,
    backend: str = "loop",
    twin_options: dict[str, Any] | None = None,
    **controller_options: Any,
) -> ScenarioResult:
    """Run a scenario closed loop on the nonlinear twin and score it.

    Parameters
    ----------
    scenario : str or Scenario
        A name from :func:`scenario_names` or a Scenario.
    controller : str
        Actuator controller name (:func:`msplab.platform.controller_names`); the platform
        scenarios put one per cylinder behind :class:`PlatformController`.
    params : Parameters, str or None
        Parameter set the controller is designed from (None: ``"thesis"``).
    duration : float or None
        Length in s (None: the scenario's); must exceed the metrics' ``skip`` plus 1 s.
    progress : bool
        Show a progress bar.
    plant_params : Parameters, str or None
        Parameter set of the twin the controller runs on (None: ``params``): a controller
        designed on one set and run on another.
    backend : str
        :data:`BACKENDS`: ``"loop"`` (default), ``"twin"`` or ``"can"`` (through the
        hardware interface, as on the rig).
    twin_options : dict or None
        Passed to the twin (:class:`msplab.twin.Twin`: ``noise_std``, ``seed``, ``frame_loss``).
    **controller_options
        Passed to the controller (e.g. ``friction_function=False``).

    Returns
    -------
    ScenarioResult
        ``summary`` holds ``scenario``, ``controller``, ``params``, ``plant_params``,
        ``backend``, ``duration_s``, ``window_s`` (metrics window), ``axes`` (per axis
        ``rms_mm``, ``rms_aligned_mm``, ``delay_s``, ``peak_mm``, ``peak_aligned_mm``, or
        ``*_deg`` for pitch and roll), ``valves`` (per valve reversals per second, chatter
        time and fractions), ``fallbacks`` (samples whose command came from a controller's
        fallback, by reason), ``margin_violation_mm`` (how far the measured strokes went past
        :data:`~msplab.models.kinematics.STROKE_MARGIN`), for platform runs ``lockdowns``, and for step scenarios
        ``steps`` (overshoot, settling).
    """
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if backend not in BACKENDS:
        raise ScenarioError(f"backend {backend!r}: allowed {', '.join(BACKENDS)}")
    params = resolve(params)
    plant = params if plant_params is None else resolve(plant_params)
    twin_options = dict(twin_options or {})
    duration = sc.duration if duration is None else duration
    if not (math.isfinite(duration) and duration >= sc.skip + MAX_DELAY + 1.0):
        raise ScenarioError(
            f"scenario {sc.name}: duration = {duration!r} s must be at least {sc.skip + MAX_DELAY + 1.0:g} s "
            f"(metrics skip {sc.skip:g} s plus the {MAX_DELAY:g} s delay search plus 1 s)"
        )
    if sc.mass_load:
        plant = replace(plant, actuator=replace(plant.actuator, mass_load=plant.actuator.mass_load + sc.mass_load))
    t = np.arange(int(round(duration / DT))) * DT
    ref = np.asarray(sc.reference(t, params), float)
    start = int(round(sc.skip / DT))
    single = sc.kind == "single"
    if single:
        ctrl = make_controller(controller, params, **controller_options)
        x0: Any = float(ref[0])
    else:
        ctrl = PlatformController.from_params(params, controller, **controller_options)
        strokes = ctrl.stroke_references(ref)
        x0 = strokes[0]
    if backend == "loop":
        plant_twin = twin.single(plant, **twin_options) if single else twin.platform(plant, **twin_options)
        loop = run(ctrl, plant_twin, ref, x0=x0, progress=progress, description=sc.name)
    else:
        loop = _hardware_loop(backend, ctrl, plant, ref, x0, single, progress, twin_options)
    if single:
        axes = {"x": (loop.y[:, 0], ref)}
        valves = {"x": loop.u_valve[:, 0]}
        extra: dict[str, Any] = {}
    else:
        if ctrl.lockdowns:
            raise ScenarioError(
                f"scenario {sc.name}: the platform locked down ({ctrl.lockdowns} times); roll or "
                f"pitch passed {math.degrees(ctrl.lockdown):g} deg, no tracking metrics"
            )
        shown = kinematics.forward(*loop.y.T, geometry=params.geometry)
        axes = {"heave": (shown.heave, ref[:, 0]), "pitch": (shown.pitch, ref[:, 1]), "roll": (shown.roll, ref[:, 2])}
        axes.update({name: (loop.y[:, i], strokes[:, i]) for i, name in enumerate(STROKE_AXES)})
        valves = {name: loop.u_valve[:, i] for i, name in enumerate(STROKE_AXES)}
        extra = {"lockdowns": ctrl.lockdowns}
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "controller": controller,
        "controller_options": controller_options,
        "params": params.name,
        "plant_params": plant.name,
        "backend": backend,
        "duration_s": duration,
        "window_s": [start * DT, duration],
        "axes": {name: axis_summary(name, y, r, start) for name, (y, r) in axes.items()},
        "valves": {name: _valve_summary(u, start) for name, u in valves.items()},
        "fallbacks": _fallbacks(ctrl),
        "margin_violation_mm": _margin_violation(loop.y[start:], params.actuator.stroke),
        **extra,
    }
    if sc.steps:
        breaks = np.flatnonzero(np.any(np.abs(np.diff(ref.reshape(len(t), -1), axis=0)) > 0, axis=1)) + 1
        summary["steps"] = {
            name: [
                {"time_s": s.time, "size": s.size, "overshoot": s.overshoot,
                 "settling_s": None if math.isnan(s.settling_time) else s.settling_time}
                for s in metrics.step_metrics(y, r, DT, STEP_BAND, 2 * twin.ENCODER_STEP, breaks)
            ]
            for name, (y, r) in axes.items()
            if np.ptp(r) > 0
        }
    return ScenarioResult(sc, loop, axes, summary)
