"""The control loop's safety paths (``msplab.hardware.loop`` module docstring) one at a time.

On the in-process twin, with interfaces that hide positions, flag lock-down or run on the
wall clock: rejected commands close every valve for that sample, a position more than
20 ms old closes its cylinder, the emergency stop ends the run after
:data:`~msplab.hardware.loop.ESTOP_SAMPLES`, the nodes are disarmed whatever happens, the
log is aligned (position, then the valve held over the next sample) and its counts add up.
"""

import dataclasses
import math
import time

import numpy as np
import pytest

from msplab.hardware import loop
from msplab.hardware.interface import LinkError, TwinPlatform
from msplab.hardware.loop import ESTOP_SAMPLES, CylinderControllers, run
from msplab.hardware.protocol import dac_voltage
from msplab.platform import make_controller
from msplab.platform.controller import ControllerError

N = 40
REF = np.full((N, 3), 0.6) + 0.05 * np.sin(np.arange(N) * 0.1)[:, None]


def bank(n=3):
    return CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(n)])


class Scripted:
    """A controller that records what it was given and returns ``out(k)`` (V, shape (3,))."""

    def __init__(self, out, preview=1):
        self.out, self.preview, self.calls = out, preview, []

    def reset(self):
        self.calls = []

    def step(self, t, y, r):
        self.calls.append((t, np.array(y), np.array(r)))
        return self.out(len(self.calls) - 1)


class Wrapped:
    """A TwinPlatform whose measurements pass through ``change(k, m)`` first."""

    def __init__(self, change, realtime=False, **kw):
        self.inner = TwinPlatform("thesis", **kw)
        self.change, self.k, self.realtime = change, 0, realtime

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read(self, timeout=0.0):
        m = self.change(self.k, self.inner.read(timeout))
        self.k += 1
        return m


def test_reference_and_mode_errors():
    with pytest.raises(ValueError, match=r"reference has shape \(2, 2, 2\)"):
        run(TwinPlatform("thesis"), bank(), np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match=r"reference has shape \(0,\)"):
        run(TwinPlatform("thesis"), bank(), np.zeros(0))
    with pytest.raises(ValueError, match="duration 0.0 s is 0 samples"):
        run(TwinPlatform("thesis"), bank(), REF, duration=0.0)
    with pytest.raises(ValueError, match="needs an interface in reference mode"):
        run(TwinPlatform("thesis"), None, REF)
    with pytest.raises(ValueError, match="reference has 2 columns: the onboard mode needs one stroke per cylinder"):
        run(TwinPlatform("thesis", mode="reference"), None, REF[:, :2])
    log = run(TwinPlatform("thesis"), bank(), REF, duration=0.1)
    assert len(log.t) == 10


def test_rejected_commands_close_every_valve_for_that_sample():
    def out(k):
        if k == 3:
            return np.array([6.0, math.nan, 6.0])
        if k == 5:
            raise ControllerError("gave up")
        return np.array([6.0, 6.0, 6.0])

    log = run(TwinPlatform("thesis"), Scripted(out), REF[:10])
    assert np.flatnonzero(log.rejected).tolist() == [3, 5] and log.faults["rejected"] == 2
    assert log.u[3].tolist() == [5.0] * 3 and log.u[5].tolist() == [5.0] * 3 and log.u[4].tolist() == [6.0] * 3
    notes = [e for _, e in log.events]
    assert notes[0].startswith("command rejected, valves closed: valve command for cylinder 2 is nan")
    assert notes[1] == "command rejected, valves closed: gave up"
    assert log.events[0][0] == pytest.approx(log.t[3])


def test_controller_gets_time_strokes_and_preview():
    ctrl = Scripted(lambda k: np.full(3, 5.0), preview=3)
    log = run(TwinPlatform("thesis"), ctrl, REF[:10])
    t, y, r = ctrl.calls[2]
    assert t == pytest.approx(log.t[2]) and t == pytest.approx(log.t[0] + 0.02)
    np.testing.assert_array_equal(y, log.y_used[2])
    np.testing.assert_array_equal(r, REF[2:5])
    np.testing.assert_array_equal(ctrl.calls[-1][2], REF[[9, 9, 9]])  # padded with the last row
    one = Scripted(lambda k: 5.0)
    run(TwinPlatform("thesis", cylinders=(1,), rig_cylinders=1), one, REF[:5, 0])
    assert isinstance(one.calls[0][1].item(), float) and one.calls[0][2].shape == (1,)


def test_a_cylinder_without_a_position_for_over_20_ms_is_closed():
    def hide(k, m):  # cylinder 2's positions stop arriving from sample 10
        if k >= 10:
            fresh = m.fresh.copy()
            fresh[1] = False
            return dataclasses.replace(m, fresh=fresh)
        return m

    log = run(Wrapped(hide), Scripted(lambda k: np.full(3, 6.0)), REF[:20])
    # last position of cylinder 2 at sample 9: 10, 20 ms old at samples 10, 11; 30 ms at 12
    assert log.u[:12, 1].tolist() == [6.0] * 12 and log.u[12:, 1].tolist() == [5.0] * 8
    assert log.u[:, 0].tolist() == [6.0] * 20
    assert log.faults["stale_closed"] == 8
    assert np.isnan(log.y_used[10:, 1]).sum() == 0 and (log.y_used[10:, 1] == log.y_used[9, 1]).all()  # held


def test_emergency_stop_ends_the_run_and_the_nodes_are_disarmed():
    interface = TwinPlatform("thesis")
    log = run(interface, bank(), REF, stop=lambda k, m: k == 7)
    assert len(log.t) == 8 + ESTOP_SAMPLES and log.faults["estops"] == 1
    assert (7 * 0.01, "emergency stop") in [(round(t, 6), e) for t, e in log.events]
    assert np.isnan(log.u[7:]).all() and np.isfinite(log.u[:7]).all()
    assert all(n.estop and not n.armed for n in interface.rig.nodes)


def test_nodes_are_disarmed_when_the_controller_fails():
    interface = TwinPlatform("thesis")

    def boom(k):
        if k == 4:
            raise RuntimeError("bug")
        return np.full(3, 6.0)

    with pytest.raises(RuntimeError, match="bug"):
        run(interface, Scripted(boom), REF)
    assert not any(n.armed for n in interface.rig.nodes)


def test_log_alignment_and_counts():
    interface = TwinPlatform("thesis")
    log = run(interface, bank(), REF[:20])
    h = interface.rig.history.arrays()
    np.testing.assert_array_equal(log.u_applied, h["valve"][:20])  # the last one from a final read
    assert log.tick.tolist() == list(range(20)) and log.t.tolist() == pytest.approx(np.arange(20) * 0.01)
    assert log.fresh.all() and log.faults["missing"] == 0 and log.faults["timing_violations"] == 0
    assert np.isfinite(log.busy).all() and (np.diff(log.wall) >= 0).all()
    assert log.realtime is False  # simulated time: wall and busy say how fast the twin ran
    short = log.trimmed(5)
    assert short.y.shape == (5, 3) and short.u_applied.shape == (5, 3) and short.faults is log.faults


def test_lockdown_is_logged_when_entered_and_left():
    def flag(k, m):
        if 5 <= k < 9:
            status = tuple(dataclasses.replace(s, lockdown=True) for s in m.status)
            return dataclasses.replace(m, status=status)
        return m

    log = run(Wrapped(flag), bank(), REF[:15])
    assert log.lockdown[:, 0].tolist() == [False] * 5 + [True] * 4 + [False] * 6
    assert [e for _, e in log.events] == ["lock-down entered", "lock-down left"]
    assert [round(t, 6) for t, _ in log.events] == [0.05, 0.09] and log.faults["lockdowns"] == 1


def test_real_time_loop_sleeps_out_its_samples_and_counts_an_overrun():
    # (how well it keeps 10 ms is a benchmark's job: benchmarks/bench_loop_timing.py)
    def slow(k):
        if k == 5:
            time.sleep(0.05)
        return np.full(3, 5.0)

    t0 = time.perf_counter()
    log = run(Wrapped(lambda k, m: m, realtime=True), Scripted(slow), REF[:30])
    assert time.perf_counter() - t0 >= 0.29  # 30 samples of 10 ms at the least
    assert log.faults["overruns"] >= 1 and log.realtime is True


def test_real_time_loop_gives_up_without_positions(monkeypatch):
    monkeypatch.setattr(loop, "FIRST_MEASUREMENT_TIMEOUT", 0.05)

    def nothing(k, m):
        return dataclasses.replace(m, strokes=np.full(3, np.nan), fresh=np.zeros(3, bool))

    interface = Wrapped(nothing, realtime=True)
    with pytest.raises(LinkError, match=r"no position from node\(s\) \[1, 2, 3\] within 0.05 s of arming"):
        run(interface, bank(), REF)
    assert not any(n.armed for n in interface.inner.rig.nodes)


def test_first_measurement_is_a_fresh_sample_after_one_already_seen():
    from msplab.hardware.interface import Measurement

    def m(tick, fresh):
        return Measurement(tick * 0.01, tick, np.full(3, 0.6), np.full(3, fresh), (None,) * 3)

    class Script:
        cylinders = (1, 2, 3)

        def __init__(self, *measurements):
            self.left = list(measurements)

        def read(self, timeout=0.0):
            return self.left.pop(0)

    # a stale repeat of the same sample is not enough; the next fresh sample is
    assert loop._first_measurement(Script(m(0, False), m(0, True), m(1, True), m(2, True))).tick == 1
    # the first sample seen is never taken, however fresh (its deadline may be long gone)
    assert loop._first_measurement(Script(m(5, True), m(6, True))).tick == 6


def test_cylinder_controllers_preview_and_inputs():
    class Looking:
        def __init__(self, preview=None):
            if preview is not None:
                self.preview = preview
            self.seen = []

        def reset(self):
            pass

        def step(self, t, y, r):
            self.seen.append((t, y, np.array(r)))
            return 5.5

    plain = CylinderControllers([Looking(), Looking()])
    assert plain.preview == 1
    bank_ = CylinderControllers([Looking(), Looking(4)])
    assert bank_.preview == 4
    u = bank_.step(0.25, np.array([0.1, 0.2]), np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert u.tolist() == [5.5, 5.5]
    t, y, r = bank_.controllers[1].seen[0]
    assert (t, y, r.tolist()) == (0.25, 0.2, [2.0, 4.0])


def test_giving_up_is_prompt(monkeypatch):
    """On the loop's virtual clock (wall time under load would judge the machine): the loop
    polls every T/50 = 0.2 ms, so it gives up within one poll of its deadline."""
    clock = FakeClock()
    monkeypatch.setattr(loop, "time", clock)
    monkeypatch.setattr(loop, "FIRST_MEASUREMENT_TIMEOUT", 0.05)

    def nothing(k, m):
        return dataclasses.replace(m, strokes=np.full(3, np.nan), fresh=np.zeros(3, bool))

    interface = Wrapped(nothing, realtime=True)
    start = clock.now
    with pytest.raises(LinkError):
        run(interface, bank(), REF)
    assert 0.05 < clock.now - start <= 0.05 + 0.01 / 50 + 1e-9
    assert interface.k == pytest.approx(0.05 / (0.01 / 50) + 1, abs=1)  # a read per poll


class FakeClock:
    """A stand-in for the loop's ``time`` module: perf_counter and sleep on a virtual clock."""

    def __init__(self):
        self.now = 1000.0

    def perf_counter(self):
        return self.now

    def sleep(self, dt):
        self.now += max(dt, 0.0)


def test_real_time_schedule_on_a_virtual_clock(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(loop, "time", clock)

    def slow(k):  # two samples that take 25 ms of the 10 ms period
        if k in (5, 15):
            clock.now += 0.025
        return np.full(3, 5.0)

    log = run(Wrapped(lambda k, m: m, realtime=True), Scripted(slow), REF[:25])
    assert log.faults["overruns"] == 2
    gaps = np.diff(log.wall)
    # on schedule 10 ms apart; an overrun sample (25 ms) is followed at once and the schedule
    # restarts from then: no burst of catch-up samples
    assert np.allclose(np.delete(gaps, [5, 15]), 0.01) and np.allclose(gaps[[5, 15]], 0.025)


def test_log_fields_counts_and_single_cylinder_inputs():
    interface = TwinPlatform("thesis", cylinders=(1,), rig_cylinders=1)
    ctrl = Scripted(lambda k: 5.0)
    ctrl.calls = ["stale"]  # reset() clears what a controller carried in
    ref = np.full(12, 0.6)
    log = run(interface, ctrl, ref)
    assert len(ctrl.calls) == 12 and type(ctrl.calls[0][1].item()) is float
    assert log.cylinders == (1,) and log.r.shape == (12, 1) and log.r.dtype == float
    assert log.t.dtype == float and log.wall.dtype == float and log.busy.dtype == float
    for name in ("fresh", "glitch", "timing_violation", "watchdog_trip", "lockdown", "estop", "rejected"):
        assert getattr(log, name).dtype == bool, name
    h = interface.rig.history.arrays()
    assert np.all(np.abs(log.y[:, 0] - h["x"][:12, 0]) <= 0.5 * 15 * math.pi / 128e3 + 1e-12)
    assert run(TwinPlatform("thesis"), bank(), REF, duration=0.01).t.shape == (1,)  # one sample is a run


def test_controller_without_preview_gets_one_row_and_float_y():
    class Plain:
        def reset(self):
            self.seen = []

        def step(self, t, y, r):
            self.seen.append((y, np.array(r)))
            return 5.0

    c = Plain()
    run(TwinPlatform("thesis", cylinders=(1,), rig_cylinders=1), c, np.full(5, 0.6))
    y, r = c.seen[0]
    assert type(y) is float and r.shape == (1,)


def test_a_cylinder_never_heard_from_gets_no_command():
    def never(k, m):
        fresh, strokes = m.fresh.copy(), m.strokes.copy()
        fresh[2], strokes[2] = False, np.nan
        return dataclasses.replace(m, fresh=fresh, strokes=strokes)

    log = run(Wrapped(never), Scripted(lambda k: np.full(3, 6.0)), REF[:10])
    assert log.faults["no_measurement"] == 10 and np.all(log.u == 5.0)


def test_reference_mode_checks_the_run_s_reference_first():
    bad = REF.copy()
    bad[30, 0] = 1.3  # beyond the 1.2 m stroke, but after the 20 samples run
    log = run(TwinPlatform("thesis", mode="reference"), None, bad, duration=0.2)
    assert len(log.t) == 20
    interface = TwinPlatform("thesis", mode="reference")
    with pytest.raises(Exception, match=r"cylinder 1, 30 samples ahead, is 1.3 m"):
        run(interface, None, bad)
    assert interface.rig.tick == -1  # nothing moved


def test_an_interface_that_fails_to_activate_is_not_deactivated():
    class Failing:
        cylinders, realtime, mode = (1, 2, 3), False, TwinPlatform("thesis").mode
        params = TwinPlatform("thesis").params
        counters = {}
        deactivated = False

        def activate(self):
            raise LinkError("no master")

        def deactivate(self):
            self.deactivated = True

    f = Failing()
    with pytest.raises(LinkError, match="no master"):
        run(f, bank(), REF)
    assert f.deactivated is False


def test_progress_bar_only_when_asked(capsys, monkeypatch):
    # tqdm's default lock holds a multiprocessing RLock, one semaphore shared by every process
    # forked after it exists (mutmut forks a process per mutant): one killed while holding it
    # would hang every later bar. A thread lock is all a single run needs.
    import threading

    from tqdm import tqdm

    monkeypatch.setattr(tqdm, "_lock", threading.RLock(), raising=False)
    run(TwinPlatform("thesis"), bank(), REF[:5])
    assert capsys.readouterr().err == ""
    run(TwinPlatform("thesis"), bank(), REF[:5], progress=True)
    assert "sample" in capsys.readouterr().err


def test_observe_sees_each_sample_just_after_it_was_written():
    seen = []

    def observe(k, log):
        seen.append((k, log.u[k].tolist(), bool(np.isnan(log.u[k + 1:]).all())))

    out = lambda k: np.full(3, 5.0 + 0.25 * k)  # noqa: E731
    run(TwinPlatform("thesis"), Scripted(out), REF[:6], observe=observe)
    assert seen == [(k, out(k).tolist(), True) for k in range(6)]  # rows after k not yet written


class Stalling(Wrapped):
    """A TwinPlatform whose nodes run one sample on while the PC stalls before each read in ``at``."""

    def __init__(self, *at, **kw):
        super().__init__(lambda k, m: m, **kw)
        self.at = at

    def read(self, timeout=0.0):
        if self.k in self.at:
            self.inner.read(timeout)
        return super().read(timeout)


def test_buffered_reference_is_streamed_row_by_row_and_a_stall_leaves_no_hole():
    """Onboard mode with a 5-sample buffer: row j of the reference is due in node sample 5 + j
    (the first read is sample 0), each row sent once; after each of the PC's stalls (samples 10
    and 15) the next write carries the row the buffer lacks, so the due samples have no hole;
    past the reference's end its last row is held."""
    interface = Stalling(10, 15, mode="reference", buffer=0.05)
    sent = []
    send = interface.transport.send
    interface.transport.send = lambda frame: (sent.append(frame), send(frame))[1]
    run(interface, None, REF[:20])
    streamed = [(f.signals["tick"], f.signals["reference"]) for f in sent if f.name == "ReferenceCommand" and f.node == 1]
    # 20 samples and two stalls: 22 rows, the last two the reference's final row held
    assert streamed == [(5 + j, x) for j, x in enumerate([*REF[:20, 0], REF[19, 0], REF[19, 0]])]


def test_log_time_is_the_first_positions_time_plus_k_samples():
    """RunLog.t = t_0 + k T, t_0 the time of the first position (module's RunLog docstring),
    whatever the ticks do after it; before any position (tick -1) the samples count from 0."""
    later = TwinPlatform("thesis")
    for _ in range(3):
        later.read()  # the nodes are at tick 2: the run's first position is tick 3's
    log = run(later, bank(), REF[:6])
    assert log.tick.tolist() == [3, 4, 5, 6, 7, 8] and log.t.tolist() == pytest.approx(0.03 + 0.01 * np.arange(6))
    stalled = run(Stalling(1), bank(), REF[:6])  # the nodes ran a sample on before the PC's read 1
    assert stalled.tick.tolist() == [0, 2, 3, 4, 5, 6] and stalled.t.tolist() == pytest.approx(0.01 * np.arange(6))

    def unheard(k, m):  # no position in the first two samples
        return m if k >= 2 else dataclasses.replace(m, t=math.nan, tick=-1, strokes=np.full(3, np.nan), fresh=np.zeros(3, bool))

    log = run(Wrapped(unheard), bank(), REF[:6])
    assert log.tick.tolist() == [-1, -1, 2, 3, 4, 5] and log.t.tolist() == pytest.approx(0.01 * np.arange(6))


def test_real_time_log_time_starts_at_the_fresh_first_sample(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(loop, "time", clock)
    log = run(Wrapped(lambda k, m: m, realtime=True), Scripted(lambda k: np.full(3, 5.0)), REF[:5])
    # the first sample seen (tick 0) is never taken; the first fresh one after it is tick 1
    assert log.tick.tolist() == [1, 2, 3, 4, 5] and log.t.tolist() == pytest.approx(0.01 + 0.01 * np.arange(5))


def _with_status(m, i, **bits):
    status = list(m.status)
    status[i] = dataclasses.replace(status[i], **bits)
    return dataclasses.replace(m, status=tuple(status))


def test_glitches_trips_and_applied_valves_in_the_log():
    """A 200 mm jump of cylinder 1's reading at sample 5 (over the 30 mm a piston can move in
    10 ms) is held back and counted; node 2's watchdog bit at samples 3 and 4 is counted; a
    position that did not arrive (cylinder 3 at sample 7 and at the final read) leaves the
    valve applied over the sample before unknown (NaN), not the stale status's."""

    def change(k, m):
        if k == 5:
            strokes = m.strokes.copy()
            strokes[0] += 0.2
            m = dataclasses.replace(m, strokes=strokes)
        if k in (3, 4):
            m = _with_status(m, 1, watchdog_trip=True)
        if k in (7, 12):
            fresh = m.fresh.copy()
            fresh[2] = False
            m = dataclasses.replace(m, fresh=fresh)
        return m

    log = run(Wrapped(change), Scripted(lambda k: np.full(3, 6.0)), REF[:12])
    assert np.argwhere(log.glitch).tolist() == [[5, 0]] and log.faults["glitches"] == 1
    assert log.y_used[5, 0] == log.y[4, 0] and log.y_used[6, 0] == log.y[6, 0]
    assert np.argwhere(log.watchdog_trip).tolist() == [[3, 1], [4, 1]] and log.faults["watchdog_trips"] == 2
    missing = np.argwhere(np.isnan(log.u_applied)).tolist()
    assert missing == [[6, 2], [11, 2]]  # reported with the positions of samples 7 and 12
    assert (log.u_applied[~np.isnan(log.u_applied)] == dac_voltage(6.0)).all()  # the DAC's nearest step


def test_stop_sees_the_measurement_and_an_estop_near_the_end_has_no_final_read():
    """``stop(k, measurement)``; a stop two samples before the end runs the reference out
    while logging (ESTOP_SAMPLES is more than what is left), and no final read follows: the
    valve over the last sample stays unknown."""
    log = run(TwinPlatform("thesis"), bank(), REF[:10], stop=lambda k, m: m.tick == 8)
    assert len(log.t) == 10 and log.faults["estops"] == 1
    assert np.isnan(log.u_applied[-1]).all() and np.isfinite(log.u_applied[:-1]).all()


def test_busy_is_the_time_within_each_sample():
    log = run(TwinPlatform("thesis"), bank(), REF[:10])
    assert (log.busy >= 0).all() and (log.busy[:-1] <= np.diff(log.wall)).all()
