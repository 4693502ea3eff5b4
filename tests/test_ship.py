"""Ship motion: readers, synthesis and the fig. 8.3 pipeline, against independent counts,
closed forms and the statistics in the data set's SOURCE.md."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from msplab.models import kinematics
from msplab.platform import ship_io, ship_pipeline, ship_synth
from msplab.platform.ship_pipeline import PipelineSettings, RecordPointOffset

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "nbp1406-ship-motion"
if not DATA.is_dir():  # the checkout may sit elsewhere; the data set lives in the shared tree
    DATA = Path("/work/shared/data/nbp1406-ship-motion")
NBP = {"s330": DATA / "NBP1406_s330-2014-08-01", "seap": DATA / "NBP1406_seap-2014-08-01"}
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="NBP1406 data set not present")
DEG = math.pi / 180


def _checksum_pass(path: Path) -> tuple[int, int]:
    """(lines whose NMEA checksum is missing or wrong, $PSXN,23 lines with a good one): plain XOR."""
    bad = psxn23 = 0
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        sentence = line.split(" ", 1)[-1].strip()
        body, star, given = sentence.lstrip("$").partition("*")
        ok = sentence.startswith("$") and star and given[:2].upper() == f"{functools.reduce(lambda a, c: a ^ ord(c), body, 0):02X}"
        bad += not ok
        psxn23 += bool(ok and body.startswith("PSXN,23,"))
    return bad, psxn23


# --- readers -----------------------------------------------------------------------------


@needs_data
@pytest.mark.parametrize("unit, stats", [
    # SOURCE.md: records; roll, pitch, heave std (deg, deg, m)
    ("s330", (625, 0.58, 1.86, 1.12)),
    ("seap", (714, 0.57, 1.78, 1.10)),
])
def test_real_nbp1406_logs_parse(unit, stats):
    motion, report = ship_io.read_nmea(NBP[unit])
    bad, psxn23 = _checksum_pass(NBP[unit])
    assert (report.bad, report.psxn23) == (bad, psxn23) == (0, stats[0])
    assert report.lines == 5000
    records, roll_std, pitch_std, heave_std = stats
    assert np.degrees(motion.roll).std() == pytest.approx(roll_std, abs=0.01)
    assert np.degrees(motion.pitch).std() == pytest.approx(pitch_std, abs=0.01)
    assert motion.heave.std() == pytest.approx(heave_std, abs=0.01)
    assert motion.rate == pytest.approx(1.0, abs=1e-3)
    # signs: SOURCE.md's s330 heave min/max -3.39/+3.25 m positive down -> up is +3.39/-3.25
    if unit == "s330":
        assert (motion.heave.max(), motion.heave.min()) == pytest.approx((3.39, -3.25))
        assert np.degrees((motion.roll.max(), motion.roll.min())) == pytest.approx((1.56, -1.75))
        assert np.degrees((motion.pitch.min(), motion.pitch.max())) == pytest.approx((-5.57, 6.45))


@needs_data
def test_bad_sentences_are_counted_not_fatal(tmp_path):
    lines = NBP["s330"].read_text().splitlines()
    psxn = [i for i, ln in enumerate(lines) if "$PSXN,23," in ln]
    lines[psxn[3]] = lines[psxn[3]][:-2] + "00"  # wrong checksum
    lines[psxn[10]] = lines[psxn[10]].replace(",218.", ",219.")  # data changed, checksum kept
    lines[psxn[20]] = lines[psxn[20]].rsplit("*", 1)[0]  # checksum removed
    lines[1] = "2014-08-01T00:00:00.285000Z garbage"  # was $INGGA
    path = tmp_path / "corrupt.log"
    path.write_text("\n".join(lines) + "\n")
    motion, report = ship_io.read_nmea(path)
    bad, psxn23 = _checksum_pass(path)
    assert report.bad == bad == 4
    assert report.psxn23 == psxn23 == 625 - 3 and motion.time.size == 622
    assert (report.missing_checksum, report.unparseable) == (1, 1)
    assert report.bad_lines == sorted([psxn[3] + 1, psxn[10] + 1, psxn[20] + 1, 2])


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "ship.csv"
    path.write_text(text)
    return path


GOOD = "# comment\ntime_s,heave_m,pitch_deg,roll_deg,heading_deg\n0.00,0.1,1.0,-1.0,10\n0.01,0.2,2.0,-2.0,10\n0.02,0.3,3.0,-3.0,10\n"


@pytest.mark.parametrize("text, where", [
    (GOOD.replace(",heading_deg", "").replace(",10\n", "\n"), r"line 2: missing column\(s\) heading"),
    (GOOD.replace("0.02,0.3", "0.005,0.3"), r"line 5, column 'time_s': time 0.005 goes back"),
    (GOOD.replace("0.02,0.3", "0.01,0.3"), r"line 5, column 'time_s': time 0.01 repeats"),
    (GOOD.replace("0.2,2.0", "nan,2.0"), r"line 4, column 'heave_m': nan is not finite"),
    (GOOD.replace("pitch_deg", "pitch_grad"), r"line 2, column 3 'pitch_grad': unit 'grad' not allowed for pitch; allowed: deg, rad"),
    (GOOD.replace("heave_m", "heave_ft"), r"line 2, column 2 'heave_ft': unit 'ft' not allowed for heave"),
    (GOOD.replace("-2.0,10", "-2.0,north"), r"line 4, column 'heading_deg': 'north' is not a number"),
    (GOOD.replace("-3.0,10", "-3.0"), r"line 5: 4 fields, the header has 5"),
    (GOOD.replace("roll_deg", "sway_m"), r"line 2, column 4 'sway_m': unknown column"),
])
def test_bad_ship_csv_is_rejected_naming_file_line_and_column(tmp_path, text, where):
    path = _write(tmp_path, text)
    with pytest.raises(ship_io.ShipDataError, match=str(path).replace(".", r"\.") + r", " + where):
        ship_io.read_ship_csv(path)


def test_ship_csv_units_and_round_trip(tmp_path):
    motion = ship_io.read_ship_csv(_write(tmp_path, GOOD.replace("roll_deg", "roll_rad")))
    assert motion.pitch[2] == pytest.approx(3 * DEG) and motion.roll[2] == -3.0
    synth = ship_synth.synthesise(1.0, 8.0, 5.0, seed=1)
    path = tmp_path / "synth.csv"
    ship_io.write_ship_csv(synth, path)
    back = ship_io.read_ship_csv(path)
    for name in ("time", "heave", "pitch", "roll", "heading"):
        np.testing.assert_allclose(getattr(back, name), getattr(synth, name), atol=1e-6)


def test_reference_file_round_trip_and_header_check(tmp_path):
    n = 50
    ref = ship_io.PlatformReference(np.arange(n) / 100, np.full(n, 0.6), np.zeros(n), np.linspace(0, 0.1, n),
                                    np.full((n, 3), 0.6))
    path = tmp_path / "ref.csv"
    ship_io.write_reference(ref, path, {"source": "test"})
    back = ship_io.read_reference(path)
    np.testing.assert_allclose(back.roll, ref.roll, atol=1e-9)
    np.testing.assert_allclose(back.strokes, ref.strokes, atol=1e-9)
    path.write_text(path.read_text().replace("pitch_rad", "pitch_deg"))
    with pytest.raises(ship_io.ShipDataError, match=r"line 2, column 3: 'pitch_deg' where 'pitch_rad' is expected"):
        ship_io.read_reference(path)


# --- synthesis ---------------------------------------------------------------------------


def test_synthesis_is_seeded_and_meets_hs():
    a = ship_synth.synthesise(3.25, 9.7, 60.0, seed=7)
    b = ship_synth.synthesise(3.25, 9.7, 60.0, seed=7)
    c = ship_synth.synthesise(3.25, 9.7, 60.0, seed=8)
    assert np.array_equal(a.heave, b.heave) and np.array_equal(a.roll, b.roll)
    assert not np.allclose(a.heave, c.heave)
    assert a.time.size == 6001 and a.time[1] == 0.01
    omega, amp, _ = ship_synth.sea_components(3.25, 9.7, np.random.default_rng(0))
    assert 4 * math.sqrt(np.sum(amp**2) / 2) == pytest.approx(3.25, rel=1e-12)  # Hs = 4 sqrt(m0)


def test_jonswap_peak_and_its_area_give_hs():
    # DNV-RP-C205: the normalised JONSWAP peaks at wp and integrates to about Hs^2/16
    # (A_gamma is approximate to a few percent)
    w = np.linspace(0.05, 6, 200001)
    s = ship_synth.jonswap(w, 4.0, 10.0)
    assert w[np.argmax(s)] == pytest.approx(2 * math.pi / 10.0, abs=1e-4)
    assert 4 * math.sqrt(np.trapezoid(s, w)) == pytest.approx(4.0, rel=0.03)


def test_time_series_variance_matches_the_response_spectrum():
    hs, tp = 3.25, 9.7
    motion = ship_synth.synthesise(hs, tp, 3600.0, seed=3, rate=10.0)
    omega, amp, _ = ship_synth.sea_components(hs, tp, np.random.default_rng(3))
    heave_rao, pitch_rao = ship_synth.heave_pitch_rao(omega)
    for x, rao in ((motion.heave, heave_rao), (motion.pitch, pitch_rao), (motion.roll, ship_synth.roll_rao(omega))):
        assert np.var(x) == pytest.approx(np.sum(amp**2 * np.abs(rao) ** 2) / 2, rel=0.05)


def test_response_operators_limits():
    # long waves: heave follows the surface (1 m/m) and pitch the wave slope k cos(beta)
    # (Jensen et al. 2004); roll at its resonance is amplified 1/(2 zeta) over the slope
    ship = ship_synth.CORVETTE
    w = np.array([0.02])
    heave, pitch = ship_synth.heave_pitch_rao(w)
    assert abs(heave[0]) == pytest.approx(1.0, abs=1e-3)
    assert abs(pitch[0]) == pytest.approx(w[0] ** 2 / 9.81 * abs(math.cos(ship.wave_heading)), rel=1e-3)
    beam = ship_synth.ShipParticulars(wave_heading=math.pi / 2, speed=0.0)
    wr = 2 * math.pi / beam.roll_period
    k = wr**2 / 9.81
    assert abs(ship_synth.roll_rao([wr], beam)[0]) == pytest.approx(k * math.exp(-k * beam.draught) / (2 * beam.roll_damping))
    assert abs(ship_synth.heave_pitch_rao([wr], beam)[1][0]) < 1e-15  # no pitch in beam seas


def test_quantisation_to_31_25_mm():
    q = ship_synth.synthesise(3.25, 9.7, 20.0, seed=2, quantise=True).heave
    np.testing.assert_allclose(q / 0.03125, np.round(q / 0.03125), atol=1e-12)
    raw = ship_synth.synthesise(3.25, 9.7, 20.0, seed=2).heave
    assert np.max(np.abs(q - raw)) <= 0.03125 / 2 + 1e-12


# --- processing --------------------------------------------------------------------------


def test_fir_filters_are_linear_phase_and_meet_their_bands():
    lp = ship_pipeline.design_fir("lowpass", 100.0, 1.0, 2.0, 1e-3, 1e-3)
    hp = ship_pipeline.design_fir("highpass", 10.0, 0.2, 0.1, 1e-2, 10 ** (-1.5))
    for fir in (lp, hp):
        assert fir.taps.size % 2 == 1
        np.testing.assert_allclose(fir.taps, fir.taps[::-1], atol=1e-15)  # symmetric: type I
        f = np.linspace(fir.pass_edge, 0.45 * fir.rate, 400) if fir.kind == "highpass" else np.linspace(0.01, fir.pass_edge, 400)
        _, delay = signal.group_delay((fir.taps, [1.0]), w=f, fs=fir.rate)
        np.testing.assert_allclose(delay, fir.order / 2, atol=1e-6)  # constant group delay, samples
        # band specs on an independent dense grid, edges included
        f_all, h = signal.freqz(fir.taps, worN=200001, fs=fir.rate)
        passband = (f_all <= fir.pass_edge) if fir.kind == "lowpass" else (f_all >= fir.pass_edge)
        assert np.max(np.abs(np.abs(h[passband]) - 1)) <= fir.ripple
        assert np.max(np.abs(h[~passband & ((f_all >= fir.stop_edge) if fir.kind == "lowpass" else (f_all <= fir.stop_edge))])) <= fir.stop_gain
    with pytest.raises(ValueError, match="need 0 < stop < pass"):
        ship_pipeline.design_fir("highpass", 10.0, 0.1, 0.2, 1e-2, 1e-2)


def test_resampling_1_hz_to_100_hz_is_band_limited():
    t = np.arange(0, 600.0, 1.0) + np.random.default_rng(0).uniform(-0.007, 0.007, 600)  # logger jitter
    t[0], t[-1] = 0.0, 599.0
    wave = lambda t: 1.5 * np.sin(2 * np.pi * 0.1 * t) + 0.5 * np.sin(2 * np.pi * 0.17 * t + 1)  # noqa: E731
    motion = ship_io.ShipMotion(t, wave(t), 0.02 * wave(t), 0.01 * wave(t), np.full(600, 6.2), "test")
    up = ship_pipeline.to_rate(motion, 100.0)
    assert up.rate == pytest.approx(100.0) and up.time.size == 59901
    inner = slice(2000, -2000)
    assert np.max(np.abs(up.heave[inner] - wave(up.time[inner]))) < 0.02  # 1% of the wave
    assert np.all((up.heading >= 0) & (up.heading < 2 * np.pi))


def test_deck_heave_is_8_1_in_rigid_body_form():
    n = 1000
    pitch = 8 * DEG * np.sin(np.linspace(0, 20, n))
    roll = 8 * DEG * np.cos(np.linspace(0, 13, n))
    motion = ship_io.ShipMotion(np.arange(n) / 100, np.zeros(n), pitch, roll, np.zeros(n))
    off = RecordPointOffset()
    x_o, y_o, z_o = 58.35, 0.525, 7.775  # Table C.2
    printed = z_o * np.cos(pitch) * np.cos(roll) - x_o * np.sin(pitch) - y_o * np.sin(roll)  # (8.1)
    deck = ship_pipeline.deck_heave(motion, off)
    assert abs(np.mean(deck)) < 1e-12  # (8.2)-(8.3)
    # (8.1) drops cos(pitch) on the roll term: y_o (1 - cos 8 deg) sin 8 deg = 0.71 mm at most,
    # once in the sample and once in the mean taken off
    bound = 0.525 * (1 - math.cos(8 * DEG)) * math.sin(8 * DEG)
    np.testing.assert_allclose(deck, printed - printed.mean(), rtol=0, atol=2 * bound)
    assert np.max(np.abs(deck - (printed - printed.mean()))) > 0.5 * bound  # and they do differ


def test_pitch_and_roll_stay_aligned_with_heave_after_filtering():
    # one waveform, in the filters' passbands, in all three channels: after the pipeline the
    # reference heave must still be 2x the reference pitch and 10/3 the roll, sample for sample
    t = np.arange(0, 400.0, 0.01)
    s = np.sin(2 * np.pi * 0.3 * t) + 0.5 * np.sin(2 * np.pi * 0.45 * t + 1)
    motion = ship_io.ShipMotion(t, 0.1 * s, 0.05 * s, 0.03 * s, np.zeros(t.size), "aligned")
    prep = ship_pipeline.prepare(motion, PipelineSettings(offset=RecordPointOffset(0, 0, 0)))
    ref = prep.reference
    heave = ref.heave - prep.heave_mid
    assert prep.limited_share == 0 and prep.heave_gain == 1.0
    # lag of heave against pitch from the cross-correlation peak, parabolic sub-sample fit
    xc = signal.correlate(heave, ref.pitch, mode="full")
    k = np.argmax(xc)
    lag = k - (ref.pitch.size - 1) + 0.5 * (xc[k - 1] - xc[k + 1]) / (xc[k - 1] - 2 * xc[k] + xc[k + 1])
    assert abs(lag) < 0.05
    np.testing.assert_allclose(heave, 2 * ref.pitch, atol=0.1 * 1.5 * prep.highpass.ripple + 1e-4)
    np.testing.assert_allclose(ref.roll, 0.6 * ref.pitch, atol=1e-15)
    # (8.4): the total delay is the sum of both filters' group delays
    assert prep.group_delay == pytest.approx((prep.lowpass.taps.size - 1) / 200 + (prep.highpass.taps.size - 1) / 20)
    assert ref.time.size == t.size - 2 * (prep.lowpass.order + 10 * prep.highpass.order)


def test_pipeline_on_a_synthetic_rough_sea_fits_95_percent():
    motion = ship_synth.synthesise(*ship_synth.SEA_STATES["rough"], 600.0, seed=11, quantise=True)
    prep = ship_pipeline.prepare(motion)
    # +-2 sigma of heave fits the 1 m range (thesis 8.2): sigma <= 0.25 m, close to it, and
    # about 5% (a Gaussian's 4.6%) of samples limited
    assert 0.245 <= np.std(prep.processed_heave) <= 0.2505
    assert 0.02 < prep.limited_share < 0.08
    ref = prep.reference
    assert ref.heave.min() >= prep.heave_mid - 0.5 - 1e-12 and ref.heave.max() <= prep.heave_mid + 0.5 + 1e-12
    assert ref.strokes.min() >= 0 and ref.strokes.max() <= 1.2
    # the strokes written are the inverse kinematics of the reference pose
    np.testing.assert_allclose(ref.strokes[:, 2], kinematics.inverse(ref.heave, ref.pitch, ref.roll)[2], atol=1e-15)


@needs_data
def test_pipeline_on_the_real_ship(tmp_path):
    motion, _ = ship_io.read_nmea(NBP["s330"])
    prep = ship_pipeline.prepare(motion)
    summary = prep.summary()
    assert summary["deck_heave_std_m"] > motion.heave.std()  # 58 m aft of the MRU pitch adds heave
    assert 0.245 <= np.std(prep.processed_heave) <= 0.2505
    lo, hi = np.array(summary["stroke_range_m"]).T
    assert lo.min() >= 0 and hi.max() <= 1.2
    assert summary["group_delay_s"] == pytest.approx(prep.group_delay)
    path = tmp_path / "ref.csv"
    ship_io.write_reference(prep.reference, path)
    assert ship_io.read_reference(path).time.size == summary["samples"]


def test_share_beyond_table_2_1_limits_matches_a_sinusoid():
    # heave 0.3 sin(5 t): speed amplitude 1.5 m/s, acceleration 7.5 m/s^2. The share of time
    # with |cos| > 1.2/1.5 is (2/pi) acos(0.8) = 0.4097, with |sin| > 1.2/7.5 it is
    # 1 - (2/pi) asin(0.16) = 0.8977. Pitch 0.1 sin(t): 0.1 rad/s < 10 deg/s = 0.1745 rad/s.
    t = np.arange(0, 2 * np.pi * 40, 0.01)
    ref = ship_io.PlatformReference(t, 0.6 + 0.3 * np.sin(5 * t), 0.1 * np.sin(t), np.zeros(t.size), np.zeros((t.size, 3)))
    shares = ship_pipeline.beyond_limits(ref, ship_pipeline.PlatformLimits())
    assert shares["heave_speed"] == pytest.approx(2 / np.pi * np.arccos(0.8), abs=2e-3)
    assert shares["heave_acceleration"] == pytest.approx(1 - 2 / np.pi * np.arcsin(0.16), abs=2e-3)
    assert shares["pitch_rate"] == 0 and shares["roll_acceleration"] == 0


def test_a_two_minute_record_prepares_with_the_pass_band_it_can_honour():
    # issue 11: a 120 s record used to fail on the 731-tap filter of the lowest edge (0.05 Hz)
    s = PipelineSettings()
    prep = ship_pipeline.prepare(ship_synth.synthesise(4.0, 9.0, 120.0, seed=1))
    longest = ship_pipeline.design_fir("highpass", s.highpass_rate, s.highpass_band[0],
                                       s.highpass_band[0] * s.highpass_stop_ratio, s.highpass_ripple, s.highpass_stop_gain)
    # that filter would leave less than min_reference of 120 s (trim of both filters at both ends)
    assert 120.0 - 2 * (prep.lowpass.order / 100 + longest.order / 10) < s.min_reference
    assert s.highpass_band[0] < prep.highpass_lowest <= prep.highpass.pass_edge
    assert prep.summary()["highpass_lowest_hz"] == prep.highpass_lowest
    # the edge is the lowest that leaves min_reference: 1% below it the filter is too long
    below = ship_pipeline.design_fir("highpass", s.highpass_rate, 0.99 * prep.highpass_lowest,
                                     0.99 * prep.highpass_lowest * s.highpass_stop_ratio, s.highpass_ripple,
                                     s.highpass_stop_gain)
    assert 120.0 - 2 * (prep.lowpass.order / 100 + below.order / 10) < s.min_reference + 0.2
    assert prep.reference.time.size >= s.min_reference * 100
    dev, gain = prep.highpass.deviations()  # the filter used meets its specification
    assert dev <= s.highpass_ripple and gain <= s.highpass_stop_gain


def test_too_short_record_says_the_shortest_it_takes():
    import re

    with pytest.raises(ship_io.ShipDataError, match="too short") as err:
        ship_pipeline.prepare(ship_synth.synthesise(3.25, 9.7, 30.0, seed=1))
    need = float(re.search(r"the shortest record prepared is ([0-9.]+) s", str(err.value)).group(1))
    ship_pipeline.prepare(ship_synth.synthesise(3.25, 9.7, need + 0.1, seed=1))  # what it says is true
    with pytest.raises(ship_io.ShipDataError, match="too short"):
        ship_pipeline.prepare(ship_synth.synthesise(3.25, 9.7, need - 0.2, seed=1))


def test_gaps_are_errors():
    t = np.concatenate([np.arange(0, 100.0), np.arange(105.0, 200.0)])
    gappy = ship_io.ShipMotion(t, np.zeros(t.size), np.zeros(t.size), np.zeros(t.size), np.zeros(t.size), "gappy")
    with pytest.raises(ship_io.ShipDataError, match=r"gappy: gap of 6\.000 s after sample 99"):
        ship_pipeline.to_rate(gappy)


def test_response_operators_at_mid_spectrum_by_hand():
    """Jensen, Mansour & Olsen (2004), the closed forms as the module docs transcribe them,
    worked by hand for the corvette (L = 100 m, B = C_B B0 = 0.5 x 13 = 6.5 m, T = 4 m,
    U = 10 kn = 5.1444 m/s, beta = 150 deg, Fn = U / sqrt(g L) = 0.164249) at three
    frequencies around the rough sea's peak (Tp = 9.7 s: wp = 0.648 rad/s):

    w [rad/s]          0.5        0.65       0.8
    k = w^2/g          0.025484   0.043068   0.065240
    ke = |k cos b|     0.022070   0.037298   0.056499
    alpha              1.22708    1.29520    1.36332    1 - Fn sqrt(kL) cos b
    A                  0.21337    0.34853    0.47280    2 sin(k B a^2/2) exp(-k T a^2)
    f                  0.91030    0.85148    0.76776    sqrt((1-kT)^2 + (A^2/(k B a^3))^2)
    kappa              0.91550    0.86140    0.79772    exp(-ke T)
    F                  0.67425    0.37641    0.06751    kappa f 2/(ke L) sin(ke L/2)
    G [1/m]            0.016248   0.018951   0.013795   kappa f 24/((ke L)^2 L) (sin x - x cos x)
    |eta|              1.39536    2.02031    3.50641    ((1-2kTa^2)^2 + (A^2/(k B a^2))^2)^-1/2
    |heave| [m/m]      0.94082    0.76046    0.23671    |eta| F
    |pitch| [rad/m]    0.022672   0.038287   0.048372   |eta| G

    Roll (the module's 1-DOF oscillator, Tr = 10 s, zeta = 0.1): we = w - k U cos b =
    0.61354, 0.84188, 1.09066 rad/s; r = we Tr / 2 pi = 0.97648, 1.33989, 1.73583;
    slope k |sin b| exp(-kT) = 0.011507, 0.018126, 0.025127 rad/m;
    |roll| = slope / |1 - r^2 + 2 i zeta r| = 0.057320, 0.021598, 0.012300 rad/m.
    Hand values to 5 digits: compared to 2e-4.
    """
    w = np.array([0.5, 0.65, 0.8])
    heave, pitch = ship_synth.heave_pitch_rao(w)
    roll = ship_synth.roll_rao(w)
    np.testing.assert_allclose(np.abs(heave), [0.94082, 0.76046, 0.23671], rtol=2e-4)
    np.testing.assert_allclose(np.abs(pitch), [0.022672, 0.038287, 0.048372], rtol=2e-4)
    np.testing.assert_allclose(np.abs(roll), [0.057320, 0.021598, 0.012300], rtol=2e-4)
    np.testing.assert_allclose(np.angle(pitch / heave), np.pi / 2, atol=1e-12)  # pitch leads heave (module docs)
    np.testing.assert_allclose(ship_synth.encounter_frequency(w), [0.61354, 0.84188, 1.09066], rtol=1e-5)


@pytest.mark.parametrize("hs, tp", [(3.25, 9.7), (5.0, 12.4)])
def test_hs_measured_from_the_generated_series(hs, tp):
    """A 10 cm craft follows the surface (heave RAO within 1e-3 of 1 over [0.5, 5] wp), so its
    heave series is the sea: Hm0 = 4 std(series) must give Hs. The spread of 4 std over a
    one-hour record is the finite-record scatter of the random phases: within 2 % for seeds
    0-5 of both seas; 3 % allowed."""
    tiny = ship_synth.ShipParticulars(length=0.1, beam=0.05, draught=0.001, speed=0.0, wave_heading=math.pi)
    w = np.linspace(0.5, 5.0, 50) * 2 * math.pi / tp
    assert np.abs(np.abs(ship_synth.heave_pitch_rao(w, tiny)[0]) - 1).max() < 1e-3
    motion = ship_synth.synthesise(hs, tp, 3600.0, seed=4, ship=tiny, rate=4.0)
    assert 4 * np.std(motion.heave) == pytest.approx(hs, rel=0.03)


def test_sea_components_sample_the_spectrum_bin_by_bin():
    """sea_components: one component per equal bin of [0.5, 5] wp at a uniform random place in
    it, amplitude sqrt(2 S(w) dw) (then one factor for all, so that 4 sqrt(m0) = Hs), phases
    uniform in [0, 2 pi). Checked for a JONSWAP and a Pierson-Moskowitz (gamma = 1) sea."""
    for gamma in (3.3, 1.0):
        omega, amp, phase = ship_synth.sea_components(3.25, 9.7, np.random.default_rng(0), gamma=gamma)
        wp = 2 * math.pi / 9.7
        edges = np.linspace(0.5 * wp, 5.0 * wp, 401)
        place = (omega - edges[:-1]) / np.diff(edges)
        assert omega.shape == amp.shape == phase.shape == (400,)
        assert np.all((place >= 0) & (place < 1)) and 0.2 < np.std(place) < 0.4  # uniform: 0.29
        factor = amp**2 / (2 * ship_synth.jonswap(omega, 3.25, 9.7, gamma) * np.diff(edges))
        np.testing.assert_allclose(factor, factor[0], rtol=1e-12)  # the one scale factor
        assert factor[0] == pytest.approx(1.0, rel=0.05)  # DNV's A_gamma: a few per cent
        assert np.all((phase >= 0) & (phase < 2 * math.pi)) and phase.min() < 0.1 and phase.max() > 2 * math.pi - 0.1
        assert np.std(phase) == pytest.approx(2 * math.pi / math.sqrt(12), rel=0.1)


@pytest.mark.parametrize("kwargs", [
    {"length": 0.0}, {"length": math.inf}, {"roll_damping": math.nan}, {"speed": -1.0}, {"speed": math.inf},
    {"wave_heading": math.radians(80.0)}, {"wave_heading": math.radians(181.0)},
])
def test_ship_particulars_are_checked(kwargs):
    with pytest.raises(ValueError, match="ShipParticulars"):
        ship_synth.ShipParticulars(**kwargs)


def test_sea_and_record_arguments_are_checked():
    rng = np.random.default_rng(0)
    for hs, tp in ((0.0, 9.0), (-1.0, 9.0), (3.0, 0.0), (math.inf, 9.0), (3.0, math.nan)):
        with pytest.raises(ValueError, match="both must be finite and > 0"):
            ship_synth.sea_components(hs, tp, rng)
    assert ship_synth.sea_components(3.0, 0.5, rng)[0].size == 400  # a short period is a period
    for duration, rate in ((0.0, 100.0), (math.inf, 100.0), (10.0, 0.0), (10.0, math.inf), (-1.0, 100.0)):
        with pytest.raises(ValueError, match="both must be finite and > 0"):
            ship_synth.synthesise(1.0, 8.0, duration, rate=rate)


def test_synthesise_defaults():
    plain = ship_synth.synthesise(1.0, 8.0, 5.0)
    explicit = ship_synth.synthesise(1.0, 8.0, 5.0, seed=0, rate=100.0, quantise=False, course=0.0, gamma=3.3)
    np.testing.assert_array_equal(plain.heave, explicit.heave)
    np.testing.assert_array_equal(plain.heading, np.zeros(501))
    assert not np.allclose(plain.heave / 0.03125, np.round(plain.heave / 0.03125))  # not quantised


def test_synthesis_is_the_sum_of_its_components():
    # heave/pitch/roll(t) = Re sum_i a_i exp(i phi_i) H(w_i) exp(i we_i t), written out at a few
    # times (past the first 4096-sample block) for a ship other than the default, gamma = 1
    ship = ship_synth.ShipParticulars(speed=3.0, wave_heading=math.radians(135.0))
    motion = ship_synth.synthesise(2.0, 8.0, 60.0, seed=5, ship=ship, gamma=1.0, course=0.3)
    omega, amp, phase = ship_synth.sea_components(2.0, 8.0, np.random.default_rng(5), gamma=1.0)
    we = ship_synth.encounter_frequency(omega, ship)
    heave, pitch = ship_synth.heave_pitch_rao(omega, ship)
    roll = ship_synth.roll_rao(omega, ship)
    for k in (0, 1234, 4096, 5000):
        t = k / 100.0
        z = amp * np.exp(1j * (phase + we * t))
        assert motion.heave[k] == pytest.approx(np.real(np.sum(z * heave)), abs=1e-9)
        assert motion.pitch[k] == pytest.approx(np.real(np.sum(z * pitch)), abs=1e-9)
        assert motion.roll[k] == pytest.approx(np.real(np.sum(z * roll)), abs=1e-9)
    assert np.all(motion.heading == 0.3)
    assert motion.source == "synthetic JONSWAP Hs=2 m Tp=8 s seed=5"
    assert ship_synth.synthesise(2.0, 8.0, 0.5, quantise=True, rate=4.0).source.endswith(" quantised")
    assert ship_synth.synthesise(2.0, 8.0, 0.5, rate=0.5).time.size == 1  # short records and slow rates are records


def test_responses_lag_their_forcing():
    # damped 1-DOF oscillators lag what drives them, by 0 to 180 degrees: heave's eta behind
    # the wave (heave = eta F with F real, of the sign of sin(ke L / 2)), roll behind the slope
    w = np.linspace(0.3, 1.5, 13)
    ship = ship_synth.CORVETTE
    k = w**2 / 9.81
    ke = k * abs(math.cos(ship.wave_heading))
    heave, _ = ship_synth.heave_pitch_rao(w)
    lag_eta = -np.angle(heave * np.sign(np.sin(0.5 * ke * ship.length)))
    slope = 1j * k * abs(math.sin(ship.wave_heading)) * np.exp(-k * ship.draught)
    lag_roll = -np.angle(ship_synth.roll_rao(w) / slope)
    assert np.all((lag_eta > 0) & (lag_eta < math.pi))
    assert np.all((lag_roll > 0) & (lag_roll < math.pi))


def test_peak_enhancement_defaults_to_3_3():
    # DNV-RP-C205's JONSWAP default, gamma = 3.3 (module docs)
    w = np.linspace(0.3, 2.0, 50)
    np.testing.assert_array_equal(ship_synth.jonswap(w, 2.0, 8.0), ship_synth.jonswap(w, 2.0, 8.0, 3.3))
    a = ship_synth.sea_components(2.0, 8.0, np.random.default_rng(1))
    b = ship_synth.sea_components(2.0, 8.0, np.random.default_rng(1), gamma=3.3)
    np.testing.assert_array_equal(a[1], b[1])


def test_jonswap_both_sides_of_the_peak_and_dnvs_default_gamma():
    """DNV-RP-C205 (3.5.5): S_J = A_g S_PM g^exp(-(w - wp)^2 / (2 s^2 wp^2)), A_g = 1 - 0.287 ln g,
    s = 0.07 below the peak and 0.09 above it; g = 3.3 when none is given (the default of both
    jonswap and sea_components). Worked out here at 0.9 wp and 1.1 wp for Hs 3 m, Tp 10 s."""
    hs, tp, g = 3.0, 10.0, 3.3
    wp = 2 * math.pi / tp
    for ratio, s in ((0.9, 0.07), (1.1, 0.09)):
        w = ratio * wp
        pm = 5.0 / 16.0 * hs**2 * wp**4 / w**5 * math.exp(-1.25 / ratio**4)
        expected = (1 - 0.287 * math.log(g)) * pm * g ** math.exp(-((ratio - 1) ** 2) / (2 * s**2))
        assert float(ship_synth.jonswap(np.array([w]), hs, tp)[0]) == pytest.approx(expected, rel=1e-12)
    rng = np.random.default_rng
    default = ship_synth.sea_components(hs, tp, rng(2))
    explicit = ship_synth.sea_components(hs, tp, rng(2), gamma=3.3)
    for a, b in zip(default, explicit):
        np.testing.assert_array_equal(a, b)
