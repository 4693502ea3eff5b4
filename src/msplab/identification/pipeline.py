"""The thesis's identification sequence (5.2) on one log: what the log supports, in order.

1. **offsets** from the ramps in the log (:func:`msplab.identification.openloop.fit_ramps`);
2. **K_v** from its steps (:func:`msplab.identification.steps.fit_steps`), with the ramp
   offsets when stage 1 ran, else with offsets read off the steps;
3. **linear** model (:func:`msplab.identification.linearfit.fit_linear`) started from the
   offsets and K_v of stages 1-2; w_n and zeta, which no earlier stage measures, start from
   each of :data:`LINEAR_STARTS` and the start with the best fit to the fitting data (not the
   held-out part) is kept;
4. **nonlinear** model (:func:`msplab.identification.nonlinear.fit_nonlinear`) with the valve's
   dead band free, started from the linear one (:func:`nonlinear_start`), with up to three
   starts while one fails, under one wall-time budget; the friction law is a choice and the
   supply pressure is given, logged or fitted. Its report adds K_v per direction from the
   fitted model's steady state (:func:`with_steady_kv`), at the given offsets or else at the
   model's own: the steady gain a step log's short holds do not show where the chambers' slow
   mode outlasts them. When the stage is identified, its actuator, those offsets and the mean
   of the two K_v go into the parameter set (w_n and zeta stay the linear stage's).

What a log supports: a ramp log (valve moving away from 5 V in small monotone increments)
gives stage 1; a log that rests at 5 V between holds of one voltage gives stage 2 and, being
a response to a known input, stages 3 and 4 (stage 4 then fits the first two thirds of the
log: the holds are short and 15 s holds 7 steps, on which the LuGre rig of the tests validated
at 73 % against 93 %); any other log (a random input) gives stages 3 and 4. A stage's report
is "not identified" for the reasons of :attr:`msplab.identification.fitting.FitReport.reasons`;
the pipeline is identified when every stage that ran is.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from msplab.identification import linearfit, nonlinear, openloop, steady, steps
from msplab.identification.fitting import FitReport
from msplab.identification.logs import Log, LogError
from msplab.models.parameters import Parameters

LINEAR_STARTS = ((25.0, 0.4), (60.0, 0.3))
"""Start values (w_n rad/s, zeta) of the linear stage."""
NONLINEAR_SECONDS = 15.0
"""Window the nonlinear stage fits, s: the cost grows with it; the rest of the log is held out."""
GENERIC_START = {"Kv": 0.5, "V_hi": 0.5, "V_low": 0.5}
"""Start of the linear stage on a log with neither ramps nor steps (m/(V s), V)."""
RAMP_STEP = 0.01
"""Largest valve change per sample of a ramp, V."""


@dataclass
class PipelineResult:
    """The stages that ran, in order, and the parameter set they make.

    Attributes
    ----------
    stages : list of FitReport
        ``ramp``, ``step``, ``linear``, ``nonlinear`` reports, those the log supported.
    skipped : dict of str to str
        Stages not run and why.
    params : Parameters
        The prior with every identified estimate written in (offsets into ``control``,
        ``linear`` and the log's cylinder in ``cylinders``; K_v, w_n, zeta into ``linear``).
    """

    stages: list[FitReport]
    skipped: dict[str, str] = field(default_factory=dict)
    params: Parameters | None = None

    @property
    def identified(self) -> bool:
        """Every stage that ran is identified (and at least one ran)."""
        return bool(self.stages) and all(r.identified for r in self.stages)

    def to_dict(self) -> dict:
        """JSON form: each stage's report, the skipped stages, and the overall verdict."""
        return {
            "method": "auto",
            "identified": self.identified,
            "reasons": [f"{r.method}: {x}" for r in self.stages for x in r.reasons],
            "stages": [r.to_dict() for r in self.stages],
            "skipped": dict(self.skipped),
        }

    def summary(self) -> str:
        """Each stage's summary, the skipped stages, and a final verdict line."""
        lines = []
        for r in self.stages:
            lines.append(r.summary())
        for name, why in self.skipped.items():
            lines.append(f"{name}: skipped ({why})")
        lines.append("identified" if self.identified else "NOT IDENTIFIED: " + "; ".join(self.to_dict()["reasons"]))
        return "\n".join(lines)


def is_ramp_log(log: Log) -> bool:
    """True when most samples away from 5 V change the valve by a small monotone increment."""
    u = log.u_valve[:, 0]
    du = np.diff(u)
    away = np.abs(u[1:] - 5.0) > 1e-6
    if away.sum() < 100:
        return False
    ramping = (np.abs(du) > 0) & (np.abs(du) <= RAMP_STEP)
    return bool(ramping[away].mean() > 0.8)


def _with_linear(params: Parameters, Kv: float, V_hi: float | None, V_low: float | None, cylinder: int) -> Parameters:
    """``params`` with K_v in ``linear`` and the offsets in ``linear``, ``control`` and ``cylinders[cylinder]``."""
    out = openloop.with_offsets(params, V_hi, V_low)
    out = dataclasses.replace(out, linear=dataclasses.replace(out.linear, Kv=float(Kv)))
    changes = {k: v for k, v in (("V_hi", V_hi), ("V_low", V_low)) if v is not None}
    table = list(out.cylinders)
    table[cylinder] = dataclasses.replace(table[cylinder], **changes)
    return dataclasses.replace(out, cylinders=tuple(table))


def _linear_start(params: Parameters, wn: float, zeta: float) -> Parameters:
    """``params`` whose linear model (5.20)-(5.22) has natural frequency ``wn`` and damping ``zeta``."""
    lin = params.linear
    k = lin.mass * wn**2
    volume_total = 4.0 * lin.kappa * lin.P_supply * lin.area**2 / k
    return dataclasses.replace(
        params, linear=dataclasses.replace(lin, volume_total=volume_total, beta=2.0 * zeta * wn * lin.mass)
    )


def nonlinear_start(params: Parameters, prior: Parameters, linear: dict) -> Parameters:
    """Start of the nonlinear stage from the linear estimates ``linear`` (``Kv`` m/(V s), ``V_hi``,
    ``V_low`` V).

    C_v is the prior's scaled by the fitted K_v over the prior's (the steady speed of a step is
    proportional to the flow area); the dead band places the two metering edges
    ``0.025 / K_v`` V (the opening past an edge that gives the 2.5 cm/s of the offset rule) inside
    the offsets: ``u_overlap = (e_hi + e_low) / 2``, ``u_null = (e_hi - e_low) / 2`` for edges
    ``e = V - 0.025 / K_v``; the edge rounding starts at 0.1 V. Mass, geometry and load stay the
    prior's (what a user knows of the rig).
    """
    Kv = linear["Kv"]
    delta = steps.OFFSET_VELOCITY / Kv
    e_hi, e_low = max(linear["V_hi"] - delta, 0.0), max(linear["V_low"] - delta, 0.0)
    act = params.actuator
    return dataclasses.replace(params, actuator=dataclasses.replace(
        act, Cv=prior.actuator.Cv * Kv / prior.linear.Kv, u_overlap=0.5 * (e_hi + e_low),
        u_null=0.5 * (e_hi - e_low), u_edge=0.1,
    ))


def with_steady_kv(report: FitReport, friction: str, offsets: tuple[float, float] | None = None) -> FitReport:
    """The nonlinear ``report`` with K_v per direction of its fitted model's steady state.

    K_v is the model's (:func:`msplab.identification.steady.steady_kv`: the +-0.5 V steps past
    the offsets) at ``offsets`` (V_hi, V_low V, measured: ramps of the same rig) or, when None,
    at the model's own offsets by the thesis's rule (:func:`msplab.identification.steady.steady_offsets`:
    the valve voltages at which it slides steadily at 2.5 cm/s), which then join the estimates
    as ``V_hi``, ``V_low`` (V). ``Kv_ext``, ``Kv_ret`` (m/(V s)) in the estimates, no standard
    error (NaN), the solve in ``extra["steady_state"]``. Where the model has no such steady
    state, a warning saying why instead. A report without a parameter set is returned as it is.
    """
    if report.params is None:
        return report
    try:
        at = offsets if offsets is not None else steady.steady_offsets(report.params, friction=friction)
        gain = steady.steady_kv(report.params, offsets=at, friction=friction)
    except steady.NoSteadyState as err:
        return dataclasses.replace(report, warnings=[*report.warnings, f"no K_v from the model's steady state: {err}"])
    derived = {"V_hi": gain.V_hi, "V_low": gain.V_low} if offsets is None else {}
    derived |= {"Kv_ext": gain.Kv_ext, "Kv_ret": gain.Kv_ret}
    return dataclasses.replace(
        report,
        estimates={**report.estimates, **derived},
        std={**report.std, **dict.fromkeys(derived, float("nan"))},
        extra={**report.extra, "steady_state": gain.to_dict()},
    )


def identify(
    log: Log,
    params: Parameters,
    stroke: float | None = None,
    cylinder: int = 0,
    nonlinear_budget: float = 120.0,
    run_nonlinear: bool = True,
    friction: str = "stick-slip",
    supply: float | None = None,
    substeps: int = 5,
    offsets: tuple[float, float] | None = None,
    nonlinear_seconds: float | None = NONLINEAR_SECONDS,
) -> PipelineResult:
    """Run the stages ``log`` supports (module docstring) and collect the parameter set.

    Parameters
    ----------
    log : Log
        One cylinder.
    params : Parameters
        Prior: only its fixed physical values (areas, mass, volumes) and fields no stage
        identifies are kept; start values come from earlier stages (and :data:`LINEAR_STARTS`).
    stroke : float or None
        Stroke, m (default the prior's).
    cylinder : int
        0-based platform cylinder the log is of (where the offsets go in ``params.cylinders``).
    nonlinear_budget : float
        Wall-time budget of the nonlinear stage, s.
    run_nonlinear : bool
        Run stage 4 on logs that support it.
    friction : str
        Friction law of stage 4 (:func:`msplab.identification.nonlinear.fit_nonlinear`).
    supply : float or None
        Supply pressure, Pa, if known (else the log's, else fitted by stage 4).
    offsets : (float, float) or None
        (V_hi, V_low), V, from a ramp log of the same rig; used in place of stage 1 when the log
        has no ramps, and where stage 4 reads its model's K_v.
    nonlinear_seconds : float or None
        On a random-input log stage 4 fits the first this many seconds of the log and holds out
        the rest (None: the first two thirds, as the linear stage, and always on a step log).
    substeps : int
        Implicit-Euler steps per 10 ms sample of stage 4 (5 steps as the twin; 2 runs about
        three times faster, at the cost of the friction bias its docstring gives on twin logs).
    """
    stroke = stroke or params.actuator.stroke
    stages, skipped = [], {}
    V_hi, V_low = offsets if offsets is not None else (None, None)
    Kv = None
    out = params
    if is_ramp_log(log):
        ramp = openloop.fit_ramps(log)
        stages.append(ramp)
        V_hi, V_low = ramp.estimates.get("V_hi"), ramp.estimates.get("V_low")
        out = _with_linear(out, out.linear.Kv, V_hi, V_low, cylinder)
        skipped["step"] = skipped["linear"] = skipped["nonlinear"] = "a ramp log: offsets only"
        return PipelineResult(stages, skipped, out)
    skipped["ramp"] = "no ramps in the log" + (f"; offsets given: V_hi {V_hi:g} V, V_low {V_low:g} V" if offsets else "")
    try:
        step = steps.fit_steps(log, V_hi, V_low, stroke)
    except LogError as err:
        skipped["step"] = str(err)
        step = None
    if step is not None:
        stages.append(step)
        Kv = step.estimates["Kv"]
        V_hi = step.estimates.get("V_hi", V_hi)
        V_low = step.estimates.get("V_low", V_low)
        out = _with_linear(out, Kv, V_hi, V_low, cylinder)
    best = None
    for wn, zeta in LINEAR_STARTS:
        start = _linear_start(out, wn, zeta)
        if Kv is None:  # K_v not measured: generic start; offsets given, else generic (never the prior's)
            start = _with_linear(
                start, GENERIC_START["Kv"], V_hi if V_hi is not None else GENERIC_START["V_hi"],
                V_low if V_low is not None else GENERIC_START["V_low"], cylinder,
            )
        report = linearfit.fit_linear(log, start, stroke=stroke)
        report.extra["start"] = {"wn": wn, "zeta": zeta, "Kv": start.linear.Kv, "V_hi": start.linear.V_hi, "V_low": start.linear.V_low}
        if best is None or (report.fit_percent or -np.inf) > (best.fit_percent or -np.inf):
            best = report
    stages.append(best)
    lin = best.estimates
    out = _with_linear(best.params, lin["Kv"], lin["V_hi"], lin["V_low"], cylinder)
    if not run_nonlinear:
        skipped["nonlinear"] = "not asked for"
    else:
        nl = nonlinear.fit_nonlinear(
            log, nonlinear_start(out, params, lin), budget=nonlinear_budget, valve=True,
            friction=friction, supply=supply, fit_mass=False, substeps=substeps, starts=3,
            fit_seconds=nonlinear_seconds if step is None else None,
        )
        nl = with_steady_kv(nl, friction, offsets)
        stages.append(nl)
        if nl.params is not None and nl.identified:
            out = dataclasses.replace(out, actuator=nl.params.actuator)
            if "steady_state" in nl.extra:  # the offsets K_v was read at, given or the model's
                g = nl.extra["steady_state"]
                out = _with_linear(out, 0.5 * (g["Kv_ext"] + g["Kv_ret"]), g["V_hi"], g["V_low"], cylinder)
    out = dataclasses.replace(out, name=f"auto identification of {log.source}")
    return PipelineResult(stages, skipped, out)
