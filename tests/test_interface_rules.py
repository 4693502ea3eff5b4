"""The PC's half of the protocol (``msplab.hardware.interface``) against a recording transport.

Each frame the PC sends and each measurement it makes of the frames it gets are checked
against the protocol as ``msplab.dbc`` and the interface's docstrings state it: command
checks (what, where, allowed), sequence counters mod 256, activation (probe, control
variables of Table 7.1, buffer, arm), the newest position per node, duplicate and
out-of-order counts, and the real-time clock that carries on while positions are late.
"""

import math
import time
from collections import Counter

import numpy as np
import pytest

from msplab.hardware import interface as iface
from msplab.hardware.interface import (
    Command, CommandError, FramePlatform, LinkError, NodeMissingError, TwinPlatform, check_command,
)
from msplab.hardware.protocol import DAC_MAX_CODE, DAC_STEP, Frame, Mode, NodeCommand, dac_voltage
from msplab.platform.slmc import SLMC


class Recorder:
    """A transport that records what the PC sends and hands it scripted frames."""

    def __init__(self, present=0b111, realtime=False):
        self.realtime = realtime
        self.counters = Counter()
        self.tick = None if realtime else -1
        self.sent = []
        self.present = present
        self.script = []

    def send(self, frame):
        self.sent.append(frame)

    def probe(self):
        return None if self.present is None else Frame("NodeList", None, {"present_mask": self.present, "firmware": 1})

    def receive_tick(self, timeout=0.0):
        frames = self.script.pop(0) if self.script else []
        if not self.realtime:
            self.tick += 1
        return frames

    def close(self):
        self.closed = True


def position(node, tick, x=0.6, **bits):
    signals = {"position": x, "valve_voltage": 5.0, "tick": tick % 65536, "armed": 1, "lockdown": 0,
               "timing_violation": 0, "watchdog_trip": 0, "estop": 0, "index_pulse": 0, "mode": 0, "rx_errors": 0}
    signals.update(bits)
    return Frame("Position", node, signals)


# --- command checks ------------------------------------------------------------------------


def test_valve_commands_are_checked_naming_the_cylinder():
    ok = check_command(Command(valve=[0.0, 10.0, 5]), 3, Mode.VALVE, 1.2)
    assert ok.valve.dtype == float and ok.valve.tolist() == [0.0, 10.0, 5.0] and ok.reference is None
    for bad, where in (([5.0, -0.001, 5.0], 2), ([5.0, 5.0, 10.001], 3), ([math.inf, 5.0, 5.0], 1)):
        with pytest.raises(CommandError, match=f"valve command for cylinder {where} is .*: must be finite and in \\[0, 10\\] V"):
            check_command(Command(valve=bad), 3, Mode.VALVE, 1.2)
    with pytest.raises(CommandError, match="exactly one"):
        check_command(Command(), 3, Mode.VALVE, 1.2)
    with pytest.raises(CommandError, match="exactly one"):
        check_command(Command(valve=[5.0] * 3, reference=[0.6] * 3), 3, Mode.VALVE, 1.2)
    with pytest.raises(CommandError, match="reference-position mode"):
        check_command(Command(valve=[5.0] * 3), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match="has 2 values: expected 3"):
        check_command(Command(valve=[5.0] * 2), 3, Mode.VALVE, 1.2)


def test_reference_commands_are_checked_naming_cylinder_and_row():
    one = check_command(Command(reference=[0.0, 0.6, 1.2]), 3, Mode.REFERENCE, 1.2)
    assert one.reference.shape == (1, 3) and one.valve is None
    two = check_command(Command(reference=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), 3, Mode.REFERENCE, 1.2)
    np.testing.assert_array_equal(two.reference, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    with pytest.raises(CommandError, match=r"shape \(2, 4\): expected \(P, 3\)"):
        check_command(Command(reference=np.full((2, 4), 0.6)), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match=r"shape \(1, 6\): expected \(P, 3\)"):  # a 2-D preview is not reshaped
        check_command(Command(reference=np.full((1, 6), 0.6)), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match=r"shape \(0, 3\)"):
        check_command(Command(reference=np.zeros((0, 3))), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match=r"cylinder 2, 1 samples ahead, is -0.01 m: must be finite and in \[0, 1.2\] m"):
        check_command(Command(reference=[[0.6, 0.6, 0.6], [0.6, -0.01, 0.6]]), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match=r"cylinder 3, 0 samples ahead, is 1.21 m"):
        check_command(Command(reference=[0.6, 0.6, 1.21]), 3, Mode.REFERENCE, 1.2)
    with pytest.raises(CommandError, match="valve-voltage mode"):
        check_command(Command(reference=[0.6] * 3), 3, Mode.VALVE, 1.2)


# --- construction and activation -----------------------------------------------------------


@pytest.mark.parametrize("cylinders", [(4,), (), (1, 1), (0, 2)])
def test_bad_cylinder_lists(cylinders):
    with pytest.raises(ValueError, match="must be distinct node ids from"):
        FramePlatform(Recorder(), cylinders=cylinders)


@pytest.mark.parametrize("buffer, mode, ok", [
    (0.5, "reference", True), (2.5, "reference", True), (2.51, "reference", False), (-0.01, "reference", False),
    (math.nan, "reference", False), (0.5, "valve", False),
])
def test_buffer_range_and_mode(buffer, mode, ok):
    if ok:
        p = FramePlatform(Recorder(), mode=mode, buffer=buffer)
        assert p.mode == Mode.REFERENCE and p.buffer_samples == round(buffer / 0.01)
    else:
        with pytest.raises(ValueError, match="buffer"):
            FramePlatform(Recorder(), mode=mode, buffer=buffer)


def test_activation_sends_table_7_1_buffer_and_arm_with_sequence_numbers():
    t = Recorder()
    p = FramePlatform(t, "thesis", cylinders=(2, 3), mode="reference", buffer=0.3)
    p.activate()
    assert p.present == (1, 2, 3)
    names = [(f.name, f.node) for f in t.sent]
    assert names == [("ControlUpdate", 2), ("NodeCommand", 2), ("NodeCommand", 2)] + [("ControlUpdate", 3), ("NodeCommand", 3), ("NodeCommand", 3)]
    update = t.sent[0].signals
    s = SLMC.from_params("thesis", cylinder=1).settings
    assert update == {"phi": s.phi, "c1": s.c1, "c2": s.c2, "V_hi": s.V_hi, "V_low": s.V_low, "mode": 1}
    assert t.sent[1].signals == {"command": NodeCommand.SET_BUFFER, "argument": 30, "seq": 0}
    assert t.sent[2].signals == {"command": NodeCommand.ARM, "argument": 0, "seq": 1}
    assert t.sent[4].signals["seq"] == 0  # each node has its own counter


def test_single_actuator_gets_the_chapter_6_controller():
    t = Recorder(present=0b001)
    FramePlatform(t, "thesis", cylinders=(1,)).activate()
    s = SLMC.from_params("thesis").settings  # params.control, not Table 7.1's cylinder 1
    assert t.sent[0].signals["phi"] == s.phi and t.sent[0].signals["V_hi"] == s.V_hi


def test_activation_errors_name_the_problem():
    with pytest.raises(LinkError, match="did not answer the probe"):
        FramePlatform(Recorder(present=None)).activate()
    with pytest.raises(NodeMissingError, match=r"node\(s\) \[2\] did not answer.*present: \[1, 3\]"):
        FramePlatform(Recorder(present=0b101)).activate()


# --- sending -------------------------------------------------------------------------------


def test_sequence_counters_wrap_at_256_and_10_v_is_the_top_code():
    t = Recorder()
    p = FramePlatform(t, cylinders=(1,))
    for _ in range(257):
        p.write(Command(valve=[10.0]))
    seqs = [f.signals["seq"] for f in t.sent]
    assert seqs[:3] == [0, 1, 2] and seqs[255:] == [255, 0]
    assert t.sent[0].signals["valve_voltage"] == DAC_MAX_CODE * DAC_STEP
    p.write(Command(valve=[6.0]))
    assert t.sent[-1].signals["valve_voltage"] == 6.0


def test_reference_is_tagged_with_the_sample_it_is_for():
    t = Recorder()
    p = FramePlatform(t, mode="reference", buffer=0.5)
    p.read()
    p.read()  # tick 1
    # with the buffer every row is the stream's next sample: the first for tick 1 + 50, the next for 52
    p.write(Command(reference=[[0.5, 0.6, 0.7], [0.0, 0.0, 0.0]]))
    assert [(f.name, f.node, f.signals["reference"], f.signals["tick"], f.signals["seq"]) for f in t.sent] == [
        ("ReferenceCommand", 1, 0.5, 51, 0), ("ReferenceCommand", 2, 0.6, 51, 0), ("ReferenceCommand", 3, 0.7, 51, 0),
        ("ReferenceCommand", 1, 0.0, 52, 1), ("ReferenceCommand", 2, 0.0, 52, 1), ("ReferenceCommand", 3, 0.0, 52, 1)]
    wrap = FramePlatform(t, mode="reference", buffer=0.5)
    wrap._tick = 65530
    wrap.write(Command(reference=[0.5, 0.6, 0.7]))
    assert t.sent[-1].signals["tick"] == (65530 + 50) % 65536


def test_jog_stop_and_deactivate_frames():
    t = Recorder()
    p = FramePlatform(t, cylinders=(1, 3))
    p.jog(3, 1)
    p.jog(1, -1)
    assert [(f.node, f.signals["command"]) for f in t.sent] == [(3, NodeCommand.JOG_EXTEND), (1, NodeCommand.JOG_RETRACT)]
    for bad in ((2, 1), (1, 0), (1, 2)):
        with pytest.raises(CommandError, match=r"jog\("):
            p.jog(*bad)
    p.emergency_stop()
    assert t.sent[-1] == Frame("EmergencyStop", None, {"source": 0})
    p.deactivate()
    assert [(f.node, f.signals["command"]) for f in t.sent[-2:]] == [(1, NodeCommand.DISARM), (3, NodeCommand.DISARM)]
    p.close()
    assert t.closed


# --- receiving -----------------------------------------------------------------------------


def test_positions_status_and_counts_in_simulated_time():
    t = Recorder()
    p = FramePlatform(t, cylinders=(1, 2))
    t.script = [
        [position(1, 0, 0.5, armed=1, lockdown=0, timing_violation=1, watchdog_trip=0, estop=0, index_pulse=1, mode=1,
                  valve_voltage=5.5, rx_errors=7), position(3, 0)],
        [position(1, 1, 0.51), position(1, 1, 0.52), position(1, 0, 0.4), position(2, 1, 0.7)],
        [position(1, 2, 0.53), position(1, 3, 0.54)],
    ]
    m = p.read()
    assert (m.tick, m.t) == (0, 0.0) and m.fresh.tolist() == [True, False]
    assert m.strokes[0] == 0.5 and math.isnan(m.strokes[1]) and m.status[1] is None
    s = m.status[0]
    assert (s.node, s.armed, s.lockdown, s.timing_violation, s.watchdog_trip, s.estop, s.index_pulse) == (1, True, False, True, False, False, True)
    assert (s.mode, s.valve, s.rx_errors) == (1, 5.5, 7)
    assert m.flag("timing_violation").tolist() == [True, False] and m.flag("index_pulse").tolist() == [True, False]
    assert p.counters["missing"] == 1 and FramePlatform(Recorder()).present == ()
    m = p.read()
    assert m.strokes.tolist() == [0.51, 0.7] and m.fresh.all()
    assert (p.counters["duplicates"], p.counters["out_of_order"]) == (1, 1)
    m = p.read()  # two positions of node 1 in one read: the newer (tick 3) is not this sample's
    assert p.counters["skipped"] == 1 and m.tick == 2 and m.fresh.tolist() == [False, False]
    assert p.counters["missing"] == 3  # counted over the reads
    assert m.strokes[0] == 0.54


def test_before_any_position_time_is_nan():
    p = FramePlatform(Recorder(realtime=True))
    m = p.read()
    assert m.tick == -1 and math.isnan(m.t) and np.isnan(m.strokes).all() and not m.fresh.any()


def test_real_time_clock_follows_the_nodes_and_carries_on_when_they_are_late(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(iface.time, "perf_counter", lambda: now[0])
    t = Recorder(realtime=True)
    p = FramePlatform(t, cylinders=(1,))
    t.script = [[position(1, 10)], [], [position(1, 11)], [position(1, 14)]]
    assert p.read().tick == 10
    now[0] += 0.025  # 2.5 samples later, no position: the clock moves on by the wall clock
    m = p.read()
    assert m.tick == 12 and not m.fresh[0]
    now[0] += 0.001  # the late position of 11 arrives: behind the clock, not fresh
    m = p.read()
    assert m.tick == 12 and not m.fresh[0] and m.strokes[0] == 0.6
    now[0] += 0.001  # the nodes ahead of the clock: followed again
    m = p.read()
    assert m.tick == 14 and m.fresh[0]


def test_twin_platform_defaults_to_its_rig_cylinders():
    assert TwinPlatform("thesis").cylinders == (1, 2, 3)
    single = TwinPlatform("thesis", rig_cylinders=1)
    assert single.cylinders == (1,) and single.rig.plant.n == 1


def test_twin_platform_steps_its_rig_one_sample_per_read():
    p = TwinPlatform("thesis", silent=(3,), cylinders=(1, 2))
    assert p.transport.realtime is False and p.transport.tick == -1
    p.activate()
    assert p.present == (1, 2) and p.rig.tick == -1  # the probe's answer came back at once
    ticks = []
    for k in range(3):
        m = p.read()
        ticks.append(m.tick)
        p.write(Command(valve=[6.0, 5.0]))
    assert ticks == [0, 1, 2] and p.transport.tick == 2 and m.fresh.all()
    p.read()
    assert p.rig.history.arrays()["valve"][:, 0].tolist() == [dac_voltage(6.0)] * 3
    p.close()


def test_real_time_read_waits_for_every_cylinder_within_its_timeout():
    class Asked(Recorder):
        def __init__(self):
            super().__init__(realtime=True)
            self.asked = []

        def receive_tick(self, timeout=0.0):
            self.asked.append(timeout)
            return super().receive_tick(timeout)

    t = Asked()
    p = FramePlatform(t, cylinders=(1, 2))
    t.script = [[position(1, 5)], [], [position(2, 5)]]  # node 2's position comes two polls later
    m = p.read(timeout=0.5)
    assert m.fresh.tolist() == [True, True] and m.tick == 5
    assert t.asked[0] == 0.5 and len(t.asked) == 3 and all(0 < left <= 0.5 for left in t.asked[1:])
    t.script = [[position(1, 6)]]  # node 2 never comes: read gives up after its timeout
    start = time.perf_counter()
    m = p.read(timeout=0.05)
    assert 0.05 <= time.perf_counter() - start < 1.0 and not m.fresh[1]


def test_twin_platform_uses_the_given_parameter_set():
    import dataclasses

    from msplab.models.parameters import preset

    thesis = preset("thesis")
    other = dataclasses.replace(thesis, cylinders=tuple(dataclasses.replace(c, phi=c.phi + 10.0) for c in thesis.cylinders))
    p = TwinPlatform(other)
    assert p.params is other and p.rig.params is other
    assert p.rig.nodes[0].controller.settings.phi == 260.0


def test_receive_details():
    import dataclasses

    from msplab.models.parameters import preset

    thesis = preset("thesis")
    other = dataclasses.replace(thesis, cylinders=tuple(dataclasses.replace(c, phi=c.phi + 10.0) for c in thesis.cylinders))
    t = Recorder()
    p = FramePlatform(t, other, cylinders=(1, 2))
    p.activate()
    assert t.sent[0].signals["phi"] == 260.0  # the interface's own parameter set
    t.script = [
        [Frame("LockDown", None, {"active": 0}), position(3, 0), position(1, 0, watchdog_trip=1, estop=1), position(2, 0)],
        [position(1, 1), position(1, 1), position(1, 1), position(2, 1)],
    ]
    m = p.read()
    assert m.fresh.all() and m.status[0].watchdog_trip is True and m.status[0].estop is True  # others skipped, not stopping
    m = p.read()
    assert p.counters["duplicates"] == 2 and p.counters["out_of_order"] == 0 and m.t == pytest.approx(0.01)
    t.script = [[position(1, 2), position(1, 3), position(1, 4), position(2, 2)]]
    p.read()
    assert p.counters["skipped"] == 2  # two positions of node 1 taken over by newer ones in one read


def test_real_time_clock_resyncs_when_the_nodes_are_exactly_on_time(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(iface.time, "perf_counter", lambda: now[0])
    t = Recorder(realtime=True)
    p = FramePlatform(t, cylinders=(1,))
    t.script = [[position(1, 0)], [], [position(1, 1)], []]
    m = p.read()
    assert m.tick == 0 and m.fresh[0]  # the very first position is followed, tick 0 included
    m = p.read()  # no time has passed, nothing new: the same sample, but not fresh
    assert m.tick == 0 and not m.fresh[0]
    now[0] += 0.015  # the clock says 1, and tick 1 arrives: on time, the clock restarts from it
    assert p.read().tick == 1
    now[0] += 0.007  # 22 ms after the start, 7 ms after the resync: still sample 1
    assert p.read().tick == 1


def test_twin_platform_passes_mode_and_buffer():
    p = TwinPlatform("thesis", mode="reference", buffer=0.5)
    assert p.mode == Mode.REFERENCE and p.buffer_samples == 50


# --- the operator's commands (console) and the stream's backlog ----------------------------


def test_send_control_sends_one_node_its_changes_and_the_rest_as_last_sent():
    t = Recorder()
    p = FramePlatform(t, "thesis", cylinders=(1, 2), mode="reference")
    with pytest.raises(CommandError, match=r"send_control: cylinder 1 is not an armed cylinder of \[1, 2\]"):
        p.send_control(1, phi=300.0)  # before activate: no control variables sent yet
    p.activate()
    s = SLMC.from_params("thesis", cylinder=1).settings  # Table 7.1, cylinder 2
    t.sent.clear()
    p.send_control(2, phi=300, c2=18)
    p.send_control(2, V_hi=0.7)  # phi and c2 as last sent
    table = {"phi": s.phi, "c1": s.c1, "c2": s.c2, "V_hi": s.V_hi, "V_low": s.V_low}
    assert t.sent == [
        Frame("ControlUpdate", 2, {**table, "phi": 300.0, "c2": 18.0, "mode": 1}),
        Frame("ControlUpdate", 2, {**table, "phi": 300.0, "c2": 18.0, "V_hi": 0.7, "mode": 1}),
    ]
    assert all(type(v) is float for v in t.sent[0].signals.values() if v != 1)
    assert p.control[2] == {**table, "phi": 300.0, "c2": 18.0, "V_hi": 0.7}
    s1 = SLMC.from_params("thesis", cylinder=0).settings
    assert p.control[1] == {"phi": s1.phi, "c1": s1.c1, "c2": s1.c2, "V_hi": s1.V_hi, "V_low": s1.V_low}
    with pytest.raises(CommandError, match=r"unknown control variable\(s\) \['gain'\]; allowed \['V_hi', 'V_low', 'c1', 'c2', 'phi'\]"):
        p.send_control(2, gain=1.0, phi=200.0)
    with pytest.raises(CommandError, match=r"send_control to node 2: SLMCSettings.phi = 0.0"):
        p.send_control(2, phi=0.0)
    with pytest.raises(CommandError, match=r"send_control to node 1: SLMCSettings.V_low"):
        p.send_control(1, V_low=5.5)  # the offsets are at most 5 V (SLMCSettings)
    with pytest.raises(CommandError, match="cylinder 3 is not an armed cylinder"):
        p.send_control(3, phi=300.0)  # present, not driven
    assert len(t.sent) == 2 and p.control[2]["phi"] == 300.0  # nothing bad went out or was kept


def test_set_mode_switches_every_driven_node_with_its_last_control_variables():
    t = Recorder()
    p = FramePlatform(t, "thesis", cylinders=(1, 3))
    p.activate()
    p.send_control(3, phi=250.0)
    t.sent.clear()
    p.set_mode("Reference")
    assert p.mode == Mode.REFERENCE
    assert t.sent == [Frame("ControlUpdate", c, {**p.control[c], "mode": 1}) for c in (1, 3)]
    assert t.sent[1].signals["phi"] == 250.0
    with pytest.raises(CommandError, match="valve command on an interface in reference-position mode"):
        p.write(Command(valve=[5.0, 5.0]))
    p.set_mode(Mode.VALVE)
    assert p.mode == Mode.VALVE and [f.signals["mode"] for f in t.sent[2:]] == [0, 0]
    buffered = FramePlatform(t, "thesis", mode="reference", buffer=0.5)
    buffered.activate()
    sent = len(t.sent)
    with pytest.raises(CommandError, match="set_mode: the reference buffer needs reference mode"):
        buffered.set_mode("valve")
    assert buffered.mode == Mode.REFERENCE and len(t.sent) == sent
    buffered.set_mode("reference")
    assert [f.signals["mode"] for f in t.sent[sent:]] == [1, 1, 1]


def test_zero_encoder_is_a_node_command_with_the_nodes_next_sequence_number():
    t = Recorder()
    p = FramePlatform(t, "thesis", cylinders=(2, 3))
    p.activate()  # SET_BUFFER (seq 0) and ARM (seq 1) to each node
    t.sent.clear()
    p.zero_encoder(3)
    p.zero_encoder(3)
    assert t.sent == [Frame("NodeCommand", 3, {"command": NodeCommand.ZERO_ENCODER, "argument": 0, "seq": s}) for s in (2, 3)]
    for bad in (1, 4, "2"):
        with pytest.raises(CommandError, match=rf"zero_encoder: cylinder {bad!r} is not one of \[2, 3\]"):
            p.zero_encoder(bad)
    assert len(t.sent) == 2


def test_reference_backlog_is_what_the_stream_lacks_of_the_buffer_beyond_the_next_row():
    """At tick k with a B-sample buffer the stream should have reached sample k + B; the backlog
    is the rows from its next due sample to k + B, less the row the loop writes anyway."""
    t = Recorder()
    p = FramePlatform(t, mode="reference", buffer=0.5)  # B = 50
    p.read()  # tick 0
    assert p.reference_backlog() == 0  # nothing streamed yet
    p.write(Command(reference=[0.6, 0.6, 0.6]))  # for sample 50; next due 51
    assert p.reference_backlog() == 0
    for _ in range(5):
        p.read()  # tick 5: the stream should reach 55; 51..55 lack, one is the next row
    assert p.reference_backlog() == 4
    t.sent.clear()
    p.write(Command(reference=np.full((1 + 4, 3), 0.6)))
    assert sorted({f.signals["tick"] for f in t.sent}) == [51, 52, 53, 54, 55]
    assert p.reference_backlog() == 0
    for _ in range(3):
        p.read()
    assert p.reference_backlog() == 8 + 50 - 56
    p.write(Command(reference=np.full((10, 3), 0.6)))  # ahead of the buffer: no backlog, not negative
    assert p.reference_backlog() == 0
    unbuffered = FramePlatform(Recorder(), mode="reference")
    for _ in range(5):
        unbuffered.read()
    unbuffered.write(Command(reference=[0.6, 0.6, 0.6]))
    assert unbuffered.reference_backlog() == 0


def test_an_interface_without_a_stream_owes_no_backlog():
    """The base PlatformInterface's answer, for implementations without the reference buffer."""

    class Bare(iface.PlatformInterface):
        activate = read = write = emergency_stop = deactivate = lambda self, *a: None

    assert Bare().reference_backlog() == 0


def test_unbuffered_reference_sends_row_0_tagged_with_the_current_sample():
    t = Recorder()
    p = FramePlatform(t, mode="reference")
    p.read()
    p.read()  # tick 1
    p.write(Command(reference=[[0.5, 0.6, 0.7], [0.1, 0.1, 0.1]]))  # the preview's later rows stay on the PC
    p._tick = 65536 + 4  # the 16-bit tick field wraps
    p.write(Command(reference=[0.2, 0.3, 0.4]))
    assert t.sent == [Frame("ReferenceCommand", c, {"reference": x, "tick": tick, "seq": seq})
                      for tick, seq, row in ((1, 0, (0.5, 0.6, 0.7)), (4, 1, (0.2, 0.3, 0.4))) for c, x in zip((1, 2, 3), row)]


def test_buffered_stream_goes_on_across_writes_and_drops_rows_already_due():
    t = Recorder()
    p = FramePlatform(t, cylinders=(2,), mode="reference", buffer=0.05)  # 5 samples
    p.read()  # tick 0
    p.write(Command(reference=[0.5]))  # sample 5
    p.read()  # tick 1
    p.write(Command(reference=[0.51]))  # the stream's next sample, 6 (not 1 + 5)
    for _ in range(9):
        p.read()  # tick 10: samples 7 to 10 are past or due now
    p.write(Command(reference=[[0.52], [0.53], [0.54], [0.55], [0.56]]))
    assert [(f.signals["tick"], f.signals["reference"], f.signals["seq"]) for f in t.sent] == [(5, 0.5, 0), (6, 0.51, 1), (11, 0.56, 2)]
    assert p.counters["late_references"] == 4


def test_activation_restarts_the_reference_stream():
    """ARM clears the nodes' buffers (firmware), so after a new activate the stream starts again
    at the current sample plus the buffer, not where the last one stopped."""
    t = Recorder()
    p = FramePlatform(t, cylinders=(1,), mode="reference", buffer=0.05)
    p.activate()
    p.read()  # tick 0
    p.write(Command(reference=[[0.5], [0.5], [0.5]]))  # samples 5, 6, 7
    for _ in range(3):
        p.read()  # tick 3
    p.activate()
    assert p.reference_backlog() == 0  # nothing streamed since
    p.write(Command(reference=[0.6]))
    assert [f.signals["tick"] for f in t.sent if f.name == "ReferenceCommand"] == [5, 6, 7, 3 + 5]
