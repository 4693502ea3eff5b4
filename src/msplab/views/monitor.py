"""The monitor page of a run (thesis fig. 4.9): what the operator watches, on one time axis.

Panels, top to bottom (three-cylinder runs; a single cylinder has only its stroke rows):

1. heave, reference and shown (forward kinematics of the stroke references and of the
   strokes measured), mm;
2. pitch and roll, reference and shown, deg;
3. strokes, reference and measured, m;
4. running RMS of each stroke's error over the last :data:`RMS_WINDOW` s, mm
   (:func:`msplab.platform.metrics.running_rms`);
5. valve voltages the nodes reported holding, V;
6. events: lock-down, watchdog trips, timing violations, positions missing, encoder
   glitches held back, commands rejected, emergency stop, and loop overruns (on a real-time
   link, a sample whose read-control-write took longer than the 10 ms period), per sample.

:func:`write_monitor` writes it as a PNG, or as an HTML page with the figure, the scores
(:func:`msplab.hardware.scores.run_metrics`), the fault counts and the event list. A page
of a run still going refreshes itself; :func:`follow` keeps re-rendering it from a live run
record (``msplab run --monitor``).
"""

from __future__ import annotations

import base64
import html
import io
import time
from pathlib import Path

import numpy as np

from msplab.hardware.firmware import SAMPLE_TIME
from msplab.hardware.logs import LogError, hold_last, read_run_record
from msplab.hardware.loop import RunLog
from msplab.hardware.scores import run_metrics, valve_metrics
from msplab.models import kinematics
from msplab.models.parameters import Parameters
from msplab.platform.metrics import running_rms

RMS_WINDOW = 5.0
"""Window of the running RMS, s."""
REFRESH = 2
"""A live page reloads itself this often, s."""
FORMATS = (".png", ".html")
"""Files :func:`write_monitor` writes."""

EVENT_ROWS = (
    ("lock-down", "lockdown"),
    ("watchdog trip", "watchdog_trip"),
    ("timing violation", "timing_violation"),
    ("position missing", "missing"),
    ("glitch held", "glitch"),
    ("rejected", "rejected"),
    ("e-stop", "estop"),
    ("loop overrun", "overrun"),
)
"""(label, what) of the event rows, top to bottom."""


def event_series(run: RunLog) -> dict[str, np.ndarray]:
    """Per event row of :data:`EVENT_ROWS`, a bool array, shape (N,): the event in that sample
    on any cylinder."""
    any_ = {name: getattr(run, name).any(axis=1) for name in ("lockdown", "watchdog_trip", "timing_violation", "glitch", "estop")}
    seen = np.isfinite(run.t)
    return {
        **any_,
        "missing": ~run.fresh.all(axis=1) & seen,
        "rejected": run.rejected.astype(bool),
        "overrun": (np.nan_to_num(run.busy, nan=0.0) > SAMPLE_TIME) & run.realtime,
    }


def monitor_figure(run: RunLog, params: Parameters, title: str = ""):
    """The monitor figure of ``run`` (module docs); a matplotlib Figure (Agg)."""
    from msplab.commands.common import pyplot

    plt = pyplot()
    t = run.t - run.t[0]
    platform = tuple(run.cylinders) == (1, 2, 3)
    rows = ["strokes", "rms", "valves", "events"]
    if platform:
        rows = ["heave", "angles"] + rows
    fig, axes = plt.subplots(len(rows), 1, sharex=True, figsize=(9, 1.9 * len(rows) + 0.6),
                             gridspec_kw={"height_ratios": [1.0] * (len(rows) - 1) + [1.2]})
    ax = dict(zip(rows, axes))
    y = hold_last(run.y_used)
    if platform:
        ok = np.all(np.isfinite(y), axis=1)
        wanted = kinematics.forward(*np.asarray(run.r[:, :3], float).T, geometry=params.geometry)
        try:
            shown = kinematics.forward(*y[ok].T, geometry=params.geometry)
        except kinematics.WorkspaceError as err:  # beyond the lock-down: no attitude to show
            shown = None
            ax["heave"].text(0.01, 0.05, f"attitude not shown: {err}", transform=ax["heave"].transAxes, fontsize=7, c="C3")
        ax["heave"].plot(t, wanted.heave * 1e3, "k--", lw=0.8, label="reference")
        if shown is not None:
            ax["heave"].plot(t[ok], shown.heave * 1e3, lw=1.0, label="shown")
        ax["heave"].set_ylabel("heave (mm)")
        for name, colour in (("pitch", "C0"), ("roll", "C1")):
            ax["angles"].plot(t, np.degrees(getattr(wanted, name)), "--", c=colour, lw=0.8, label=f"{name} reference")
            if shown is not None:
                ax["angles"].plot(t[ok], np.degrees(getattr(shown, name)), c=colour, lw=1.0, label=f"{name} shown")
        ax["angles"].set_ylabel("angle (deg)")
    for i, c in enumerate(run.cylinders):
        ax["strokes"].plot(t, run.r[:, i], "--", c=f"C{i}", lw=0.8, label=f"p{c} reference")
        ax["strokes"].plot(t, run.y[:, i], c=f"C{i}", lw=1.0, label=f"p{c} measured")
        ax["valves"].plot(t, run.u_applied[:, i], c=f"C{i}", lw=0.7, label=f"valve {c}")
    ax["strokes"].set_ylabel("stroke (m)")
    errors = (run.r[:, : len(run.cylinders)] - run.y) * 1e3
    for i, c in enumerate(run.cylinders):
        ax["rms"].plot(t, running_rms(errors[:, i], RMS_WINDOW), c=f"C{i}", lw=1.0, label=f"p{c}")
    ax["rms"].set_ylabel(f"RMS {RMS_WINDOW:g} s (mm)")
    ax["valves"].axhline(5.0, c="k", lw=0.5)
    ax["valves"].set_ylabel("valve (V)")
    series = event_series(run)
    for row, (label, name) in enumerate(EVENT_ROWS):
        hit = series[name]
        ax["events"].plot(t[hit], np.full(int(hit.sum()), -row), "|", ms=8, c="C3")
    ax["events"].set_yticks(-np.arange(len(EVENT_ROWS)), [label for label, _ in EVENT_ROWS], fontsize=7)
    ax["events"].set_ylim(-len(EVENT_ROWS) + 0.5, 0.5)
    for when, _ in run.events:
        for a in axes:
            a.axvline(when - run.t[0], c="C3", lw=0.5, alpha=0.5)
    ax["events"].set_xlabel("time (s)")
    for name in rows[:-1]:
        ax[name].legend(fontsize=6, ncol=3, loc="upper right")
    axes[0].set_title(title or "monitor (thesis fig. 4.9)")
    fig.tight_layout()
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _table(scores: dict) -> str:
    rows = []
    for axis, m in scores.items():
        unit = "deg" if "rms_deg" in m else "mm"
        rows.append(
            f"<tr><td>{axis}</td><td>{m[f'rms_{unit}']:.2f}</td><td>{m[f'rms_aligned_{unit}']:.2f}</td>"
            f"<td>{m['delay_s']:.3f}</td><td>{m[f'peak_{unit}']:.2f}</td><td>{unit}</td></tr>"
        )
    return ("<table><tr><th>axis</th><th>RMS</th><th>RMS aligned</th><th>delay (s)</th><th>peak</th><th>unit</th></tr>"
            + "".join(rows) + "</table>")


def monitor_html(run: RunLog, params: Parameters, title: str, finished: bool, png: bytes) -> str:
    """The monitor page: figure (embedded PNG), scores, valve activity, faults and events."""
    n = int(np.isfinite(run.t).sum())
    try:
        scores = run_metrics(run, params) if n >= 2 else {}
    except kinematics.WorkspaceError:
        scores = {}
    valves = valve_metrics(run) if n >= 2 else {}
    refresh = "" if finished else f'<meta http-equiv="refresh" content="{REFRESH}">'
    state = "finished" if finished else f"running (refreshes every {REFRESH} s)"
    faults = "".join(f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>" for k, v in run.faults.items())
    valve_rows = "".join(
        f"<tr><td>{k}</td><td>{v['reversals']}</td><td>{v['reversals_per_s']:.2f}</td><td>{100 * v['closed_fraction']:.1f}</td></tr>"
        for k, v in valves.items()
    )
    events = "".join(f"<li>{when - run.t[0]:.2f} s: {html.escape(what)}</li>" for when, what in run.events)
    image = base64.b64encode(png).decode("ascii")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">{refresh}<title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:1em}}table{{border-collapse:collapse;margin:0.5em 0}}
td,th{{border:1px solid #999;padding:2px 8px;text-align:right}}img{{max-width:100%}}</style></head>
<body><h1>{html.escape(title)}</h1>
<p>{len(run.cylinders)} cylinder(s) {list(run.cylinders)}, {n} samples ({n * SAMPLE_TIME:.1f} s), {state}.</p>
<img alt="monitor figure" src="data:image/png;base64,{image}">
<h2>Tracking (from 3 s on, delay-aligned as fig. 6.9)</h2>{_table(scores) if scores else "<p>no scores: too few samples, or the platform left the workspace</p>"}
<h2>Valves</h2><table><tr><th>valve</th><th>reversals</th><th>per s</th><th>closed (%)</th></tr>{valve_rows}</table>
<h2>Faults</h2><table>{faults or "<tr><td>none counted yet</td></tr>"}</table>
<h2>Events</h2><ul>{events or "<li>none</li>"}</ul>
</body></html>
"""


def write_monitor(run: RunLog, path: str | Path, params: Parameters, title: str = "", finished: bool = True) -> Path:
    """Write the monitor of ``run`` to ``path`` (``.png`` or ``.html``, :data:`FORMATS`).

    Raises
    ------
    ValueError
        For another suffix, or a run with fewer than 2 samples.
    """
    from msplab.commands.common import pyplot

    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"{path}: the monitor writes {', '.join(FORMATS)}, not {path.suffix or 'no suffix'!r}")
    n = int(np.isfinite(run.t).sum())
    if n < 2:
        raise ValueError(f"monitor: the run has {n} sample(s); need at least 2")
    run = run.trimmed(n)
    title = title or f"msplab monitor: {len(run.cylinders)} cylinder(s)"
    fig = monitor_figure(run, params, title)
    png = _png(fig)
    pyplot().close(fig)
    tmp = path.with_name(path.name + ".part")
    if path.suffix.lower() == ".png":
        tmp.write_bytes(png)
    else:
        tmp.write_text(monitor_html(run, params, title, finished, png))
    tmp.replace(path)
    return path


def follow(record: str | Path, out: str | Path, params: Parameters, interval: float = REFRESH,
           timeout: float = 30.0) -> int:
    """Re-render ``out`` from a live run record whenever it changes, until it is finished.

    Parameters
    ----------
    record : str or Path
        Run record ``msplab run`` keeps writing (:func:`msplab.hardware.logs.write_run_record`).
    out : str or Path
        Monitor file.
    params : Parameters
    interval : float
        Polling period, s; after a render at least twice the render's time (the page is there
        to watch, the run's CPU comes first).
    timeout : float
        Give up after this long without a change to the record, s.

    Returns
    -------
    int
        Number of renders.
    """
    record = Path(record)
    seen, renders, last_change = None, 0, time.monotonic()
    while True:
        stamp = record.stat().st_mtime_ns if record.exists() else None
        pause = interval
        if stamp is not None and stamp != seen:
            seen, last_change = stamp, time.monotonic()
            try:
                run, finished = read_run_record(record)
            except LogError:
                finished = False  # being replaced this instant: next poll
            else:
                if int(np.isfinite(run.t).sum()) >= 2:
                    began = time.monotonic()
                    write_monitor(run, out, params, finished=finished)
                    renders += 1
                    # rendering takes a second or two of CPU: leave the loop at least twice that
                    pause = max(interval, 2.0 * (time.monotonic() - began))
                if finished:
                    return renders
        if time.monotonic() - last_change > timeout:
            return renders
        time.sleep(pause)
