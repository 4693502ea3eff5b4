"""How well a hardware run tracked: per stroke and per heave/pitch/roll, and how busy the valves were.

One scoring for ``msplab run``, the monitor page and the demo's side-by-side table.
"""

from __future__ import annotations

import numpy as np

from msplab.hardware.firmware import SAMPLE_TIME
from msplab.hardware.logs import platform_log
from msplab.hardware.loop import RunLog
from msplab.models import kinematics
from msplab.models.parameters import Parameters
from msplab.platform import metrics
from msplab.platform.scenarios import MAX_DELAY, axis_summary


def _start(n: int, skip: float) -> int:
    """First scored sample: ``skip`` s in when the run is long enough for it plus the delay search."""
    return int(round(skip / SAMPLE_TIME)) if n * SAMPLE_TIME >= skip + MAX_DELAY + 1.0 else 0


def run_metrics(log: RunLog, params: Parameters, buffer: float = 0.0, skip: float = 3.0) -> dict:
    """Tracking metrics per stroke, and per heave/pitch/roll when all three cylinders ran.

    The attitude reference is the forward kinematics of the stroke references the platform
    was given (what those strokes show), not a reference file's own heave/pitch/roll
    columns, which nothing forces to agree with its strokes.

    Parameters
    ----------
    log : RunLog
    params : Parameters
        For the geometry (Table B.3).
    buffer : float
        Reference buffer the run used, s: the platform ran this much behind the reference,
        which is delayed by as much before scoring.
    skip : float
        Seconds at the start left out (the move from where the platform stood to the
        reference's start is not tracking), when the run is long enough.

    Returns
    -------
    dict
        Per axis (``p1``.. and ``heave``, ``pitch``, ``roll``): ``rms_mm``,
        ``rms_aligned_mm``, ``delay_s``, ``peak_mm``, ``peak_aligned_mm`` (``*_deg`` for
        pitch and roll), as :func:`msplab.platform.scenarios.axis_summary`.
    """
    lag = int(round(buffer / SAMPLE_TIME))
    y = platform_log(log)[0].x
    n = len(y)

    def delayed(r):
        r = np.asarray(r, float)[:n]
        return np.concatenate([np.full(lag, r[0]), r[: n - lag]]) if lag else r

    start = _start(n, skip)
    out = {f"p{c}": axis_summary(f"p{c}", y[:, i], delayed(log.r[-n:, i]), start) for i, c in enumerate(log.cylinders)}
    if tuple(log.cylinders) == (1, 2, 3):
        shown = kinematics.forward(*y.T, geometry=params.geometry)
        wanted = kinematics.forward(*np.asarray(log.r[-n:], float).T, geometry=params.geometry)
        for axis in ("heave", "pitch", "roll"):
            out[axis] = axis_summary(axis, getattr(shown, axis), delayed(getattr(wanted, axis)), start)
    return out


def valve_metrics(log: RunLog, skip: float = 3.0) -> dict:
    """Per valve (``p1``..): reversals per second and the closed share, from the valve the
    nodes reported holding (missing reports carry the last one), over the scored window."""
    u = platform_log(log)[0].u_valve
    start = _start(len(u), skip)
    out = {}
    for i, c in enumerate(log.cylinders):
        a = metrics.valve_activity(u[start:, i], SAMPLE_TIME)
        out[f"p{c}"] = {"reversals": a.reversals, "reversals_per_s": a.reversals_per_s, "closed_fraction": a.closed_fraction}
    return out
