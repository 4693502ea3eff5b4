"""Ship motion -> platform reference: the processing of thesis fig. 8.3.

Steps (:func:`prepare`)
-----------------------
1. Resample to 100 Hz (:func:`to_rate`): records slower or faster than that are put on a
   uniform grid at their nominal rate and resampled band-limited with
   :func:`scipy.signal.resample_poly`.
2. Record point -> flight deck (8.1)-(8.3) (:func:`deck_heave`), offsets of Table C.1/C.2.
3. Low-pass FIR against the INS's 31.25 mm heave quantisation (equiripple, remez, 100 Hz).
4. Linear-phase high-pass FIR (equiripple, remez) whose pass edge is chosen so that +-2 sigma
   of the heave fits the platform's 1 m range (thesis 8.2); if even the highest allowed edge
   leaves too much, a gain below 1 makes up the rest (reported as ``heave_gain``). The
   high-pass runs at 10 Hz, after the low-pass has band-limited the heave to 2 Hz, and its
   output is interpolated back to 100 Hz by resample_poly (zero phase): a remez design at
   100 Hz with edges near 0.05 Hz needs thousands of taps and does not converge to its
   specification, the same filter at 10 Hz does. The chain stays linear-phase, with total
   group delay (8.4) = tau_LPF + tau_HPF, a whole number of 100 Hz samples.
5. Pitch and roll delayed by that group delay (8.4) so every heave sample meets its own
   pitch and roll; the first and last (sum of the filters' orders) samples dropped (thesis
   8.2); heave offset to the platform's mid-range (:func:`msplab.models.kinematics.mid_heave`);
   the heave beyond +-range/2 (the ~5% outside +-2 sigma), or beyond what the strokes allow at
   that sample's pitch and roll (:func:`msplab.models.kinematics.heave_limits`), limited to
   it, and the share reported.
6. Inverse kinematics and the workspace check (strokes in [0, 1.2] m, +-30 degree lock-down:
   :class:`~msplab.models.kinematics.WorkspaceError` if not), and the share of samples beyond
   the speeds and accelerations the platform was designed for (Table 2.1).

Record-point transform
----------------------
With r = (x, y, z) the flight-deck centre relative to the INS in the Table C.1 ship frame
(x aft, y starboard, z up), the deck heave is the vertical component of the rotated offset:
``H_FD = H_RP - x sin(pitch) + y cos(pitch) sin(roll) + z cos(pitch) cos(roll)``. This is
(8.1) with x_o = x, y_o = -y, z_o = z (Table C.2 lists the deck 0.525 m to port of the
INS as y_o = +0.525 m, which (8.1) subtracts), except that (8.1) drops the cos(pitch) on
the roll term, a second-order difference (under 1 mm at 8 degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from scipy import signal

from msplab.models import kinematics
from msplab.models.parameters import PlatformGeometry
from msplab.platform.ship_io import PlatformReference, ShipDataError, ShipMotion

RATE = 100.0
"""Platform reference rate, Hz."""


@dataclass(frozen=True)
class RecordPointOffset:
    """Flight-deck centre relative to the recording point (INS), Table C.1 frame, m.

    Defaults from Table C.1: deck at (102.6, 0, 9.7) m, INS at (44.25, 0.525, 1.925) m
    (x from the bow towards the stern, y starboard, z up from the design waterline), i.e.
    Table C.2's x_o = 58.35 m, y_o = 0.525 m (to port), z_o = 7.775 m.
    """

    x: float = 58.35
    y: float = -0.525
    z: float = 7.775


@dataclass(frozen=True)
class PlatformLimits:
    """What the platform was designed for (Table 2.1, "design for" column)."""

    heave_speed: float = 1.2
    """m/s."""
    heave_acceleration: float = 1.2
    """m/s^2."""
    angle_rate: float = math.radians(10.0)
    """Roll and pitch rate, rad/s."""
    angle_acceleration: float = math.radians(10.0)
    """Roll and pitch acceleration, rad/s^2."""


@dataclass(frozen=True)
class PipelineSettings:
    """Settings of :func:`prepare`; defaults as discussed in the module docs."""

    offset: RecordPointOffset = field(default_factory=RecordPointOffset)
    """Record point -> flight deck offset (Table C.2)."""
    lowpass_pass: float = 1.0
    """Low-pass pass edge, Hz (ship motion is below ~0.5 Hz)."""
    lowpass_stop: float = 2.0
    """Low-pass stop edge, Hz."""
    lowpass_ripple: float = 1e-3
    """Low-pass passband deviation, linear."""
    lowpass_stop_gain: float = 1e-3
    """Low-pass stopband gain, linear (60 dB)."""
    highpass_rate: float = 10.0
    """Rate the high-pass runs at, Hz (a divisor of 100 Hz, above 2x the low-pass stop edge)."""
    highpass_band: tuple[float, float] = (0.05, 0.5)
    """Range searched for the high-pass pass edge, Hz. A record too short for the lowest edge's
    filter is searched from the lowest edge whose filter leaves ``min_reference``
    (``Preparation.highpass_lowest``)."""
    min_reference: float = 30.0
    """Shortest reference written, s: what must remain of the record after the filters' trim
    (the high-pass is fitted to the heave statistics over it)."""
    highpass_stop_ratio: float = 0.5
    """High-pass stop edge / pass edge."""
    highpass_ripple: float = 1e-2
    """High-pass passband deviation, linear."""
    highpass_stop_gain: float = 10 ** (-30 / 20)
    """High-pass stopband gain, linear (30 dB)."""
    heave_range: float = 1.0
    """Platform heave range the +-``coverage_sigma`` band must fit, m (thesis 8.2)."""
    coverage_sigma: float = 2.0
    """Standard deviations of heave that must fit the range (2: about 95%)."""
    heave_mid: float | None = None
    """Platform heave the zero of ship heave maps to, m (None: mid-stroke, kinematics.mid_heave)."""
    stroke_margin: float = kinematics.STROKE_MARGIN
    """Distance kept from the stroke ends when limiting heave, m (the platform controller's
    clearance, so that every reference the pipeline writes is one the controller takes)."""
    limits: PlatformLimits = field(default_factory=PlatformLimits)


@dataclass(frozen=True)
class FirFilter:
    """A linear-phase (type I, symmetric, odd length) FIR filter and the band it was designed for.

    Attributes
    ----------
    taps : ndarray, shape (numtaps,)
    rate : float
        Sample rate, Hz.
    kind : {"lowpass", "highpass"}
    pass_edge, stop_edge : float
        Band edges, Hz.
    ripple, stop_gain : float
        Specified largest passband deviation |H| - 1 and stopband gain |H| (linear).
    """

    taps: np.ndarray
    rate: float
    kind: str
    pass_edge: float
    stop_edge: float
    ripple: float
    stop_gain: float

    @property
    def order(self) -> int:
        """Filter order (numtaps - 1), samples."""
        return self.taps.size - 1

    @property
    def group_delay(self) -> float:
        """Constant group delay order/2, s."""
        return self.order / 2 / self.rate

    def response(self, freqs) -> np.ndarray:
        """Complex frequency response at ``freqs`` (Hz), of freqs' shape."""
        return signal.freqz(self.taps, worN=np.asarray(freqs, dtype=float), fs=self.rate)[1]

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Causal filtering of ``x`` (shape (n,)): y[k] = sum_m taps[m] x[k - m], same length."""
        return signal.oaconvolve(x, self.taps)[: x.size]

    def deviations(self, points: int = 2**16) -> tuple[float, float]:
        """Measured (largest passband |H| - 1 deviation, largest stopband |H|) on a dense grid."""
        f, h = signal.freqz(self.taps, worN=points, fs=self.rate)
        mag = np.abs(h)
        passband = f <= self.pass_edge if self.kind == "lowpass" else f >= self.pass_edge
        stopband = f >= self.stop_edge if self.kind == "lowpass" else f <= self.stop_edge
        return float(np.max(np.abs(mag[passband] - 1))), float(np.max(mag[stopband]))


def design_fir(
    kind: str, rate: float, pass_edge: float, stop_edge: float, ripple: float, stop_gain: float,
    max_taps: int = 4001,
) -> FirFilter:
    """Equiripple (Parks-McClellan, :func:`scipy.signal.remez`) linear-phase FIR meeting a spec.

    The length starts from Kaiser's estimate for equiripple filters,
    ``N = (-20 log10 sqrt(ripple stop_gain) - 13) / (14.6 |stop - pass| / rate) + 1``, made
    odd, and grows by 10% until the dense-grid response meets both deviations.

    Parameters
    ----------
    kind : {"lowpass", "highpass"}
    rate : float
        Sample rate, Hz.
    pass_edge, stop_edge : float
        Band edges, Hz (pass < stop for a low-pass, pass > stop for a high-pass).
    ripple, stop_gain : float
        Largest passband deviation and stopband gain, linear.
    max_taps : int
        Give up beyond this length.

    Returns
    -------
    FirFilter

    Raises
    ------
    ValueError
        For inconsistent edges, or if no filter up to ``max_taps`` meets the specification.
    """
    nyquist = rate / 2
    if kind not in ("lowpass", "highpass"):
        raise ValueError(f"kind {kind!r}: allowed lowpass, highpass")
    low, high = sorted((pass_edge, stop_edge))
    if not (0 < low < high < nyquist) or (kind == "lowpass") != (pass_edge < stop_edge):
        raise ValueError(
            f"{kind} edges pass {pass_edge:g} Hz, stop {stop_edge:g} Hz at {rate:g} Hz: need "
            f"0 < {'pass < stop' if kind == 'lowpass' else 'stop < pass'} < {nyquist:g} Hz"
        )
    bands = [0, low, high, nyquist]
    desired = [1, 0] if kind == "lowpass" else [0, 1]
    weight = [1 / ripple, 1 / stop_gain] if kind == "lowpass" else [1 / stop_gain, 1 / ripple]
    estimate = (-20 * math.log10(math.sqrt(ripple * stop_gain)) - 13) / (14.6 * (high - low) / rate) + 1
    numtaps = int(math.ceil(estimate)) | 1
    while numtaps <= max_taps:
        taps = signal.remez(numtaps, bands, desired, weight=weight, fs=rate)
        fir = FirFilter(taps, rate, kind, pass_edge, stop_edge, ripple, stop_gain)
        dev, gain = fir.deviations()
        if dev <= ripple and gain <= stop_gain:
            return fir
        numtaps = int(numtaps * 1.1) | 1
    raise ValueError(
        f"no {kind} FIR up to {max_taps} taps meets pass {pass_edge:g} Hz (ripple {ripple:g}), "
        f"stop {stop_edge:g} Hz (gain {stop_gain:g}) at {rate:g} Hz; widen the transition band"
    )


def to_rate(motion: ShipMotion, rate: float = RATE) -> ShipMotion:
    """``motion`` on a uniform grid at ``rate`` (Hz), resampled band-limited.

    A record already uniform at ``rate`` is returned as is. Otherwise its nominal rate is its
    mean rate to 3 significant figures; the samples are interpolated linearly onto a uniform
    grid at that rate (absorbing logger jitter; times stay true) and resampled by the ratio
    ``up/down`` (denominator <= 1000) with :func:`scipy.signal.resample_poly`, about the mean
    of each channel.
    Heading is unwrapped first and wrapped to [0, 2 pi) after.

    Raises
    ------
    ShipDataError
        If the record has fewer than 2 samples or a gap over 1.5 nominal sample periods.
    """
    t = motion.time
    if t.size < 2:
        raise ShipDataError(f"{motion.source}: {t.size} sample(s); need at least 2")
    dt = np.diff(t)
    if np.allclose(dt, 1 / rate, rtol=1e-6, atol=0):
        return motion
    nominal = float(f"{motion.rate:.3g}")
    ratio = Fraction(rate / nominal).limit_denominator(1000)
    up, down = ratio.numerator, ratio.denominator
    gap = np.flatnonzero(dt > 1.5 / nominal)
    if gap.size:
        k = gap[0]
        raise ShipDataError(
            f"{motion.source}: gap of {dt[k]:.3f} s after sample {k} (t = {t[k]:.3f} s); the record's "
            f"nominal rate is {nominal:g} Hz and gaps up to 1.5 samples are allowed"
        )
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * nominal + 1e-9)) + 1) / nominal

    keep = (grid.size - 1) * up // down + 1  # output samples up to the last input time

    def resample(x: np.ndarray) -> np.ndarray:
        x = np.interp(grid, t, x)
        mean = x.mean()
        return signal.resample_poly(x - mean, up, down)[:keep] + mean

    heading = np.mod(resample(np.unwrap(motion.heading)), 2 * math.pi)
    channels = [resample(x) for x in (motion.heave, motion.pitch, motion.roll)]
    n = channels[0].size
    return ShipMotion(np.arange(n) / rate, *channels, heading, source=motion.source)


def deck_heave(motion: ShipMotion, offset: RecordPointOffset = RecordPointOffset()) -> np.ndarray:
    """Zero-mean flight-deck heave, m, shape (n,): (8.1)-(8.3), exact rigid-body form (module docs)."""
    cp = np.cos(motion.pitch)
    h_fd = (motion.heave - offset.x * np.sin(motion.pitch) + offset.y * cp * np.sin(motion.roll)
            + offset.z * cp * np.cos(motion.roll))  # (8.1)
    return h_fd - h_fd.mean()  # (8.2)-(8.3)


@dataclass(frozen=True)
class Preparation:
    """What :func:`prepare` made and how.

    Attributes
    ----------
    reference : PlatformReference
        The trimmed 100 Hz platform reference, time from 0.
    motion : ShipMotion
        The input at 100 Hz, untrimmed (recording point).
    deck : ndarray, shape (n,)
        Zero-mean flight-deck heave before filtering, m, aligned with ``motion``.
    processed_heave : ndarray, shape (m,)
        Filtered, scaled heave about zero before offset and limiting, m, aligned with
        ``reference``.
    start : int
        Index into ``motion`` of the ship sample the first reference pitch/roll come from.
    lowpass, highpass : FirFilter
    highpass_lowest : float
        Lowest high-pass pass edge searched, Hz: ``settings.highpass_band[0]``, or higher
        when the record was too short for that edge's filter (the pass band it honours
        starts no lower).
    heave_gain : float
        Gain applied after the high-pass (1 unless the highest pass edge was not enough).
    heave_mid : float
        Platform heave of zero ship heave, m.
    limited_share : float
        Share of reference samples whose heave was limited to the range or the strokes.
    beyond_limits : dict
        Share of samples beyond each Table 2.1 limit: keys heave_speed, heave_acceleration,
        pitch_rate, pitch_acceleration, roll_rate, roll_acceleration.
    """

    reference: PlatformReference
    motion: ShipMotion
    deck: np.ndarray
    processed_heave: np.ndarray
    start: int
    lowpass: FirFilter
    highpass: FirFilter
    highpass_lowest: float
    heave_gain: float
    heave_mid: float
    limited_share: float
    beyond_limits: dict

    @property
    def group_delay(self) -> float:
        """Total group delay tau_T = tau_LPF + tau_HPF (8.4), s."""
        return self.lowpass.group_delay + self.highpass.group_delay

    @property
    def heave_scale(self) -> float:
        """Standard deviation of processed over raw deck heave (same samples), -; 1 for no heave."""
        raw = np.std(self.deck[self.start: self.start + self.processed_heave.size])
        return float(np.std(self.processed_heave) / raw) if raw > 0 else 1.0

    def summary(self) -> dict:
        """Figures for reports and ``--json``."""
        ref = self.reference
        return {
            "source": self.motion.source,
            "samples": int(ref.time.size),
            "duration_s": float(ref.time[-1]),
            "heave_scale": self.heave_scale,
            "heave_gain": self.heave_gain,
            "heave_mid_m": self.heave_mid,
            "highpass_pass_hz": self.highpass.pass_edge,
            "highpass_lowest_hz": self.highpass_lowest,
            "lowpass_taps": int(self.lowpass.taps.size),
            "highpass_taps": int(self.highpass.taps.size),
            "group_delay_s": self.group_delay,
            "limited_share": self.limited_share,
            "beyond_limits": self.beyond_limits,
            "heave_range_m": [float(ref.heave.min()), float(ref.heave.max())],
            "stroke_range_m": [[float(ref.strokes[:, i].min()), float(ref.strokes[:, i].max())] for i in range(3)],
            "deck_heave_std_m": float(np.std(self.deck)),
        }


def _highpass(edge: float, settings: PipelineSettings) -> FirFilter:
    """The high-pass of ``settings`` with pass edge ``edge`` (Hz), at ``settings.highpass_rate``."""
    s = settings
    return design_fir("highpass", s.highpass_rate, edge, edge * s.highpass_stop_ratio, s.highpass_ripple,
                      s.highpass_stop_gain)


def _lowest_edge(size: int, skip: int, settings: PipelineSettings) -> float:
    """Lowest high-pass pass edge (Hz) whose filter leaves ``settings.min_reference`` of a record
    of ``size`` samples at ``settings.highpass_rate``, ``skip`` + the order trimmed at each end.

    The filter's length falls as its pass edge (and so its transition band) rises; bisection on
    the edge (log scale, to 0.2%) over ``settings.highpass_band``.

    Raises
    ------
    ShipDataError
        If even the highest edge's filter does not fit: says the shortest record that does.
    """
    s = settings
    keep = int(math.ceil(s.min_reference * s.highpass_rate))

    def fits(fir: FirFilter) -> bool:
        return size - 2 * (skip + fir.order) >= keep

    low, high = s.highpass_band
    if fits(_highpass(low, s)):
        return low
    shortest = _highpass(high, s)
    if not fits(shortest):
        need = (keep + 2 * (skip + shortest.order)) / s.highpass_rate
        raise ShipDataError(
            f"record too short: {size / s.highpass_rate:.1f} s; the shortest record prepared is {need:.1f} s "
            f"(a {s.min_reference:g} s reference after trimming the low-pass and the {shortest.taps.size}-tap "
            f"high-pass at its highest pass edge, {high:g} Hz, from both ends)"
        )
    while high / low > 1.002:  # low does not fit, high does
        mid = math.sqrt(low * high)
        if fits(_highpass(mid, s)):
            high = mid
        else:
            low = mid
    return high


def _fit_highpass(heave: np.ndarray, skip: int, settings: PipelineSettings) -> tuple[FirFilter, float, float]:
    """High-pass (at settings.highpass_rate) whose output std is the coverage target, the gain,
    and the lowest pass edge the record's length allowed (Hz, :func:`_lowest_edge`).

    Bisection on the pass edge (log scale, to 0.2%) from that lowest edge to the top of
    ``settings.highpass_band``; the std is taken over the samples the reference keeps,
    ``skip`` + the high-pass order from each end.
    """
    s = settings
    target = s.heave_range / (2 * s.coverage_sigma)
    low = lowest = _lowest_edge(heave.size, skip, s)
    high = s.highpass_band[1]

    def trial(edge: float) -> tuple[FirFilter, float]:
        fir = _highpass(edge, s)
        margin = skip + fir.order
        return fir, float(np.std(fir.apply(heave)[margin: heave.size - margin]))

    best = trial(low)
    if best[1] > target:
        best = trial(high)
        while best[1] <= target and high / low > 1.002:
            mid = math.sqrt(low * high)
            fir, std = trial(mid)
            if std > target:
                low = mid
            else:
                high, best = mid, (fir, std)
    fir, std = best
    return fir, min(1.0, target / std), lowest


def prepare(
    motion: ShipMotion, settings: PipelineSettings = PipelineSettings(), geometry: PlatformGeometry | None = None
) -> Preparation:
    """Turn recorded ship motion into a platform reference (fig. 8.3; module docs).

    Parameters
    ----------
    motion : ShipMotion
        Recording-point motion, any rate.
    settings : PipelineSettings
    geometry : PlatformGeometry, optional
        Table B.3 (default: the thesis preset).

    Returns
    -------
    Preparation

    Raises
    ------
    ShipDataError
        If the record is too short for the filters or has gaps.
    msplab.models.kinematics.WorkspaceError
        If the reference leaves the strokes or the lock-down (names the reference sample).
    """
    s = settings
    m = to_rate(motion, RATE)
    factor = RATE / s.highpass_rate
    if abs(factor - round(factor)) > 1e-9 or s.lowpass_stop >= s.highpass_rate / 2:
        raise ValueError(
            f"highpass_rate {s.highpass_rate:g} Hz: must divide {RATE:g} Hz and exceed twice the "
            f"low-pass stop edge {s.lowpass_stop:g} Hz"
        )
    factor = int(round(factor))
    deck = deck_heave(m, s.offset)
    lowpass = design_fir("lowpass", RATE, s.lowpass_pass, s.lowpass_stop, s.lowpass_ripple, s.lowpass_stop_gain)
    smooth = lowpass.apply(deck)
    highpass, gain, highpass_lowest = _fit_highpass(smooth[::factor], -(-lowpass.order // factor), s)
    n = deck.size
    heave = gain * signal.resample_poly(highpass.apply(smooth[::factor]), factor, 1)[:n]

    delay = lowpass.order // 2 + factor * highpass.order // 2  # (8.4), in 100 Hz samples
    trim = lowpass.order + factor * highpass.order  # sum of the filters' orders (_lowest_edge leaves min_reference)
    keep = slice(trim, n - trim)
    shipped = slice(trim - delay, n - trim - delay)  # pitch and roll delayed by the group delay
    heave = heave[keep]
    mid = kinematics.mid_heave(geometry) if s.heave_mid is None else s.heave_mid
    pitch, roll = m.pitch[shipped], m.roll[shipped]
    kinematics.check_attitude(pitch, roll)
    # the ~5% beyond +-2 sigma is limited to the heave range and to what the strokes allow
    # at each sample's pitch and roll (reported as limited_share)
    lowest, highest = kinematics.heave_limits(pitch, roll, geometry, s.stroke_margin)
    low = np.maximum(mid - s.heave_range / 2, lowest)
    high = np.minimum(mid + s.heave_range / 2, highest)
    platform_heave = np.minimum(np.maximum(mid + heave, low), high)
    limited = platform_heave != mid + heave
    strokes = np.column_stack(kinematics.inverse(platform_heave, pitch, roll, geometry))
    time = np.arange(heave.size) / RATE
    reference = PlatformReference(time, platform_heave, pitch, roll, strokes)
    return Preparation(
        reference=reference, motion=m, deck=deck, processed_heave=heave, start=trim - delay,
        lowpass=lowpass, highpass=highpass, highpass_lowest=highpass_lowest, heave_gain=gain, heave_mid=mid,
        limited_share=float(np.mean(limited)), beyond_limits=beyond_limits(reference, s.limits),
    )


def beyond_limits(ref: PlatformReference, limits: PlatformLimits = PlatformLimits()) -> dict:
    """Share of samples whose speed or acceleration exceeds each Table 2.1 limit.

    Speeds and accelerations are central differences (:func:`numpy.gradient`) at 100 Hz.

    Returns
    -------
    dict
        Keys heave_speed, heave_acceleration, pitch_rate, pitch_acceleration, roll_rate,
        roll_acceleration; values in [0, 1].
    """
    dt = 1 / RATE
    shares = {}
    for name, x, speed, accel in (
        ("heave", ref.heave, limits.heave_speed, limits.heave_acceleration),
        ("pitch", ref.pitch, limits.angle_rate, limits.angle_acceleration),
        ("roll", ref.roll, limits.angle_rate, limits.angle_acceleration),
    ):
        v = np.gradient(x, dt)
        a = np.gradient(v, dt)
        rate_key = "heave_speed" if name == "heave" else f"{name}_rate"
        shares[rate_key] = float(np.mean(np.abs(v) > speed))
        shares[f"{name}_acceleration"] = float(np.mean(np.abs(a) > accel))
    return shares
