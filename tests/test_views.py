"""Run records, the monitor page (fig. 4.9) and the animation (fig. 8.6).

Sources: the record must give back exactly what the loop logged; the running RMS is checked
against its definition sample by sample; the animation's joints against (7.13)'s leg lengths
(the inverse kinematics) and the rigid top's sides; the deck against (8.1)'s deck heave; the
animation file against the frame count the command printed.
"""

from __future__ import annotations

import base64
import json
import math
import re

import numpy as np
import pytest
from PIL import Image

from msplab.cli import main
from msplab.hardware.interface import TwinPlatform
from msplab.hardware.logs import LogError, read_run_record, write_run_record
from msplab.hardware.loop import CylinderControllers, run
from msplab.models import kinematics
from msplab.platform import make_controller
from msplab.platform.metrics import running_rms
from msplab.views import animation, monitor

T = np.arange(800) * 0.01
POSE = (kinematics.mid_heave() + 0.15 * np.sin(1.2 * T), 0.05 * np.sin(0.9 * T), 0.04 * np.cos(1.1 * T))
STROKES = np.column_stack(kinematics.inverse(*POSE))


@pytest.fixture(scope="module")
def platform_run():
    bank = CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])
    return run(TwinPlatform("thesis", x0=list(STROKES[0])), bank, STROKES, stop=lambda k, m: k == 700)


@pytest.fixture(scope="module")
def record(platform_run, tmp_path_factory):
    path = tmp_path_factory.mktemp("views") / "run.npz"
    write_run_record(platform_run, path)
    return path


def test_record_gives_back_the_run(platform_run, record):
    back, finished = read_run_record(record)
    assert finished
    for name in platform_run.__dataclass_fields__:
        a, b = getattr(platform_run, name), getattr(back, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
        else:
            assert tuple(a) == tuple(b) if isinstance(a, (list, tuple)) else a == b


def test_a_file_that_is_no_record_is_named(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(LogError, match=r"other\.npz: no 'meta' field"):
        read_run_record(path)
    assert main(["monitor", str(path), "--out", str(tmp_path / "m.png")]) == 2


def test_running_rms_is_its_definition():
    rng = np.random.default_rng(3)
    e = rng.normal(size=(500, 2))
    e[40:47, 0] = np.nan  # samples that never arrived are left out
    got = running_rms(e, 0.25)  # 25 samples
    for k in (0, 10, 24, 45, 60, 499):
        for c in range(2):
            w = e[max(0, k - 24): k + 1, c]
            w = w[np.isfinite(w)]
            assert got[k, c] == pytest.approx(math.sqrt(np.mean(w * w)), rel=1e-12)
    with pytest.raises(ValueError, match="under one sample"):
        running_rms(e, 0.001)


def test_monitor_png_and_html(platform_run, record, tmp_path, capsys):
    png, page = tmp_path / "m.png", tmp_path / "m.html"
    assert main(["monitor", str(record), "--out", str(png)]) == 0
    with Image.open(png) as im:
        im.verify()
        assert im.format == "PNG"
    assert main(["monitor", str(record), "--out", str(page)]) == 0
    text = page.read_text()
    assert "http-equiv=\"refresh\"" not in text  # a finished run's page stands still
    embedded = base64.b64decode(re.search(r'src="data:image/png;base64,([^"]+)"', text).group(1))
    assert embedded[:8] == b"\x89PNG\r\n\x1a\n"
    assert "emergency stop" in text  # the event list
    # the e-stop row of the event raster is what the nodes reported
    series = monitor.event_series(platform_run)
    np.testing.assert_array_equal(series["estop"], platform_run.estop.any(axis=1))
    assert series["estop"].any() and not series["estop"][:700].any()
    assert not series["overrun"].any()  # simulated time: no overruns to show
    assert main(["monitor", str(record), "--out", str(tmp_path / "m.svg")]) == 2
    assert "writes .png, .html" in capsys.readouterr().err


def test_joints_have_the_leg_lengths_and_a_rigid_top(thesis):
    g = thesis.geometry
    heave, pitch, roll = POSE[0][::50], POSE[1][::50], POSE[2][::50]
    lower, top = animation.joints(heave, pitch, roll, g)
    legs = np.linalg.norm(top - lower[None], axis=2)
    np.testing.assert_allclose(legs, g.p0 + np.column_stack(kinematics.inverse(heave, pitch, roll, g)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(top[:, 1] - top[:, 0], axis=1), 2 * g.L1, atol=1e-12)
    centre = (top[:, 0] + top[:, 1]) / 2
    np.testing.assert_allclose(np.linalg.norm(top[:, 2] - centre, axis=1), g.L3, atol=1e-12)


def test_deck_heave_is_8_1():
    pitch, roll, heave = np.array([0.1, -0.05]), np.array([0.08, 0.2]), np.array([0.3, -0.2])
    corners = animation.deck_corners(heave, pitch, roll)
    x, y = 2.0, 1.0  # the (+x, +y) corner
    expected = heave - x * np.sin(pitch) + y * np.cos(pitch) * np.sin(roll)
    np.testing.assert_allclose(corners[:, 2, 2], expected, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(corners[:, 0] - corners[:, 2], axis=1), math.hypot(4, 2), atol=1e-12)


def test_animation_holds_the_frames_it_printed(record, tmp_path, capsys):
    out = tmp_path / "a.gif"
    assert main(["animate", str(record), "--out", str(out), "--fps", "5", "--start", "1", "--duration", "4", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)["frames"]
    assert printed == 20  # 4 s at 5 fps
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == printed
    assert main(["animate", str(record), "--out", str(tmp_path / "a.avi")]) == 2
    assert main(["animate", str(record), "--out", str(out), "--start", "50"]) == 2


@pytest.mark.realtime
def test_run_with_live_monitor_leaves_the_finished_page(tmp_path, capsys):
    from msplab.platform import ship_io

    ref = tmp_path / "ref.csv"
    ship_io.write_reference(ship_io.PlatformReference(T, *POSE, STROKES), ref)
    page = tmp_path / "live.html"
    assert main(["run", "--reference", str(ref), "--monitor", str(page), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["record"] == str(tmp_path / "live.npz")
    back, finished = read_run_record(result["record"])
    assert finished and len(back.t) == result["samples"] == T.size
    assert "refresh" not in page.read_text() and "800 samples" in page.read_text()
