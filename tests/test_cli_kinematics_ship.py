"""``msplab kinematics`` and ``msplab ship`` on the command line."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from msplab.cli import main
from msplab.models import kinematics
from msplab.platform import ship_io

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nbp1406-ship-motion"
if not DATA.is_dir():  # the checkout may sit elsewhere; the data set lives in the shared tree
    DATA = Path("/work/shared/data/nbp1406-ship-motion")
NBP = DATA / "NBP1406_seap-2014-08-01"


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_inverse_json_gives_the_strokes(capsys):
    out = _json(capsys, ["kinematics", "inverse", "--heave", "0.6", "--pitch", "5", "--roll", "-3", "--json"])
    expected = kinematics.inverse(0.6, math.radians(5), math.radians(-3))
    assert out["strokes"] == pytest.approx([float(p) for p in expected], abs=1e-12)
    # zero pose: the hand values of Table B.3 (tests/test_kinematics.py)
    out = _json(capsys, ["kinematics", "inverse", "--heave", "0", "--json"])
    assert out["strokes"] == pytest.approx([0.0019615, 0.0019615, 0.0005801], abs=1e-7)


def test_forward_json_round_trips_inverse(capsys):
    strokes = [float(p) for p in kinematics.inverse(0.7, math.radians(-6), math.radians(9))]
    out = _json(capsys, ["kinematics", "forward", "--strokes", *map(repr, strokes), "--json"])
    assert (out["heave"], out["pitch"], out["roll"]) == pytest.approx((0.7, -6.0, 9.0), abs=1e-9)
    # yaw from the rotation algebra (module docs): atan2(sin(pitch) sin(roll), cos(roll))
    assert out["yaw"] == pytest.approx(math.degrees(math.atan2(math.sin(math.radians(-6)) * math.sin(math.radians(9)),
                                                               math.cos(math.radians(9)))), abs=1e-9)
    assert set(out) == {"heave", "pitch", "roll", "yaw", "sway"}


@pytest.mark.parametrize("argv, message", [
    (["kinematics", "inverse", "--heave", "0.6", "--pitch", "40"], r"pitch = 40 deg is above the allowed \[-30, 30\] deg by 10 deg"),
    (["kinematics", "inverse", "--heave", "1.3"], r"sample 0: p1 = .* above the allowed \[0, 1.2\] m"),
    (["kinematics", "forward", "--strokes", "0.6", "0.6", "1.3"], r"p3 = 1.3 m is above .* by 0.1 m"),
    (["kinematics", "forward", "--strokes", "0.6", "abc", "0.6"], r"'abc' is not a number"),
    (["kinematics", "inverse", "--pitch", "3"], r"the following arguments are required: --heave"),
    (["kinematics", "inverse", "--heave", "nan"], r"must be finite"),
    (["ship", "synth", "--duration", "10", "--out", "x.csv"], r"give --sea-state, or both --hs and --tp"),
    (["ship", "synth", "--hs", "-1", "--tp", "8", "--out", "x.csv"], r"must be > 0"),
    (["ship", "prepare", "missing.csv", "--out", "ref.csv"], r"missing.csv: cannot read"),
])
def test_bad_input_exits_2_with_a_message(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert re.search(message, capsys.readouterr().err)


def test_bad_ship_file_names_line_and_column(capsys, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time_s,heave_m,pitch_deg,roll_deg,heading_deg\n0,0,0,0,0\n0.01,nan,0,0,0\n")
    assert main(["ship", "prepare", str(path), "--out", str(tmp_path / "ref.csv")]) == 2
    assert f"{path}, line 3, column 'heave_m': nan is not finite" in capsys.readouterr().err


def test_synth_then_prepare(capsys, tmp_path):
    ship = tmp_path / "ship.csv"
    ref = tmp_path / "ref.csv"
    plot = tmp_path / "prep.png"
    out = _json(capsys, ["ship", "synth", "--sea-state", "rough", "--duration", "300", "--seed", "4",
                         "--quantise", "--out", str(ship), "--json"])
    assert (out["hs_m"], out["tp_s"], out["samples"]) == (3.25, 9.7, 30001)  # SEA_STATES["rough"], 100 Hz
    assert ship_io.read_ship_csv(ship).time.size == 30001
    out = _json(capsys, ["ship", "prepare", str(ship), "--out", str(ref), "--plot", str(plot), "--json"])
    for key in ("heave_scale", "group_delay_s", "limited_share", "stroke_range_m", "beyond_limits"):
        assert key in out
    assert 0 < out["heave_scale"] < 1 and 0.02 < out["limited_share"] < 0.1
    reference = ship_io.read_reference(ref)
    assert reference.time.size == out["samples"]
    lo, hi = zip(*out["stroke_range_m"])
    assert min(lo) >= 0 and max(hi) <= 1.2
    assert plot.stat().st_size > 10_000


def test_two_minute_synth_prepares_and_says_what_it_honours(capsys, tmp_path):
    # issue 11's new-user path: `ship synth --duration 120` then `ship prepare` exited 2
    ship, ref = tmp_path / "ship.csv", tmp_path / "ref.csv"
    _json(capsys, ["ship", "synth", "--hs", "4", "--tp", "9", "--duration", "120", "--seed", "1", "--out", str(ship), "--json"])
    assert main(["ship", "prepare", str(ship), "--out", str(ref)]) == 0
    text = capsys.readouterr().out
    edge = float(re.search(r"pass edges from ([0-9.]+) Hz searched", text).group(1))
    assert edge > 0.05
    assert ship_io.read_reference(ref).time.size >= 3000  # min_reference, 30 s


@pytest.mark.skipif(not NBP.exists(), reason="NBP1406 data set not present")
def test_prepare_real_nmea_reports_sentences(capsys, tmp_path):
    out = _json(capsys, ["ship", "prepare", str(NBP), "--offsets", "0", "0", "0", "--out", str(tmp_path / "r.csv"), "--json"])
    assert out["nmea"]["psxn23"] == 714 and out["nmea"]["bad"] == 0  # SOURCE.md: 714 records, all checksums valid
    # no deck transform: the deck heave is the Seapath heave, std 1.10 m in SOURCE.md; the
    # band-limited 1 -> 100 Hz interpolation keeps that to within 2%
    assert out["deck_heave_std_m"] == pytest.approx(1.10, rel=0.02)
