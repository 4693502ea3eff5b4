"""``msplab demo``: the main job on the digital twin, no hardware needed.

First the thesis's experiments on the twin: the open-loop tests of chapter 5 (the step of
fig. 5.6, the ramps of fig. 5.9, the random +-1 V input of 5.1.4), the SLMC on the
1.2 rad/s sinusoid (figs. 6.6-6.9) and the platform on a ship-motion run (figs. 8.7-8.9),
printed next to the thesis's figures. Then the whole job of :mod:`msplab.job`: ship-motion
references from the R/V Palmer's real log and a synthetic rough sea, start-up
identification of the three cylinders through the hardware interface, the controllers
designed from it, each run through the hardware interface on each reference, and the
side-by-side table; the figures, a monitor page per run and an animation go to ``--out``
with a ``summary.json``. ``--quick`` shortens every run (for the test suite).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from tqdm import tqdm

from msplab import job, twin
from msplab.commands.common import CliError, add_params_options, emit, params_from_args, pyplot, show_progress
from msplab.hardware.logs import write_run_record
from msplab.commands.scenario import plot_result
from msplab.identification import experiments, openloop
from msplab.models.linear import linear_model
from msplab.platform import ship_io
from msplab.platform.scenarios import run_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo``."""
    parser = subparsers.add_parser("demo", help="run the main job on the digital twin")
    parser.add_argument("--out", default="out/demo", help="folder for figures and summary.json")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--quick", action="store_true", help="short runs (about a minute): the test suite's demo")
    parser.add_argument("--data", metavar="DIR", help="shared data folder holding the Palmer log "
                        f"({job.PALMER}; default: ../shared/data beside the checkout)")
    add_params_options(parser)
    parser.set_defaults(func=_demo)


QUICK = {"sine_s": 10.0, "ship_s": 12.0, "random_s": 10.0, "track_s": 30.0, "sea_s": 150.0, "anim_s": 4.0}
"""Lengths (s) of the thesis runs, the identification's random input, the tracking runs, the
synthetic record and the animation with ``--quick``."""
FULL = {"sine_s": 30.0, "ship_s": 60.0, "random_s": 30.0, "track_s": 120.0, "sea_s": job.SEA_SECONDS, "anim_s": 20.0}
"""The same, for the full demo."""
ANIMATION_FPS = 5.0
"""Frames per second of the demo's animation."""


class _Stages:
    """The demo's stages: a tqdm bar on a terminal, and each stage's wall time (s) in ``seconds``."""

    COUNT = 5

    def __init__(self, show: bool) -> None:
        self.bar = tqdm(total=self.COUNT, unit="stage", disable=not show, leave=False)
        self.seconds: dict[str, float] = {}
        self._name, self._start = None, 0.0

    def start(self, name: str) -> None:
        """End the stage in hand and start ``name``."""
        self._end()
        self._name, self._start = name, time.perf_counter()
        self.bar.set_description(name)

    def _end(self) -> None:
        if self._name is not None:
            self.seconds[self._name] = time.perf_counter() - self._start
            self.bar.update()

    def close(self) -> None:
        """End the last stage."""
        self._end()
        self._name = None
        self.bar.close()


def _demo(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lengths = QUICK if args.quick else FULL
    folder = Path(args.data) if args.data else job.data_folder()
    palmer = folder / job.PALMER if folder is not None else None
    if palmer is not None and not palmer.is_file():
        raise CliError(f"--data {args.data}: no {job.PALMER} there")
    stages = _Stages(show_progress(args))
    stages.start("thesis experiments")
    summary, text = _thesis(params, out, lengths)
    summary["job"], lines = _job(params, out, lengths, palmer, stages, show_progress(args))
    stages.close()
    summary["seconds"] = stages.seconds
    lines.append("  wall time: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.seconds.items())
                 + f"; total {sum(stages.seconds.values()):.0f} s")
    summary["figures"] += summary["job"].pop("figures")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for f in summary["figures"]:
        if not Path(f).is_file():
            raise CliError(f"demo: figure {f} was not written")
    emit(args, summary, "\n".join(text + lines + [f"results in {out}/"]))
    return 0


def _thesis(params, out: Path, lengths: dict) -> tuple[dict, list[str]]:
    """The thesis's experiments on the twin (module docs): summary and printed lines."""
    plt = pyplot()
    single = twin.single(params)
    stroke, control = params.actuator.stroke, params.control
    summary: dict = {"params": params.name, "figures": []}

    lin = linear_model(params.linear)
    summary["linear"] = {"k": lin.k, "wn": lin.wn, "zeta": lin.zeta, "Kv": lin.Kv}

    fig, ax = plt.subplots(figsize=(7, 4))
    for u in (0.5, -0.5):
        e = experiments.step(u, 5.0, control.V_hi, control.V_low, stroke)
        r = single.simulate(e.u_valve, e.x0)
        summary[f"Kv_step_{u:+g}V"] = openloop.steady_velocity(r.t, r.y[:, 0], stroke) / u
        ax.plot(r.t, r.xdot[:, 0], label=f"u = {u:+g} V")
    ax.axhline(0.325, ls="--", c="k", lw=0.7, label="thesis 0.325 m/s (5.25)")
    ax.axhline(-0.325, ls="--", c="k", lw=0.7)
    ax.set(xlabel="time (s)", ylabel="velocity (m/s)", title="open-loop step through the friction function (fig. 5.6)")
    ax.legend()
    summary["figures"].append(_save(plt, fig, out / "step.png"))

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for direction, name in (("up", "V_hi"), ("down", "V_low")):
        e = experiments.ramp(0.1, direction, 12.0, stroke)
        r = single.simulate(e.u_valve, e.x0)
        summary[name] = openloop.ramp_offset(e.u_valve, r.y[1:, 0], direction)
        axes[0].plot(r.t, r.x[:, 0], label=f"ramp {direction}")
        axes[1].plot(r.t, r.xdot[:, 0], lw=0.8, label=f"ramp {direction}")
    axes[0].set_ylabel("position (m)")
    axes[1].set(xlabel="time (s)", ylabel="velocity (m/s)")
    axes[0].set_title("slow valve ramps, 0.1 V/s: stick-slip below the offsets (fig. 5.9)")
    axes[0].legend()
    summary["figures"].append(_save(plt, fig, out / "ramp.png"))

    rng = np.random.default_rng(0)
    u_random = np.repeat(5.0 + rng.uniform(-1.0, 1.0, 40), 25)
    r = single.simulate(u_random, 0.6)
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    axes[0].plot(r.t, r.y[:, 0])
    axes[0].set_ylabel("encoder position (m)")
    axes[1].plot(r.t, r.p_A[:, 0] / 1e5, label="p_A")
    axes[1].plot(r.t, r.p_B[:, 0] / 1e5, label="p_B")
    axes[1].set(xlabel="time (s)", ylabel="pressure (bar abs)")
    axes[1].legend()
    axes[0].set_title("random valve input within +-1 V of 5 V (5.1.4)")
    summary["figures"].append(_save(plt, fig, out / "random.png"))

    sine = run_scenario("sine-1.2", "slmc", params, duration=lengths["sine_s"])
    summary["sine-1.2"] = sine.summary["axes"]["x"]
    plot_result(sine, str(out / "sine-1.2.png"))
    summary["figures"].append(str(out / "sine-1.2.png"))
    ship = run_scenario("platform-ship", "slmc", params, duration=lengths["ship_s"])
    summary["platform-ship"] = {k: ship.summary["axes"][k] for k in ("heave", "pitch", "roll")}
    plot_result(ship, str(out / "platform-ship.png"))
    summary["figures"].append(str(out / "platform-ship.png"))

    text = [
        f"digital twin ({params.name})",
        f"  linear model: k = {lin.k:.0f} N/m, wn = {lin.wn:.2f} rad/s, zeta = {lin.zeta:.3f}",
        f"  step u = +0.5 V: Kv = {summary['Kv_step_+0.5V']:.3f} m/(V s)   (thesis 0.65)",
        f"  step u = -0.5 V: Kv = {summary['Kv_step_-0.5V']:.3f} m/(V s)",
        f"  ramp offsets: V_hi = {summary['V_hi']:.3f} V, V_low = {summary['V_low']:.3f} V   (thesis 0.59, 0.78)",
        f"  SLMC, 1.2 rad/s sine: aligned RMS {summary['sine-1.2']['rms_aligned_mm']:.2f} mm, "
        f"lag {summary['sine-1.2']['delay_s'] * 1e3:.0f} ms   (thesis 1.6 mm, 140 ms)",
        "  platform on ship motion, aligned RMS: heave {:.2f} mm, pitch {:.2f} deg, roll {:.2f} deg"
        "   (thesis 5.88 mm, 0.13 deg, 0.12 deg)".format(
            summary["platform-ship"]["heave"]["rms_aligned_mm"],
            summary["platform-ship"]["pitch"]["rms_aligned_deg"],
            summary["platform-ship"]["roll"]["rms_aligned_deg"],
        ),
    ]
    return summary, text


def _job(params, out: Path, lengths: dict, palmer: Path | None, stages, progress: bool) -> tuple[dict, list[str]]:
    """The whole job of :mod:`msplab.job`: summary and printed lines."""
    from msplab.platform import ship_plots
    from msplab.views.animation import animate
    from msplab.views.monitor import write_monitor

    result: dict = {"figures": [], "controllers": list(job.demo_controllers())}
    lines = ["", "the whole job through the hardware interface (twin behind the nodes' firmware):"]
    stages.start("ship-motion references")
    refs = job.references(palmer, lengths["sea_s"])
    if palmer is None:
        lines.append(f"  WARNING: the Palmer log ({job.PALMER}) was not found: synthetic sea only (give --data)")
    result["references"] = {}
    for name, prep in refs.items():
        ship_io.write_reference(prep.reference, out / f"reference-{name}.csv")
        ship_plots.plot_preparation(prep, out / f"ship-{name}.png")
        result["figures"].append(str(out / f"ship-{name}.png"))
        result["references"][name] = prep.summary()
        lines.append(f"  reference {name}: {prep.reference.time[-1]:.0f} s from {prep.motion.source}, high-pass "
                     f"{prep.highpass.pass_edge:.3f} Hz, heave scale {prep.heave_scale:.3f}")
    stages.start("start-up identification")
    identified, results, stale = job.identify(params, lengths["random_s"])
    result["identification"] = []
    for r in results:
        truth = params.cylinders[r.cylinder]
        row = {"cylinder": r.cylinder + 1, "V_hi": identified.cylinders[r.cylinder].V_hi,
               "V_low": identified.cylinders[r.cylinder].V_low, "table_7_1": [truth.V_hi, truth.V_low],
               "linear": r.linear.estimates, "fit_percent": r.linear.fit_percent,
               "warnings": r.offsets.warnings + r.linear.warnings, "trusted": job.trusted(r)}
        result["identification"].append(row)
        lines.append(
            f"  cylinder {row['cylinder']}: V_hi {row['V_hi']:.3f} V, V_low {row['V_low']:.3f} V (twin: Table 7.1 "
            f"{truth.V_hi:.2f}, {truth.V_low:.2f}; prior {params.control.V_hi:.2f}, {params.control.V_low:.2f}); "
            f"Kv {r.linear.estimates['Kv']:.3f} m/(V s), wn {r.linear.estimates['wn']:.1f} rad/s, "
            f"fit {r.linear.fit_percent:.1f}%"
        )
        lines += [f"    WARNING: {w}" for w in row["warnings"]]
        if not job.trusted(r):
            lines.append(f"    WARNING: cylinder {row['cylinder']}'s SLMC keeps the prior's linear model (Table B.2)")
    if stale:
        lines.append(f"  WARNING: {stale} identification samples had a stroke missing")
    missing = [c for c in job.DEMO_CONTROLLERS if c not in result["controllers"]]
    if missing:
        lines.append(f"  not in this build (not registered with make_controller): {', '.join(missing)}")
    stages.start("tracking runs")
    runs = []
    for name in result["controllers"]:
        for ref_name, prep in refs.items():
            bank = job.design(name, identified, results)
            runs.append(job.track(name, bank, ref_name, prep.reference.strokes, params, lengths["track_s"], progress))
    result["table"] = [t.row() for t in runs]
    lines += ["", f"side by side, {lengths['track_s']:g} s of each reference (heave mm, pitch and roll deg; "
              "aligned: after the best constant delay, fig. 6.9):", job.table(result["table"])]
    unsafe = [t for t in runs if t.row()["rejected"] or t.row()["lockdowns"] or t.metrics is None]
    for t in unsafe:
        lines.append(f"  WARNING: {t.controller} on {t.reference}: {t.row()['rejected']} rejected samples, "
                     f"{t.row()['lockdowns']} lock-downs" + (", left the workspace: no scores" if t.metrics is None
                                                            else ": its scores are not tracking alone"))
    stages.start("monitor pages and animation")
    for t in runs:
        stem = f"{t.controller}-{t.reference}"
        write_run_record(t.log, out / f"run-{stem}.npz")
        result["figures"].append(str(write_monitor(t.log, out / f"monitor-{stem}.png", params, title=f"{t.controller} on {t.reference}")))
    first = runs[0]
    page = write_monitor(first.log, out / "monitor.html", params, title=f"{first.controller} on {first.reference}")
    frames = animate(first.log, out / "animation.gif", params.geometry, fps=ANIMATION_FPS,
                     duration=lengths["anim_s"], progress=progress)
    result["monitor_page"], result["animation"] = str(page), {"file": str(out / "animation.gif"), "frames": frames}
    result["figures"].append(str(out / "animation.gif"))
    lines.append(f"  monitor page {page.name}, animation animation.gif ({frames} frames, "
                 f"{first.controller} on {first.reference}), monitor-*.png per run")
    return result, lines


def _save(plt, fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
