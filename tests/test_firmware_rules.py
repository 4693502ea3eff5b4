"""The node's rules (``msplab.hardware.firmware`` module docstring, thesis 4.1.1) frame by frame.

One :class:`NodeFirmware` is driven with decoded frames and asked for its valve sample by
sample, so each rule is checked on its own: the 20 ms hold and the watchdog trip, sequence
counters, arming, the emergency stop, lock-down and the jog, control updates, the
reference buffer, the timing-violation flag, the encoder (zeroing, index mark, glitches)
and the glitch guard. Expected values come from the rules as written there and in
``msplab.dbc``, and from the DAC's 10/65536 V step.
"""

import math

import numpy as np
import pytest

from msplab import twin
from msplab.hardware.firmware import EncoderGlitch, GlitchGuard, NodeFirmware, TwinRig
from msplab.hardware.protocol import Frame, Mode, NodeCommand, dac_voltage
from msplab.platform.controller import ControllerError
from msplab.platform.slmc import SLMC

V_HI, V_LOW = 0.5, 0.55


def node(controller=None):
    return NodeFirmware(2, controller or SLMC.from_params("thesis", cylinder=1), V_HI, V_LOW)


def cmd(command, seq, argument=0):
    return Frame("NodeCommand", 2, {"command": int(command), "argument": argument, "seq": seq})


def valve(u, seq):
    return Frame("ValveCommand", 2, {"valve_voltage": u, "seq": seq})


def armed():
    n = node()
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    return n


# --- glitch guard --------------------------------------------------------------------------


def test_glitch_guard_holds_jumps_and_accepts_a_persistent_level():
    guard = GlitchGuard()  # 3 m/s over 10 ms: 30 mm per sample
    assert guard.limit == pytest.approx(0.03)
    assert guard(0.60) == (0.60, False)  # the first reading is accepted
    assert guard(0.62) == (0.62, False)  # 20 mm: plausible
    assert guard(math.nan) == (0.62, True)
    # a jump of 180 mm, then readings that disagree with each other: each restarts the count
    assert [guard(y) for y in (0.80, 0.90, 0.91, 0.92)] == [(0.62, True)] * 3 + [(0.92, False)]
    assert guard.accepted == 0.92
    assert [guard(y) for y in (0.70, 0.71)] == [(0.92, True)] * 2
    guard.reset()
    assert math.isnan(guard.accepted) and guard(0.1) == (0.1, False)
    assert GlitchGuard(max_speed=1.0, dt=0.01, persist=2).limit == pytest.approx(0.01)


# --- the 20 ms hold, arming, sequence counters ---------------------------------------------


def test_valve_held_two_samples_then_closed_with_one_trip():
    n = armed()
    assert n.decide(0) == 5.0 and n.tripped is False  # armed, nothing commanded: closed, no trip
    n.handle(valve(6.3, 0), 1)
    assert [n.decide(k) for k in (1, 2)] == [dac_voltage(6.3)] * 2
    assert n.last_command_tick == 1
    assert n.decide(3) == 5.0 and n.tripped is True
    assert n.decide(4) == 5.0 and n.counters["watchdog_trips"] == 1  # one trip, counted once
    n.handle(valve(4.0, 1), 5)
    assert n.decide(5) == dac_voltage(4.0) and n.tripped is False


def test_sequence_counters_discard_duplicates_and_old_frames():
    n = armed()
    n.handle(valve(6.0, 10), 0)
    n.handle(valve(7.0, 10), 1)  # duplicate
    n.handle(valve(7.0, 9), 1)  # older
    assert (n.counters["duplicates"], n.counters["out_of_order"]) == (1, 1)
    assert n.decide(1) == dac_voltage(6.0) and n.decide(2) == 5.0
    n.handle(valve(7.0, 11), 3)
    assert n.decide(3) == dac_voltage(7.0)
    n.handle(cmd(NodeCommand.ARM, 0), 4)  # NodeCommand seq 0 again: a duplicate, ignored
    assert n.counters["duplicates"] == 2
    n.handle(cmd(NodeCommand.ARM, 1), 4)  # re-armed: valve counters start afresh
    n.handle(valve(6.5, 0), 4)
    assert n.decide(4) == dac_voltage(6.5)


def test_commands_ignored_while_disarmed_and_stopped():
    n = node()
    n.handle(valve(6.0, 0), 0)
    assert n.counters["ignored"] == 1 and n.decide(0) == 5.0
    n.handle(cmd(NodeCommand.ARM, 0), 1)
    n.handle(valve(6.0, 1), 1)
    n.handle(Frame("EmergencyStop", None, {"source": 0}), 1)
    assert n.estop and n.decide(1) == 5.0
    n.handle(valve(6.0, 2), 2)
    assert n.counters["ignored"] == 2 and n.decide(2) == 5.0
    n.handle(cmd(NodeCommand.ARM, 1), 3)  # arming clears the latch
    assert not n.estop and n.armed
    n.handle(valve(6.0, 0), 3)
    assert n.decide(3) == dac_voltage(6.0)
    n.handle(cmd(NodeCommand.DISARM, 2), 3)
    assert n.armed is False and n.decide(3) == 5.0


# --- jog, lock-down, control updates -------------------------------------------------------


def test_jog_opens_past_the_offset_and_works_in_lockdown():
    n = armed()
    n.handle(cmd(NodeCommand.JOG_EXTEND, 1), 0)
    assert n.decide(0) == dac_voltage(5.0 + V_HI + 0.05) and n.decide(1) == dac_voltage(5.55)
    assert n.decide(2) == 5.0
    n.set_lockdown(True)
    n.handle(valve(8.0, 0), 3)  # PC updates are ignored in lock-down
    assert n.counters["ignored"] == 1 and n.decide(3) == 5.0
    n.handle(cmd(NodeCommand.JOG_RETRACT, 2), 4)
    assert n.decide(4) == dac_voltage(5.0 - V_LOW - 0.05)
    n.set_lockdown(False)
    n.handle(valve(8.0, 1), 6)
    assert n.decide(6) == dac_voltage(8.0)


def test_entering_lockdown_drops_the_held_command():
    n = armed()
    n.handle(valve(8.0, 0), 0)
    assert n.decide(0) == dac_voltage(8.0)
    n.set_lockdown(True)
    n.set_lockdown(False)
    assert n.decide(1) == 5.0  # the command of sample 0 was void, though still within 20 ms


def test_control_update_sets_offsets_and_a_mode_change_clears_commands():
    n = armed()
    update = {"phi": 300.0, "c1": 500.0, "c2": 18.0, "V_hi": 0.6, "V_low": 0.7, "mode": int(Mode.VALVE)}  # c2 not the default 17.5
    n.handle(Frame("ControlUpdate", 2, update), 0)
    assert (n.V_hi, n.V_low) == (0.6, 0.7)
    assert (n.controller.settings.phi, n.controller.settings.c1, n.controller.settings.c2) == (300.0, 500.0, 18.0)
    assert (n.controller.settings.V_hi, n.controller.settings.V_low) == (0.6, 0.7)
    n.handle(cmd(NodeCommand.JOG_EXTEND, 1), 0)
    assert n.decide(0) == dac_voltage(5.65)
    n.handle(valve(8.0, 0), 1)
    n.handle(Frame("ControlUpdate", 2, {**update, "mode": int(Mode.REFERENCE)}), 1)
    assert n.mode == Mode.REFERENCE and n.decide(1) == 5.0  # the valve command went with the mode
    assert n.tripped is False


# --- reference mode and its buffer ---------------------------------------------------------


def reference(x, tick, seq):
    return Frame("ReferenceCommand", 2, {"reference": x, "tick": tick, "seq": seq})


def in_reference_mode(buffer=0):
    n = armed()
    n.handle(Frame("ControlUpdate", 2, {"phi": 320.0, "c1": 511.0, "c2": 17.5, "V_hi": V_HI, "V_low": V_LOW, "mode": 1}), 0)
    if buffer:
        n.handle(cmd(NodeCommand.SET_BUFFER, 1, buffer), 0)
    n.report(0, int(round(0.6 / twin.ENCODER_STEP)), 0)
    return n


def test_reference_mode_runs_the_onboard_slmc():
    n = in_reference_mode()
    n.handle(reference(0.7, 0, 0), 0)
    slmc = SLMC.from_params("thesis", cylinder=1, phi=320.0, c1=511.0, c2=17.5)
    expected = slmc.step(0.0, n.position, [0.7])
    assert n.decide(0) == dac_voltage(expected) and expected > 5.5  # 10 cm to go: opens out
    assert n.tripped is False
    assert n.decide(1) != 5.0 and n.decide(2) == 5.0 and n.counters["watchdog_trips"] == 1


def test_buffered_reference_acts_when_due_late_and_far_ones_are_dropped():
    n = in_reference_mode(buffer=50)
    assert n.buffer_samples == 50
    n.handle(reference(0.7, 50, 0), 0)  # due in sample 50
    n.handle(reference(0.7, 300, 1), 0)  # 300 samples ahead: beyond the 255-sample buffer
    assert n.decide(0) == 5.0 and n.tripped is False  # nothing due yet: closed, not a trip
    assert n.decide(50) != 5.0 and n.last_command_tick == 50
    assert n.decide(51) != 5.0 and n.decide(52) == 5.0
    n.handle(reference(0.7, 40, 2), 60)  # for a past sample
    assert n.counters["late"] == 1 and n.counters["ahead"] == 1
    assert n.decide(300) == 5.0  # the far one never went in
    n.handle(reference(0.7, 60 + 255, 3), 60)  # 255 ahead: the buffer's last sample
    n.handle(reference(0.7, 60 + 256, 4), 60)
    assert 60 + 255 in n._buffer and 60 + 256 not in n._buffer and n.counters["ahead"] == 2


def test_controller_error_closes_the_valve_and_is_counted():
    class Failing:
        def reset(self):
            pass

        def step(self, t, y, r):
            raise ControllerError("no")

    n = NodeFirmware(2, Failing(), V_HI, V_LOW)
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    n.mode = Mode.REFERENCE
    n.report(0, 1000, 0)
    n.handle(reference(0.7, 0, 0), 0)
    assert n.decide(0) == 5.0 and n.counters["controller_errors"] == 1 and n.tripped is False


# --- status, encoder ------------------------------------------------------------------------


def test_position_frame_and_timing_violations():
    n = armed()
    f = n.report(65537, 1234, 300)
    s = f.signals
    assert (f.name, f.node) == ("Position", 2)
    assert s["tick"] == 1 and s["rx_errors"] == 300 % 256 and s["armed"] == 1 and s["mode"] == 0
    assert s["position"] == pytest.approx(1234 * 15 * math.pi / 128e3, rel=1e-12)
    assert s["timing_violation"] == 0  # the first broadcast after arming
    assert n.report(65538, 1234, 0).signals["timing_violation"] == 1  # no PC update since the last
    n.handle(valve(6.0, 0), 65538)
    assert n.report(65539, 1234, 0).signals["timing_violation"] == 0
    assert n.counters["timing_violations"] == 1
    n.decide(65539)
    n.decide(65540)
    n.decide(65541)
    s = n.report(65542, 1234, 0).signals
    assert (s["watchdog_trip"], s["valve_voltage"], s["estop"], s["lockdown"]) == (1, 5.0, 0, 0)


def test_buffered_timing_violation_is_a_missing_due_reference():
    n = in_reference_mode(buffer=5)
    n.handle(reference(0.6, 5, 0), 0)
    n.decide(5)  # the buffered reference begins
    assert n.report(6, 1600, 0).signals["timing_violation"] == 1  # nothing due at 6
    n.handle(reference(0.6, 7, 1), 6)
    assert n.report(7, 1600, 0).signals["timing_violation"] == 0


def test_encoder_counts_zeroing_index_and_glitches():
    n = node()
    step = twin.ENCODER_STEP
    assert n.encoder(0.5, 0) == round(0.5 / step)
    assert n.index_pulse is False
    assert n.encoder(0.7, 1) == round(0.7 / step) and n.index_pulse is True  # crossed the mark at 0.6 m
    assert n.encoder(0.71, 2) == round(0.71 / step) and n.index_pulse is False
    n.handle(cmd(NodeCommand.ZERO_ENCODER, 0), 2)
    assert n.encoder(0.71, 3) == 0
    assert n.encoder(0.71 + 10 * step, 4) == 10
    glitches = [EncoderGlitch(node=2, tick=5, counts=500, samples=2), EncoderGlitch(node=3, tick=5, counts=77)]
    assert [n.encoder(0.71, k, glitches) for k in (4, 5, 6, 7)] == [0, 500, 500, 0]


# --- the rig ---------------------------------------------------------------------------------


def test_rig_checks_its_options_and_routes_frames():
    with pytest.raises(ValueError, match="cylinders = 2"):
        TwinRig("thesis", cylinders=2)
    with pytest.raises(ValueError, match=r"silent = \[1\]"):
        TwinRig("thesis", silent=(1,))
    rig = TwinRig("thesis", silent=(3,))
    assert rig.present == (1, 2)
    assert rig.deliver(Frame("Probe", None, {"requester": 0}))[0].signals == {"present_mask": 0b011, "firmware": 1}
    rig.deliver(Frame("ValveCommand", 3, {"valve_voltage": 6.0, "seq": 0}))
    assert rig.counters["unroutable"] == 1
    assert rig._attitude is None  # lock-down needs both slaves
    single = TwinRig("thesis", cylinders=1, x0=0.3)
    assert [n.node for n in single.nodes] == [1] and single.plant.n == 1
    frames = single.begin_tick()
    assert [f.name for f in frames] == ["Position"]
    assert frames[0].signals["position"] == pytest.approx(0.3, abs=twin.ENCODER_STEP / 2)
    assert single.nodes[0].V_hi == single.params.control.V_hi


def test_rig_lockdown_frames_and_history():
    rig = TwinRig("thesis")
    for n in rig.nodes:
        n.handle(Frame("NodeCommand", n.node, {"command": 1, "argument": 0, "seq": 0}), -1)
    frames = rig.begin_tick()
    assert [f.name for f in frames] == ["Position"] * 3 and not rig.lockdown
    from msplab.models.kinematics import inverse_function

    strokes = np.array([float(v) for v in inverse_function()(0.0, 0.0, math.radians(31.0))[:3]])  # beyond 30 deg
    out = rig._lockdown_check(strokes)
    assert out == [Frame("LockDown", None, {"active": 1})] and rig.counters["lockdowns"] == 1
    assert all(n.lockdown for n in rig.nodes)
    assert rig._lockdown_check(strokes) == []  # no news, no frame
    assert rig._lockdown_check(np.array([0.6, 0.6, 0.6])) == [Frame("LockDown", None, {"active": 0})]
    rig.nodes[0].handle(Frame("ValveCommand", 1, {"valve_voltage": 6.0, "seq": 0}), rig.tick)
    rig.end_tick()
    h = rig.history.arrays()
    assert h["t"].tolist() == [0.0] and h["valve"][0].tolist() == [dac_voltage(6.0), 5.0, 5.0]
    assert h["last_command"][0].tolist() == [0, -1, -1] and h["lockdown"].tolist() == [False]
    np.testing.assert_allclose(h["x"][0], 0.6)


def test_strokes_without_a_pose_lock_the_platform_down():
    # an encoder fault can report strokes no pose has (0, 1.2, 0 m): lock-down, not a crash
    rig = TwinRig("thesis")
    assert rig._lockdown_check(np.array([0.0, 1.2, 0.0])) == [Frame("LockDown", None, {"active": 1})]


class Recording:
    """An onboard controller that records its calls (t, y, r) and returns 6 V."""

    def __init__(self):
        self.calls = []

    def reset(self):
        pass

    def configure(self, **changes):
        pass

    def step(self, t, y, r):
        self.calls.append((t, y, list(r)))
        return 6.0


def test_onboard_controller_gets_time_position_and_reference_and_glitches_are_counted():
    n = NodeFirmware(2, Recording(), V_HI, V_LOW)
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    n.mode = Mode.REFERENCE
    counts = int(round(0.6 / twin.ENCODER_STEP))
    n.report(7, counts, 0)
    n.handle(reference(0.65, 7, 0), 7)
    assert n.decide(7) == dac_voltage(6.0) and n.tripped is False
    assert n.controller.calls == [(pytest.approx(0.07), pytest.approx(counts * twin.ENCODER_STEP), [0.65])]
    for k, jump in ((8, 600), (9, 1200)):  # 220 mm and 440 mm jumps: held back, counted
        n.report(k, counts + jump, 0)
        n.handle(reference(0.65, k, k), k)
        n.decide(k)
    assert n.counters["glitches"] == 2
    assert n.controller.calls[-1][1] == pytest.approx(counts * twin.ENCODER_STEP)  # the last good reading


def test_controller_errors_are_counted_each_time():
    class Failing(Recording):
        def step(self, t, y, r):
            raise ControllerError("no")

    n = NodeFirmware(2, Failing(), V_HI, V_LOW)
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    n.mode = Mode.REFERENCE
    n.report(0, 1000, 0)
    for k in (0, 1):
        n.handle(reference(0.7, k, k), k)
        assert n.decide(k) == 5.0
    assert n.counters["controller_errors"] == 2


def test_lockdown_in_buffered_reference_mode_and_after():
    n = in_reference_mode(buffer=5)
    n.handle(reference(0.7, 5, 0), 0)
    n.set_lockdown(True)  # drops the buffered reference too
    assert n.decide(5) == 5.0
    n.set_lockdown(False)
    n.handle(reference(0.7, 12, 1), 7)
    assert n.decide(12) != 5.0


def test_master_locks_down_on_pitch_alone_and_counts_each_lockdown():
    from msplab.models.kinematics import inverse_function

    rig = TwinRig("thesis")
    pitched = np.array([float(v) for v in inverse_function()(0.0, math.radians(31.0), 0.0)[:3]])
    level = np.array([0.6, 0.6, 0.6])
    for strokes in (pitched, level, pitched):
        rig._lockdown_check(strokes)
    assert rig.lockdown and rig.counters["lockdowns"] == 2


def test_more_node_details():
    n = armed()
    # an emergency stop holds even a jog closed, and the watchdog counts every trip
    n.handle(Frame("EmergencyStop", None, {"source": 0}), 0)
    n.handle(cmd(NodeCommand.JOG_EXTEND, 1), 0)
    assert n.decide(0) == 5.0
    n.handle(cmd(NodeCommand.ARM, 2), 1)
    for k in (1, 10):
        n.handle(valve(6.0, k), k)
        [n.decide(j) for j in range(k, k + 3)]
    assert n.counters["watchdog_trips"] == 2
    n.handle(cmd(NodeCommand.JOG_RETRACT, 3), 20)
    assert n.last_command_tick == 20
    # a SET_BUFFER in valve mode leaves the valve-mode timing rule in force
    n.handle(cmd(NodeCommand.SET_BUFFER, 4, 5), 21)
    n.report(22, 0, 0)
    assert n.report(23, 0, 0).signals["timing_violation"] == 1
    # the index mark: no pulse while both readings are on the same side of it
    m = node()
    m.encoder(0.55, 0)
    assert [m.encoder(x, k) is not None and m.index_pulse for k, x in ((1, 0.5), (2, 0.65), (3, 0.7))] == [False, True, False]


def test_buffer_limits_at_a_late_tick():
    n = in_reference_mode(buffer=255)
    n.handle(reference(0.6, 1000 + 255, 0), 1000)  # 255 samples ahead: the most the buffer takes
    n.handle(reference(0.6, 1000 + 256, 1), 1000)  # one more: dropped
    assert sorted(n._buffer) == [1255]
    n2 = in_reference_mode()
    n2.handle(reference(0.6, 0, 0), 30)
    assert n2.last_command_tick == 30


def test_rig_broadcast_master_status_silent_valves_and_glitches():
    rig = TwinRig("thesis", silent=(3,), glitches=[EncoderGlitch(node=2, tick=1, counts=100)])
    for n in rig.nodes:
        rig.deliver(Frame("NodeCommand", n.node, {"command": 1, "argument": 0, "seq": 0}))
    rig.counters["rx_errors"] = 7
    first = rig.begin_tick()
    assert [f.signals["rx_errors"] for f in first] == [7, 0]  # the master reports the PC link's errors
    rig.deliver(Frame("ValveCommand", 9, {"valve_voltage": 6.0, "seq": 0}))
    rig.deliver(Frame("ValveCommand", 3, {"valve_voltage": 6.0, "seq": 0}))
    assert rig.counters["unroutable"] == 3  # with the ARM for silent node 3
    rig.end_tick()
    second = rig.begin_tick()
    assert second[1].signals["position"] - first[1].signals["position"] == pytest.approx(100 * twin.ENCODER_STEP, abs=1e-6)
    rig.deliver(Frame("EmergencyStop", None, {"source": 0}))  # bus-wide: every live node
    assert rig.nodes[0].estop and rig.nodes[1].estop and not rig.nodes[2].estop
    rig.end_tick()
    h = rig.history.arrays()
    assert h["t"].tolist() == pytest.approx([0.0, 0.01]) and h["valve"][:, 2].tolist() == [5.0, 5.0]


def test_rig_takes_the_given_parameter_set():
    import dataclasses

    from msplab.models.parameters import preset

    thesis = preset("thesis")
    other = dataclasses.replace(
        thesis, cylinders=tuple(dataclasses.replace(c, phi=c.phi + 10.0, V_hi=c.V_hi + 0.01) for c in thesis.cylinders),
        control=dataclasses.replace(thesis.control, phi=123.0, V_hi=0.61),
        geometry=dataclasses.replace(thesis.geometry, L3=1.1 * thesis.geometry.L3),
    )
    rig = TwinRig(other)
    assert rig.params is other and rig.plant.n == 3 and rig._attitude.geometry == other.geometry
    assert [n.controller.settings.phi for n in rig.nodes] == [260.0, 330.0, 210.0]
    assert [n.V_hi for n in rig.nodes] == [c.V_hi for c in other.cylinders]
    single = TwinRig(other, cylinders=1)
    assert single.plant.n == 1 and single.nodes[0].controller.settings.phi == 123.0 and single.nodes[0].V_hi == 0.61
    assert TwinRig("thesis", silent=(2,)).present == (1, 3)  # either slave can be silent


def test_rig_twin_is_built_from_the_given_set_and_options():
    # The rig's plant is the twin of its own parameter set (the platform's cylinders from
    # its Table 7.1 offsets, the single actuator its own) with the twin options passed on.
    import dataclasses

    from msplab.models.parameters import preset

    thesis = preset("thesis")
    other = dataclasses.replace(
        thesis, actuator=dataclasses.replace(thesis.actuator, mass_load=thesis.actuator.mass_load + 5.0),
        cylinders=tuple(dataclasses.replace(c, V_hi=c.V_hi + 0.02) for c in thesis.cylinders),
    )
    rig = TwinRig(other, noise_std=1e-4, quantise=False, seed=3)
    assert rig.plant.actuators == twin.cylinder_actuators(other) != twin.cylinder_actuators(thesis)
    assert (rig.plant.noise_std, rig.plant.quantise, rig.plant.seed) == (1e-4, False, 3)
    assert rig.plant.supply == other.supply
    single = TwinRig(other, cylinders=1, frame_loss=0.2, substeps=4)
    assert single.plant.actuators == (other.actuator,) and single.plant.actuators[0] != thesis.actuator
    assert (single.plant.frame_loss, single.plant.substeps, single.plant.supply) == (0.2, 4, None)


def test_first_frames_and_counters_after_arming():
    n = node()
    first = n.report(0, 0, 0).signals
    assert first["watchdog_trip"] == 0 and first["armed"] == 0  # nothing has tripped yet
    n = in_reference_mode()
    n.handle(reference(0.6, 0, 5), 1)
    n.handle(cmd(NodeCommand.SET_BUFFER, 1, 5), 2)
    n.handle(cmd(NodeCommand.ARM, 2), 2)  # arming clears the buffer, and the reference counter
    n.handle(reference(0.6, 4, 0), 2)
    assert sorted(n._buffer) == [4]
    n.handle(reference(0.6, 3, 1), 3)  # due now: buffered, not late
    n.handle(reference(0.6, 1, 2), 3)
    n.handle(reference(0.6, 0, 3), 3)
    assert sorted(n._buffer) == [3, 4] and n.counters["late"] == 2
    v = armed()
    for k in (4, 5, 6):  # the first broadcast after arming is not judged; two without PC updates
        v.report(k, 0, 0)
    assert v.counters["timing_violations"] == 2 and v.timing_violation is True
    # the index mark exactly reached counts as crossed
    m = node()
    m.encoder(0.5, 0)
    m.encoder(0.6, 1)
    assert m.index_pulse is True
    rig = TwinRig("thesis")
    assert [nd.V_low for nd in rig.nodes] == [c.V_low for c in rig.params.cylinders]


@pytest.mark.parametrize("silent", [(), (3,)])
@pytest.mark.parametrize("samples", [1, 2])
def test_estop_after_the_sample_was_integrated_closes_it_from_its_start(silent, samples):
    # A real-time node integrates its sample at the end of the command window; an
    # EmergencyStop that arrives after that closes the valve on receipt, so the rig integrates
    # the sample again from its start with the e-stopped valves closed (thesis 4.1.1: the
    # e-stop closes every valve). Expected: the twin stepped from the same start with 5 V.
    # An e-stop inside the window (before the integration) changes no integrated sample.
    rig = TwinRig("thesis", silent=silent, x0=0.4)
    rig.deliver(Frame("EmergencyStop", None, {"source": 0}))  # before the first sample: nothing to redo
    assert len(rig.history.valve) == 0
    for n in rig.nodes:
        n.handle(Frame("NodeCommand", n.node, {"command": 1, "argument": 0, "seq": 0}), -1)
    for seq in range(1, samples + 1):
        rig.begin_tick()
        for n in rig.present:
            rig.deliver(Frame("ValveCommand", n, {"valve_voltage": 7.0, "seq": seq}))
        if seq == 2:
            before = rig.plant.state
            rig.deliver(Frame("EmergencyStop", None, {"source": 0}))  # inside the window
            np.testing.assert_array_equal(rig.plant.state, before)
            np.testing.assert_array_equal(rig.history.valve[-1], [dac_voltage(7.0)] * len(rig.present) + [5.0] * len(silent))
            for n in rig.present:  # re-armed (which clears the e-stop), commanded open again
                rig.deliver(Frame("NodeCommand", n, {"command": 1, "argument": 0, "seq": 1}))
                rig.deliver(Frame("ValveCommand", n, {"valve_voltage": 7.0, "seq": 3}))
        start = rig.plant.state
        rig.end_tick()
    opened = rig.plant.state
    rig.deliver(Frame("EmergencyStop", None, {"source": 0}))
    closed = twin.platform("thesis")
    closed.reset(start)
    closed.step(np.full(3, 5.0))
    np.testing.assert_allclose(rig.plant.state, closed.state, rtol=0, atol=1e-9)
    assert rig.history.valve[-1].tolist() == [5.0, 5.0, 5.0] and len(rig.history.valve) == samples
    assert np.abs(opened[1:12:4][: len(rig.present)]).max() > 1e-4  # the open sample had moved the pistons


# --- frames the node cannot apply -----------------------------------------------------------


def test_a_frame_the_node_cannot_apply_is_rejected_whole_and_the_node_goes_on(caplog):
    """A ``ControlUpdate`` the SLMC refuses (phi = 0: SLMCSettings wants phi > 0, and the bus's
    phi field reaches 0), one of mode 3 (the 2-bit field's values beyond Mode) and a
    ``NodeCommand`` of command 9 (beyond SET_BUFFER = 6) change nothing: the held valve command,
    the offsets, the controller's settings and the mode stay; each is counted and logged."""
    n = armed()
    good = {"phi": 300.0, "c1": 500.0, "c2": 18.0, "V_hi": 0.6, "V_low": 0.7, "mode": int(Mode.VALVE)}
    n.handle(Frame("ControlUpdate", 2, good), 0)
    n.handle(valve(6.3, 0), 0)
    before = n.controller.settings
    with caplog.at_level("WARNING", logger="msplab.hardware.firmware"):
        n.handle(Frame("ControlUpdate", 2, {**good, "phi": 0.0, "V_hi": 0.2}), 0)
        n.handle(Frame("ControlUpdate", 2, {**good, "V_hi": 0.2, "mode": 3}), 0)
        n.handle(cmd(9, 1), 0)
    assert n.counters["rejected"] == 3
    assert n.controller.settings == before and (n.V_hi, n.V_low) == (0.6, 0.7) and n.mode == Mode.VALVE
    assert n.decide(0) == dac_voltage(6.3) and n.armed  # the held command still acts
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 3
    assert [m.split(" {")[0] for m in messages] == ["node 2: ControlUpdate"] * 2 + ["node 2: NodeCommand"]
    assert "'phi': 0.0" in messages[0] and "SLMCSettings.phi = 0.0" in messages[0]
    assert "mode 3: allowed [0, 1]" in messages[1]
    assert "command 9: allowed [0, 1, 2, 3, 4, 5, 6]" in messages[2]
    # the rejected command took no sequence number: the next command with seq 1 is applied
    n.handle(cmd(NodeCommand.JOG_EXTEND, 1), 1)
    assert n.decide(1) == dac_voltage(5.0 + 0.6 + 0.05)  # jog past the kept V_hi = 0.6 V


def test_controller_refusing_the_offsets_leaves_the_node_as_it_was():
    """The onboard MPC's configure refuses offsets other than its compiled ones (ControllerError,
    msplab.codegen.onboard_mpc): a node in reference mode keeps its offsets, mode and buffer."""

    class CompiledOffsets:
        preview = 1

        def reset(self):
            pass

        def configure(self, **changes):
            if (changes["V_hi"], changes["V_low"]) != (V_HI, V_LOW):
                raise ControllerError("offsets are compiled in")

        def step(self, t, y, r):
            return 7.0

    n = NodeFirmware(2, CompiledOffsets(), V_HI, V_LOW)
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    update = {"phi": 320.0, "c1": 511.0, "c2": 17.5, "V_hi": V_HI, "V_low": V_LOW, "mode": int(Mode.REFERENCE)}
    n.handle(Frame("ControlUpdate", 2, update), 0)
    n.handle(cmd(NodeCommand.SET_BUFFER, 1, 5), 0)
    n.report(0, 1600, 0)
    n.handle(reference(0.6, 3, 0), 0)
    n.handle(Frame("ControlUpdate", 2, {**update, "V_hi": 0.7, "mode": int(Mode.VALVE)}), 1)
    assert n.counters["rejected"] == 1 and (n.V_hi, n.V_low) == (V_HI, V_LOW) and n.mode == Mode.REFERENCE
    assert n.decide(3) == dac_voltage(7.0)  # the buffered reference survived the rejected update


def test_onboard_preview_is_the_buffered_stream_a_missing_sample_holding_the_one_before():
    """An onboard MPC's preview (``preview`` samples): this sample's reference, then the buffered
    ones of the samples after it; a sample the buffer lacks holds the one before it (firmware
    ``_preview``), and the preview leaves the buffer as it was."""

    class Previewing(Recording):
        preview = 4

    n = NodeFirmware(2, Previewing(), V_HI, V_LOW)
    n.handle(cmd(NodeCommand.ARM, 0), 0)
    n.handle(Frame("ControlUpdate", 2, {"phi": 320.0, "c1": 511.0, "c2": 17.5, "V_hi": V_HI, "V_low": V_LOW, "mode": 1}), 0)
    n.handle(cmd(NodeCommand.SET_BUFFER, 1, 30), 0)
    n.report(0, 1600, 0)
    for seq, (due, x) in enumerate(((20, 0.61), (21, 0.62), (23, 0.64), (24, 0.65))):  # nothing for 22
        n.handle(reference(x, due, seq), 0)
    for k in (20, 21, 22):
        assert n.decide(k) == dac_voltage(6.0)
    assert [r for _, _, r in n.controller.calls] == [
        [0.61, 0.62, 0.62, 0.64],  # 22 holds 21's
        [0.62, 0.62, 0.64, 0.65],
        [0.62, 0.64, 0.65, 0.65],  # 22 lacks its own: 21's is held (fresh), 25 holds 24's
    ]


def test_an_onboard_mpc_node_rejects_other_offsets_and_takes_its_own():
    """The reported case: a ControlUpdate with offsets other than the compiled MPC's (its
    configure raises ControllerError) used to escape NodeFirmware.handle and kill the node."""
    from msplab.codegen.onboard_mpc import OnboardMPC

    mpc = OnboardMPC.from_params("thesis", cylinder=1)  # not attached: configure needs no C
    n = NodeFirmware(2, mpc, mpc.control.V_hi, mpc.control.V_low)
    update = {"phi": 300.0, "c1": 500.0, "c2": 18.0, "V_hi": mpc.control.V_hi, "V_low": mpc.control.V_low, "mode": 1}
    n.handle(Frame("ControlUpdate", 2, {**update, "V_hi": mpc.control.V_hi + 0.1}), 0)
    assert n.counters["rejected"] == 1 and n.mode == Mode.VALVE and n.V_hi == mpc.control.V_hi
    assert mpc.fallback.settings.phi != 300.0
    n.handle(Frame("ControlUpdate", 2, update), 0)
    assert n.counters["rejected"] == 1 and n.mode == Mode.REFERENCE and mpc.fallback.settings.phi == 300.0


def test_rig_nodes_run_the_onboard_build_with_their_own_cylinder_and_gains(monkeypatch, tmp_path):
    """``TwinRig(onboard=DIR)``: each node's controller is what ``onboard_controller`` makes of
    DIR for its cylinder (None: the single actuator) and its own SLMC settings (Table 7.1 per
    cylinder; the chapter 6 set for the single actuator). The build itself (C, minutes) is the
    codegen tests' business; here it is stood in for by a recorder."""
    from msplab.hardware import firmware

    made = []

    def recorder(directory, params, cylinder, settings):
        made.append((directory, params, cylinder, settings))
        return SLMC(settings)

    monkeypatch.setattr(firmware, "onboard_controller", recorder)
    rig = TwinRig("thesis", onboard=tmp_path)
    expected = [SLMC.from_params("thesis", cylinder=i).settings for i in range(3)]
    assert [(d, c, s) for d, _, c, s in made] == [(tmp_path, i, expected[i]) for i in range(3)]
    assert all(p is rig.params for _, p, _, _ in made)
    assert [n.controller.settings for n in rig.nodes] == expected
    made.clear()
    TwinRig("thesis", cylinders=1, onboard=tmp_path)
    assert [(d, c, s) for d, _, c, s in made] == [(tmp_path, None, SLMC.from_params("thesis").settings)]
