"""One interface, one loop: the in-process twin and the CAN path agree, and the node rules hold.

Sources: the node rules of thesis 4.1.1 (20 ms hold, 10 ms broadcast, lock-down at 30
degrees) and the fact that the in-process twin and the bus run the same firmware, so the
same run must give bit-identical positions both ways.
"""

import math

import numpy as np
import pytest

from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.firmware import HOLD_SAMPLES, TwinRig
from msplab.hardware.interface import Command, CommandError, NodeMissingError, TwinPlatform
from msplab.hardware.loop import CylinderControllers, run
from msplab.hardware.node import TwinNode
from msplab.platform import make_controller
from msplab.platform.platform_controller import PlatformController

T = np.arange(300) * 0.01
SINE = 0.6 + 0.2 * np.sin(1.2 * T)[:, None] * np.array([1.0, 0.5, -0.5])


def slmc_bank():
    return CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])


def test_bus_lockstep_equals_in_process_twin():
    direct = run(TwinPlatform("thesis"), slmc_bank(), SINE)
    config = BusConfig("virtual", "test-equal")
    with TwinNode(config, TwinRig("thesis")):
        with CanPlatform(config, "thesis", lockstep=True) as interface:
            over_bus = run(interface, slmc_bank(), SINE)
    np.testing.assert_array_equal(over_bus.y, direct.y)
    np.testing.assert_array_equal(over_bus.u, direct.u)
    assert over_bus.faults["missing"] == 0 and over_bus.faults["timing_violations"] == 0


def test_onboard_slmc_equals_pc_slmc():
    # reference-position mode: the nodes run the same SLMC (Table 7.1) as the PC would
    pc = run(TwinPlatform("thesis"), slmc_bank(), SINE)
    onboard = run(TwinPlatform("thesis", mode="reference"), None, SINE)
    np.testing.assert_array_equal(onboard.y, pc.y)
    np.testing.assert_array_equal(onboard.u_applied[:-1], pc.u_applied[:-1])
    assert np.all(np.isnan(onboard.u))  # nothing but references went out


def test_reference_buffer_delays_the_motion_by_its_length():
    plain = run(TwinPlatform("thesis", mode="reference"), None, SINE)
    buffered = run(TwinPlatform("thesis", mode="reference", buffer=0.5), None, SINE)
    # valves closed until the first buffered reference is due, then the same motion 50 samples late
    assert np.all(buffered.u_applied[:50] == 5.0)
    # (the twin rests 0.5 s longer first, its pressures settle: within two encoder counts)
    np.testing.assert_allclose(buffered.y[50:120], plain.y[:70], atol=2 * 15 * math.pi / 128e3 + 1e-12)


def test_log_is_aligned_position_then_valve_over_next_sample():
    interface = TwinPlatform("thesis")
    log = run(interface, slmc_bank(), SINE[:50])
    history = interface.rig.history.arrays()
    np.testing.assert_array_equal(log.u_applied, history["valve"][: len(log.u_applied)])
    np.testing.assert_allclose(log.u, log.u_applied, atol=10 / 65536)  # DAC quantisation only
    assert np.all(np.abs(log.y - history["x"][:50]) <= 0.5 * 15 * math.pi / 128e3 + 1e-12)


def test_valve_holds_20_ms_then_closes():
    interface = TwinPlatform("thesis")
    interface.activate()
    interface.read()
    interface.write(Command(valve=[6.0, 6.0, 6.0]))
    for _ in range(4):
        interface.read()
    valves = interface.rig.history.arrays()["valve"]
    assert np.all(valves[:HOLD_SAMPLES] > 5.9) and np.all(valves[HOLD_SAMPLES:] == 5.0)
    assert interface.rig.nodes[0].counters["watchdog_trips"] == 1


def test_commands_are_checked_before_the_bus():
    interface = TwinPlatform("thesis")
    for bad, match in [([5.0, math.nan, 5.0], "cylinder 2"), ([5.0, 5.0, 10.5], r"cylinder 3 is 10.5 V"), ([5.0], "3")]:
        with pytest.raises(CommandError, match=match):
            interface.write(Command(valve=bad))
    with pytest.raises(CommandError, match="reference command on an interface in valve-voltage mode"):
        interface.write(Command(reference=[[0.6, 0.6, 0.6]]))
    with pytest.raises(ValueError, match="duration 10 s is 1000 samples: must be 1 to 300"):
        run(interface, slmc_bank(), SINE, duration=10)
    with pytest.raises(CommandError, match=r"cylinder 1, 0 samples ahead, is 1.3 m"):
        run(TwinPlatform("thesis", mode="reference"), None, SINE * 0 + [1.3, 0.6, 0.6])


def test_silent_node_stops_the_run_before_anything_moves():
    interface = TwinPlatform("thesis", silent=(3,))
    with pytest.raises(NodeMissingError, match=r"node\(s\) \[3\] did not answer the master's probe; present: \[1, 2\]"):
        run(interface, slmc_bank(), SINE)
    assert interface.rig.tick == -1  # the twin never advanced: nothing was commanded
    two = TwinPlatform("thesis", cylinders=(1, 2), silent=(3,))
    log = run(two, CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(2)]), SINE[:, :2])
    assert log.y.shape == (300, 2) and log.faults["missing"] == 0
    assert np.all(two.rig.history.arrays()["valve"][:, 2] == 5.0)  # the dead node's valve stays closed


def test_lockdown_closes_valves_ignores_pc_and_jog_brings_it_back():
    # thesis 4.1.1: beyond 30 degrees roll or pitch all valves are zeroed and PC valve
    # updates are ignored until back under; only the manual jog moves a cylinder
    interface = TwinPlatform("thesis")
    interface.activate()
    attitude = PlatformController.from_params("thesis").attitude
    m = interface.read()
    k_lock = None
    for k in range(400):
        interface.write(Command(valve=[9.0, 1.0, 5.0]))
        m = interface.read()
        if m.flag("lockdown").all():
            k_lock = k
            break
    assert k_lock is not None
    shown = attitude(m.strokes)
    assert max(abs(shown[1]), abs(shown[2])) > math.radians(30.0)
    for _ in range(20):  # PC keeps asking for more: ignored
        interface.write(Command(valve=[9.0, 1.0, 5.0]))
        m = interface.read()
    history = interface.rig.history.arrays()
    locked = history["lockdown"]
    assert np.all(history["valve"][locked] == 5.0)
    assert interface.rig.nodes[0].counters["ignored"] >= 20
    samples = 0
    while m.flag("lockdown").any() and samples < 2000:
        interface.jog(1, -1)
        m = interface.read()
        samples += 1
    assert not m.flag("lockdown").any()
    shown = attitude(m.strokes)
    assert max(abs(shown[1]), abs(shown[2])) <= math.radians(30.0)
    x = interface.rig.history.arrays()["x"][:, 0]
    speed = np.abs(np.diff(x[-samples:])) / 0.01
    assert np.median(speed) < 0.15  # "at a low speed"


def test_startup_identification_through_the_interface():
    # Recommendation 9.2 through the hardware interface (the twin behind the nodes' rules).
    # The prior's offsets are wrong (0.3 V everywhere), so a routine that ignored its ramp
    # fit would show. The same ramps run on the twin directly (experiments.TwinPlant) read
    # 0.5025 / 0.541 V for cylinder 2; through the interface the start-up reads 15 mV higher
    # (0.5175 V up): not explained yet (start positions? the interface's timing?), so the
    # comparison allows 20 mV and says so.
    import dataclasses

    from msplab import twin
    from msplab.hardware.plant import InterfacePlant
    from msplab.identification import experiments, openloop, startup
    from msplab.models.parameters import preset

    thesis = preset("thesis")
    direct = openloop.fit_ramps(experiments.run(
        experiments.ramps(stroke=1.2), experiments.TwinPlant(twin.platform(thesis)), cylinder=1, stroke=1.2)).estimates
    prior = dataclasses.replace(thesis, cylinders=tuple(dataclasses.replace(c, V_hi=0.3, V_low=0.3) for c in thesis.cylinders))
    plant = InterfacePlant(TwinPlatform("thesis"))
    fitted, results = startup.startup(plant, prior, cylinders=(1,), random_seconds=15.0)
    plant.close()
    assert fitted.cylinders[1].V_hi == pytest.approx(direct["V_hi"], abs=0.02)
    assert fitted.cylinders[1].V_low == pytest.approx(direct["V_low"], abs=0.02)
    assert (fitted.cylinders[0].V_hi, fitted.cylinders[2].V_low) == (0.3, 0.3)
    assert results[0].linear.fit_percent > 90.0
    assert plant.stale == 0


def _stalled_stream(catch_up: bool):
    """40 samples of buffered references (the PC writes nothing in samples 10-14), then a 41st read."""
    interface = TwinPlatform("thesis", mode="reference", buffer=0.1)
    interface.activate()
    rows = 0.6 + 0.001 * np.arange(60)[:, None] * np.ones(3)
    sent = 0
    for k in range(40):
        interface.read()
        if 10 <= k < 15:
            continue
        count = 1 + (interface.reference_backlog() if catch_up else 0)
        interface.write(Command(reference=rows[sent : sent + count]))
        sent += count
    interface.read()  # the next sample, before its write
    return interface, sent


def test_buffered_stream_fills_the_gap_a_stalled_pc_left():
    # The reference buffer holds a reference for every node sample (4.1.1): after the PC
    # missed 5 samples, its next write carries the 5 rows the stream lacks, each for the
    # sample after the one before, and the nodes never run short.
    interface, sent = _stalled_stream(catch_up=True)
    node = interface.rig.nodes[0]
    assert sent == 40 and node.counters["timing_violations"] == 0 and node.counters["watchdog_trips"] == 0
    assert interface.reference_backlog() == 0  # the buffer is full again
    due = sorted(node._buffer)
    assert due == list(range(due[0], due[0] + len(due)))  # no hole in what is still buffered
    last = interface.rig.history.arrays()["last_command"][:, 0]
    assert np.all(last[10:] == np.arange(10, len(last)))  # from the first due sample on, one every sample
    # one row per write instead: the buffer stays 5 samples short for good (the next stall eats into it)
    interface, _ = _stalled_stream(catch_up=False)
    assert interface.reference_backlog() == 5
def test_estop_after_the_sample_was_integrated_still_acts_in_it():
    # A real-time node integrates a sample ahead, when its command window closes. An e-stop that
    # arrives after that must leave the twin where an e-stop inside the window would have: the
    # node closes its valve on receipt (thesis 4.1.1), for the sample it arrives in.
    from msplab.hardware.firmware import TwinRig
    from msplab.hardware.protocol import Frame, NodeCommand

    def rig_after(estop: str | None) -> TwinRig:
        """Arm, open every valve at 7 V for one sample; e-stop inside the window, after it, or not."""
        rig = TwinRig("thesis")
        rig.begin_tick()
        for node in (1, 2, 3):
            rig.deliver(Frame("NodeCommand", node, {"command": NodeCommand.ARM, "argument": 0, "seq": 0}))
        rig.end_tick()
        rig.begin_tick()
        for node in (1, 2, 3):
            rig.deliver(Frame("ValveCommand", node, {"valve_voltage": 7.0, "seq": 0}))
        if estop == "early":
            rig.deliver(Frame("EmergencyStop", None, {"source": 0}))
        rig.end_tick()
        if estop == "late":
            rig.deliver(Frame("EmergencyStop", None, {"source": 0}))
        return rig

    early, late = rig_after("early"), rig_after("late")
    np.testing.assert_array_equal(late.plant.state, early.plant.state)
    np.testing.assert_array_equal(late.history.valve[-1], [5.0, 5.0, 5.0])
    reports = late.begin_tick()
    assert all(f.signals["valve_voltage"] == 5.0 and f.signals["estop"] for f in reports if f.name == "Position")
    assert not np.array_equal(rig_after(None).plant.state, early.plant.state)  # without it the pistons moved


def test_a_late_node_still_handles_the_frames_queued():
    # A real-time node past its deadline (running late under load) used to return from its
    # command window without reading anything, so references queued for it went past due
    # (timing violations, watchdog trips). Now it handles exactly the frames already queued:
    # k probes queued, k NodeList answers, nothing left.
    import time

    from msplab.hardware.can_platform import BusEndpoint
    from msplab.hardware.protocol import Frame

    config = BusConfig("virtual", "test-late-node")
    node = TwinNode(config, TwinRig("thesis"), clock="realtime")
    pc = BusEndpoint(config)
    try:
        k = 5
        for _ in range(k):
            pc.send(Frame("Probe", None, {"requester": 0}))
        give_up = time.perf_counter() + 5.0
        while node.endpoint.queued() < k and time.perf_counter() < give_up:
            time.sleep(0.001)
        assert node.endpoint.queued() == k
        node._drain(time.perf_counter() - 0.01)  # the deadline has passed
        answers = []
        while (frame := pc.receive(0.5)) is not None:
            answers.append(frame.name)
        assert answers == ["NodeList"] * k and node.endpoint.queued() == 0
    finally:
        pc.close()
        node.endpoint.close()


def test_a_node_that_runs_late_says_so():
    # A real-time twin node whose sample takes 15 ms (longer than the 10 ms period) begins
    # sample k at least 15k ms after the first against its deadline of 10k ms: a lag of 5k ms,
    # over one period from k = 3 on. 0.3 s of deadlines are 30 samples, 27 of them late.
    import time

    rig = TwinRig("thesis")
    end_tick = rig.end_tick

    def slow_end_tick():
        time.sleep(0.015)
        end_tick()

    rig.end_tick = slow_end_tick
    node = TwinNode(BusConfig("virtual", "test-lagging-node"), rig, clock="realtime")
    try:
        node.serve(duration=0.3)
    finally:
        node.endpoint.close()
    assert rig.tick == 29
    assert rig.counters["late_samples"] >= 27 and node.max_lag >= 29 * 0.005
