"""The whole job on the digital twin, as ``msplab demo`` runs it (issue 11).

1. References: the R/V Palmer's real motion log (NBP1406, ``$PSXN,23``) and a synthetic
   rough sea, each through the fig. 8.3 pipeline (:func:`references`).
2. Start-up identification (recommendation 9.2) of the three cylinders through the hardware
   interface (:func:`identify`): the ramps give each cylinder's valve offsets, a random
   input its linear model. The prior is the chapter-6 single actuator's offsets for every
   cylinder; the twin's cylinders have Table 7.1's, so identification has something to find.
3. Controllers designed from what was identified (:func:`design`): the SLMC per cylinder
   with the identified offsets and c1 = wn^2, c2 = 2 zeta wn of the cylinder's linear fit
   (the prior's where a fit warned); every other controller of :func:`demo_controllers`
   from the identified parameter set.
4. Each controller on each reference through the hardware interface (:func:`track`),
   scored by :mod:`msplab.hardware.scores`.

Controllers come from one place, :data:`DEMO_CONTROLLERS`; those the controller registry
does not know (the MPC before ``msplab.mpc`` registers it) are left out and said so.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msplab.hardware.interface import TwinPlatform
from msplab.hardware.loop import CylinderControllers, RunLog, run
from msplab.hardware.plant import InterfacePlant
from msplab.hardware.scores import run_metrics, valve_metrics
from msplab.identification import startup
from msplab.models import kinematics
from msplab.models.parameters import Parameters
from msplab.platform import controller_names, make_controller, ship_io, ship_pipeline, ship_synth

DEMO_CONTROLLERS = ("slmc", "mpc")
"""Controllers the demo designs and compares, in table order (those registered)."""
SEA = "rough"
"""Sea state of the synthetic record (:data:`msplab.platform.ship_synth.SEA_STATES`)."""
SEA_SECONDS = 300.0
"""Length of the synthetic record, s."""
SEA_SEED = 7
"""Seed of the synthetic record."""
PALMER = "nbp1406-ship-motion/NBP1406_s330-2014-08-01"
"""The real log, under the shared data folder (Seapath 330, 1 Hz, 624 s)."""


def demo_controllers() -> tuple[str, ...]:
    """:data:`DEMO_CONTROLLERS` that :func:`msplab.platform.controller_names` knows."""
    known = set(controller_names())
    return tuple(name for name in DEMO_CONTROLLERS if name in known)


def data_folder() -> Path | None:
    """The shared data folder beside the checkout (``shared/data`` in a folder above it), or None."""
    for root in Path(__file__).resolve().parents:
        if (root / "shared" / "data" / PALMER).is_file():
            return root / "shared" / "data"
    return None


def references(palmer: Path | None, sea_seconds: float = SEA_SECONDS) -> dict[str, ship_pipeline.Preparation]:
    """The prepared references: ``palmer`` (if the log is given) and ``synthetic``.

    Parameters
    ----------
    palmer : Path or None
        The NBP1406 NMEA log.
    sea_seconds : float
        Length of the synthetic record, s.
    """
    out = {}
    if palmer is not None:
        motion, _ = ship_io.read_nmea(palmer)
        out["palmer"] = ship_pipeline.prepare(motion)
    hs, tp = ship_synth.SEA_STATES[SEA]
    out["synthetic"] = ship_pipeline.prepare(ship_synth.synthesise(hs, tp, sea_seconds, seed=SEA_SEED, quantise=True))
    return out


def prior(params: Parameters) -> Parameters:
    """What is known before start-up: every cylinder with the single actuator's offsets (chapter 6)."""
    c = params.control
    cylinders = tuple(dataclasses.replace(cyl, V_hi=c.V_hi, V_low=c.V_low) for cyl in params.cylinders)
    return dataclasses.replace(params, cylinders=cylinders, name=f"{params.name} prior")


HOME_SECONDS = 4.0
"""How long :func:`home` drives the cylinders back to mid-stroke, s."""


def home(plant: InterfacePlant, params: Parameters, seconds: float = HOME_SECONDS) -> np.ndarray:
    """Drive every cylinder back to mid-stroke with the SLMC (Table 7.1), ``seconds`` s; the strokes then (m).

    Between two cylinders' experiments: one left near an end holds the platform beyond the
    30 degree lock-down, and the nodes then close every valve, the next cylinder's too.
    """
    bank = CylinderControllers([make_controller("slmc", params, cylinder=i) for i in range(plant.n)])
    bank.reset()
    target = np.full((1, plant.n), params.actuator.stroke / 2)
    y = plant.step(np.full(plant.n, 5.0))
    for k in range(int(round(seconds / 0.01))):
        y = plant.step(bank.step(k * 0.01, y, target))
    return y


def identify(params: Parameters, random_seconds: float) -> tuple[Parameters, list[startup.CylinderResult], int]:
    """Start-up identification of the three cylinders through the twin's hardware interface,
    one cylinder at a time from mid-stroke (:func:`home` before each).

    Returns
    -------
    (Parameters, list of CylinderResult, int)
        The identified set, the per-cylinder reports and the samples in which some stroke
        did not arrive.
    """
    plant = InterfacePlant(TwinPlatform(params))
    known, results = prior(params), []
    try:
        for i in range(3):
            home(plant, known)
            known, (result,) = startup.startup(plant, known, cylinders=(i,), random_seconds=random_seconds)
            results.append(result)
    finally:
        plant.close()
    return known, results, plant.stale


def trusted(result: startup.CylinderResult) -> bool:
    """Both of a cylinder's start-up fits came without a warning (everything identified)."""
    return not (result.offsets.warnings or result.linear.warnings)


def design(name: str, identified: Parameters, results: list[startup.CylinderResult]) -> CylinderControllers:
    """The three cylinders' controllers ``name`` from what start-up identified (module docs).

    A cylinder whose fits warned (:func:`trusted`) keeps the prior's linear model (Table B.2)
    for its SLMC; its offsets are the ramps' where they were found, else the prior's.
    """
    controllers = []
    for i, result in enumerate(results):
        options = {}
        if name == "slmc" and trusted(result):
            wn, zeta = result.linear.estimates["wn"], result.linear.estimates["zeta"]
            options = {"c1": wn**2, "c2": 2 * zeta * wn}
        controllers.append(make_controller(name, identified, cylinder=i, **options))
    return CylinderControllers(controllers)


@dataclass
class Tracking:
    """One controller on one reference.

    Attributes
    ----------
    reference, controller : str
    log : RunLog
    metrics : dict or None
        :func:`msplab.hardware.scores.run_metrics`; None if the platform left the workspace
        (beyond the lock-down: no attitude to score).
    valves : dict
        :func:`msplab.hardware.scores.valve_metrics`.
    fallbacks : int or None
        Samples a controller fell back from its own law (its ``fallbacks`` counts by reason,
        summed over reasons and cylinders); None for controllers that have no fallback (the SLMC).
    """

    reference: str
    controller: str
    log: RunLog
    metrics: dict | None
    valves: dict
    fallbacks: int | None

    def row(self) -> dict:
        """The side-by-side table's row (JSON-ready)."""
        nan = {"rms_mm": None, "rms_aligned_mm": None, "peak_mm": None, "rms_deg": None, "rms_aligned_deg": None,
               "peak_deg": None}
        m = self.metrics or {"heave": nan, "pitch": nan, "roll": nan}
        return {
            "reference": self.reference, "controller": self.controller,
            "heave_rms_mm": m["heave"]["rms_mm"], "heave_rms_aligned_mm": m["heave"]["rms_aligned_mm"],
            "pitch_rms_deg": m["pitch"]["rms_deg"], "pitch_rms_aligned_deg": m["pitch"]["rms_aligned_deg"],
            "roll_rms_deg": m["roll"]["rms_deg"], "roll_rms_aligned_deg": m["roll"]["rms_aligned_deg"],
            "heave_peak_mm": m["heave"]["peak_mm"], "pitch_peak_deg": m["pitch"]["peak_deg"],
            "roll_peak_deg": m["roll"]["peak_deg"],
            "valve_reversals": sum(v["reversals"] for v in self.valves.values()),
            "fallbacks": self.fallbacks, "rejected": int(self.log.faults.get("rejected", 0)),
            "lockdowns": int(self.log.faults.get("lockdowns", 0)),
        }


def track(name: str, bank: CylinderControllers, reference: str, strokes: np.ndarray, params: Parameters,
          duration: float, progress: bool = False) -> Tracking:
    """Run ``bank`` on the twin's hardware interface along ``strokes`` (m, (N, 3)) for ``duration`` s."""
    seconds = min(duration, strokes.shape[0] * 0.01)
    log = run(TwinPlatform(params, x0=list(strokes[0])), bank, strokes, seconds, progress=progress)
    counts = [getattr(c, "fallbacks", None) for c in bank.controllers]  # per reason (Counter), or None
    fallbacks = None if all(c is None for c in counts) else int(sum(sum(c.values()) for c in counts if c))
    try:
        scores = run_metrics(log, params)
    except kinematics.WorkspaceError:
        scores = None
    return Tracking(reference, name, log, scores, valve_metrics(log), fallbacks)


TABLE_COLUMNS = (
    ("reference", "{:<10}", "reference"), ("controller", "{:<10}", "controller"),
    ("heave_rms_mm", "{:>7.1f}", "heave RMS"), ("heave_rms_aligned_mm", "{:>7.1f}", "aligned"),
    ("pitch_rms_deg", "{:>7.2f}", "pitch RMS"), ("pitch_rms_aligned_deg", "{:>7.2f}", "aligned"),
    ("roll_rms_deg", "{:>7.2f}", "roll RMS"), ("roll_rms_aligned_deg", "{:>7.2f}", "aligned"),
    ("heave_peak_mm", "{:>7.1f}", "heave peak"), ("pitch_peak_deg", "{:>7.2f}", "pitch peak"),
    ("roll_peak_deg", "{:>7.2f}", "roll peak"), ("valve_reversals", "{:>7d}", "reversals"),
    ("fallbacks", "{:>7}", "fallbacks"), ("rejected", "{:>7d}", "rejected"),
)
"""(row key, format, heading) of the side-by-side table; heave in mm, angles in deg."""


def table(rows: list[dict]) -> str:
    """The side-by-side table as text (units: heave mm, pitch and roll deg)."""
    cells = [[("-" if row[key] is None else fmt.format(row[key])) for key, fmt, _ in TABLE_COLUMNS] for row in rows]
    widths = [max([len(head)] + [len(r[j]) for r in cells]) for j, (_, _, head) in enumerate(TABLE_COLUMNS)]
    lines = ["  ".join(head.rjust(w) for (_, _, head), w in zip(TABLE_COLUMNS, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)
