"""The graphical simulator of thesis fig. 8.6: the ship's deck beside the platform, from a run.

Left, the deck as the reference asks for it: a 4 m x 2 m deck raised by the reference heave
(about the mid heave) and turned by the reference pitch and roll (ship 3-2-1, yaw 0; the
rotation whose third row is (8.1)'s, ``z' = heave - x sin(pitch) + y cos(pitch) sin(roll)``).
Right, the platform as measured: the three cylinders from their lower joints to the top,
and the top triangle, from the strokes through the forward kinematics.

The reference attitude is the forward kinematics of the stroke references (as the run's
scores take it), the measured one that of the strokes the controller used.

Platform drawing (fig. 7.4's constraint planes): the front-view plane is y-z at x = 0 with
cylinders 1 and 2's lower joints at y = -L2 and +L2, the side-view plane x-z at y = 0 with
cylinder 3's at x = L4. With platform angles (roll, pitch), h = h0 + heave,
a = L3 sin(pitch) cos(roll) and b = L3 sin(pitch) sin(roll) (7.7)-(7.8), the top joints are
(0, b - L1 cos(roll), h - L1 sin(roll)), (0, b + L1 cos(roll), h + L1 sin(roll)) and
(L3 cos(pitch), 0, h + a): the distances from them to the lower joints are (7.13)'s leg
lengths, and from the centre (0, b, h) L1, L1 and L3.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from msplab.hardware.firmware import SAMPLE_TIME
from msplab.hardware.logs import hold_last
from msplab.hardware.loop import RunLog
from msplab.models import kinematics
from msplab.models.parameters import PlatformGeometry

FORMATS = {".gif": "pillow", ".mp4": "ffmpeg"}
"""Suffix -> matplotlib animation writer."""
DECK = (4.0, 2.0)
"""Length (x, aft) and width (y) of the deck drawn, m."""


def platform_angles(pitch: np.ndarray, roll: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ship pitch and roll (rad, shape (N,)) -> platform 3-1-2 roll and pitch (rad), (7.11)-(7.12)."""
    p, r = ca.SX.sym("pitch"), ca.SX.sym("roll")
    platform_roll, platform_pitch, _ = kinematics.platform_attitude_sx(p, r)
    f = ca.Function("platform_angles", [p, r], [platform_roll, platform_pitch]).map(np.size(pitch))
    out = f(np.atleast_1d(pitch)[None, :], np.atleast_1d(roll)[None, :])
    return np.asarray(out[0]).ravel(), np.asarray(out[1]).ravel()


def joints(heave, pitch, roll, geometry: PlatformGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Lower and top joints of the three cylinders (module docs), m.

    Parameters
    ----------
    heave, pitch, roll : ndarray, shape (N,)
        Platform heave (m) and ship pitch and roll (rad).
    geometry : PlatformGeometry

    Returns
    -------
    lower : ndarray, shape (3, 3)
        Lower joints, one row per cylinder (x, y, z).
    top : ndarray, shape (N, 3, 3)
        Top joints per sample and cylinder.
    """
    g = geometry
    platform_roll, platform_pitch = platform_angles(pitch, roll)
    h = g.h0 + np.asarray(heave, float)
    a = g.L3 * np.sin(platform_pitch) * np.cos(platform_roll)  # (7.7)
    b = g.L3 * np.sin(platform_pitch) * np.sin(platform_roll)  # (7.8)
    zero = np.zeros_like(h)
    top = np.stack([
        np.column_stack([zero, b - g.L1 * np.cos(platform_roll), h - g.L1 * np.sin(platform_roll)]),
        np.column_stack([zero, b + g.L1 * np.cos(platform_roll), h + g.L1 * np.sin(platform_roll)]),
        np.column_stack([g.L3 * np.cos(platform_pitch), zero, h + a]),
    ], axis=1)
    lower = np.array([[0.0, -g.L2, 0.0], [0.0, g.L2, 0.0], [g.L4, 0.0, 0.0]])
    return lower, top


def deck_corners(heave, pitch, roll, size: tuple[float, float] = DECK) -> np.ndarray:
    """Corners of the deck (module docs), m, shape (N, 4, 3), for heave (m), pitch and roll (rad) of shape (N,)."""
    x, y = size[0] / 2, size[1] / 2
    corners = np.array([[-x, -y, 0.0], [x, -y, 0.0], [x, y, 0.0], [-x, y, 0.0]])
    p, r = np.asarray(pitch, float), np.asarray(roll, float)
    cp, sp, cr, sr = np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    zero = np.zeros_like(p)
    rot = np.stack([  # R = Ry(pitch) Rx(roll), shape (N, 3, 3)
        np.stack([cp, sp * sr, sp * cr], -1),
        np.stack([zero, cr, -sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], axis=1)
    return np.einsum("nij,cj->nci", rot, corners) + np.stack([zero, zero, np.asarray(heave, float)], -1)[:, None, :]


def frame_samples(n: int, fps: float, start: float = 0.0, duration: float | None = None) -> np.ndarray:
    """Indices of the run samples shown, one per frame: every 1/(fps T) samples from ``start`` s.

    Raises
    ------
    ValueError
        If ``fps`` is not in (0, 100] Hz or the window holds no sample.
    """
    if not 0 < fps <= 1 / SAMPLE_TIME:
        raise ValueError(f"fps = {fps!r}: must be in (0, {1 / SAMPLE_TIME:g}] (the log is {1 / SAMPLE_TIME:g} Hz)")
    step = max(1, int(round(1 / (fps * SAMPLE_TIME))))
    first = int(round(start / SAMPLE_TIME))
    last = n if duration is None else min(n, first + int(round(duration / SAMPLE_TIME)))
    if not 0 <= first < last:
        raise ValueError(f"start = {start!r} s, duration = {duration!r} s: the run has {n * SAMPLE_TIME:.2f} s")
    return np.arange(first, last, step)


def animate(run: RunLog, path: str | Path, geometry: PlatformGeometry, fps: float = 10.0, start: float = 0.0,
            duration: float | None = None, dpi: int = 72, progress: bool = False) -> int:
    """Write the animation of a three-cylinder run to ``path`` (``.gif`` or ``.mp4``).

    Parameters
    ----------
    run : RunLog
        A run of cylinders (1, 2, 3).
    path : str or Path
    geometry : PlatformGeometry
    fps : float
        Frames per second of run time (the animation plays in real time).
    start, duration : float
        Window of the run shown, s (duration None: to the end).
    dpi : int
    progress : bool
        Show a tqdm bar over the frames.

    Returns
    -------
    int
        Number of frames written.

    Raises
    ------
    ValueError
        For another suffix, a writer that is not installed, a run that is not the platform's
        three cylinders or has no sample in the window.
    """
    from matplotlib import animation

    from msplab.commands.common import pyplot

    path = Path(path)
    writer_name = FORMATS.get(path.suffix.lower())
    if writer_name is None:
        raise ValueError(f"{path}: the animation is written as {', '.join(FORMATS)}, not {path.suffix or 'no suffix'!r}")
    if not animation.writers.is_available(writer_name):
        raise ValueError(f"{path}: matplotlib's {writer_name!r} writer is not available here; write a .gif")
    if tuple(run.cylinders) != (1, 2, 3):
        raise ValueError(f"animation: the run drove cylinders {list(run.cylinders)}; the platform needs (1, 2, 3)")
    n = int(np.isfinite(run.t).sum())
    held = hold_last(run.y_used[:n])
    if not np.all(np.isfinite(held[-1])):
        raise ValueError("animation: the run has no sample with all three strokes")
    first_ok = int(np.argmax(np.all(np.isfinite(held), axis=1)))
    idx = frame_samples(n, fps, start, duration)
    idx = idx[idx >= first_ok]
    if idx.size == 0:
        raise ValueError(f"animation: no sample with all three strokes from {start:g} s on")
    shown = kinematics.forward(*held[idx].T, geometry=geometry)
    wanted = kinematics.forward(*np.asarray(run.r[idx, :3], float).T, geometry=geometry)
    mid = kinematics.mid_heave(geometry)
    deck = deck_corners(wanted.heave - mid, wanted.pitch, wanted.roll)
    lower, top = joints(shown.heave, shown.pitch, shown.roll, geometry)

    plt = pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(9, 4.5))
    ax_deck = fig.add_subplot(1, 2, 1, projection="3d")
    ax_plat = fig.add_subplot(1, 2, 2, projection="3d")
    ax_deck.set(xlim=(-2.5, 2.5), ylim=(-2.5, 2.5), zlim=(-1.0, 1.0), xlabel="x aft (m)", ylabel="y stbd (m)",
                zlabel="heave (m)", title="ship's deck (reference)")
    ax_plat.set(xlim=(-1.0, 1.6), ylim=(-1.3, 1.3), zlim=(0.0, 3.0), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)",
                title="platform (measured)")
    deck_poly = Poly3DCollection([deck[0]], facecolor="C0", edgecolor="k", alpha=0.6)
    ax_deck.add_collection3d(deck_poly)
    legs = [ax_plat.plot(*np.column_stack([lower[i], top[0, i]]), lw=4, c=f"C{i}", label=f"cylinder {i + 1}")[0]
            for i in range(3)]
    top_poly = Poly3DCollection([top[0]], facecolor="0.6", edgecolor="k", alpha=0.7)
    ax_plat.add_collection3d(top_poly)
    for ax, ticks in ((ax_deck, ((-2, 0, 2), (-2, 0, 2), (-1, 0, 1))), (ax_plat, ((-1, 0, 1), (-1, 0, 1), (0, 1, 2, 3)))):
        ax.set(xticks=ticks[0], yticks=ticks[1], zticks=ticks[2])  # few ticks: text is most of a frame's cost
    ax_plat.legend(fontsize=7, loc="upper left")
    clock = fig.text(0.5, 0.02, "", ha="center")
    t0 = run.t[0]

    def draw(i: int):
        deck_poly.set_verts([deck[i]])
        for c, leg in enumerate(legs):
            leg.set_data_3d(*np.column_stack([lower[c], top[i, c]]))
        top_poly.set_verts([top[i]])
        clock.set_text(
            f"t = {run.t[idx[i]] - t0:6.2f} s   reference heave {1e3 * (wanted.heave[i] - mid):+6.0f} mm, "
            f"pitch {np.degrees(wanted.pitch[i]):+5.1f}, roll {np.degrees(wanted.roll[i]):+5.1f} deg   "
            f"shown {1e3 * (shown.heave[i] - mid):+6.0f} mm, {np.degrees(shown.pitch[i]):+5.1f}, "
            f"{np.degrees(shown.roll[i]):+5.1f} deg"
        )

    # frames drawn once each into the writer (FuncAnimation.save draws every frame twice on Agg)
    writer = animation.writers[writer_name](fps=fps)
    frames = range(idx.size)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, unit="frame", leave=False)
    try:
        with writer.saving(fig, str(path), dpi):
            for i in frames:
                draw(i)
                writer.grab_frame()
    finally:
        plt.close(fig)
    return int(idx.size)
