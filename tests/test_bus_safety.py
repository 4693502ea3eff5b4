"""Safety from the bus traffic itself (``tests/bus_checker.py``), not from the firmware's records.

First the checker is shown to fail on traffic that breaks each rule (hand-written frame
sequences: a valve held 30 ms, a replayed frame re-arming the hold, a valve open in
lock-down, a valve other than commanded); then it judges real runs over the virtual bus
to the lockstep twin node, including a replayed command after the link is lost and a
lock-down, with the PC's own CAN log judged for the loop's rules.
"""

import math

import can
import numpy as np
import pytest

from bus_checker import CLOSED, Record, Sniffer, check_node_side, check_pc_side, database, read_log
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.interface import Command
from msplab.hardware.firmware import TwinRig
from msplab.hardware.loop import CylinderControllers, run
from msplab.hardware.node import TwinNode
from msplab.models.kinematics import inverse_function
from msplab.platform import make_controller

# --- the checker against hand-written traffic ---------------------------------------------


def _traffic(valves, commands, strokes=(0.6, 0.6, 0.6), nodes=(1,)):
    """Frames of a lockstep session: ARM, then per sample k the node's Position(k) reporting
    ``valves[k - 1]`` (held over sample k - 1), TwinClockAck(k), and the commands of sample k
    (``commands[k]``: list of (name, signals)). ``strokes``: per sample or constant."""
    out = []
    for n in nodes:
        out.append(Record("ControlUpdate", n, {"mode": 0, "V_hi": 0.5, "V_low": 0.55}))
        out.append(Record("NodeCommand", n, {"command": 1, "argument": 0, "seq": 0}))
    for k in range(len(valves) + 1):
        x = strokes[k] if isinstance(strokes, list) else strokes
        for i, n in enumerate(nodes):
            out.append(Record("Position", n, {
                "tick": k, "valve_voltage": valves[k - 1] if k else CLOSED, "position": x[i] if len(nodes) == 3 else 0.6,
                "armed": 1, "estop": 0, "lockdown": 0,
            }))
        out.append(Record("TwinClockAck", None, {"tick": k}))
        for name, signals in commands.get(k, []):
            out.append(Record(name, nodes[0], signals))
    return out


def _valve(u, seq):
    return ("ValveCommand", {"valve_voltage": u, "seq": seq})


def test_checker_passes_the_20_ms_hold_and_fails_a_third_sample():
    # a command in sample 2 holds the valve over samples 2 and 3 (20 ms), closed from 4
    commands = {2: [_valve(6.0, 0)]}
    good = check_node_side(_traffic([CLOSED, CLOSED, 6.0, 6.0, CLOSED], commands))
    assert good.violations == [] and good.open_samples == 2
    late = check_node_side(_traffic([CLOSED, CLOSED, 6.0, 6.0, 6.0], commands))
    assert late.violations == ["node 1 sample 4: valve 6.0000 V open, last new command sample 2"]


def test_checker_does_not_let_a_replayed_frame_re_arm_the_hold():
    replay = {2: [_valve(6.0, 0)], 4: [_valve(6.0, 0)]}  # the same frame (seq 0) again in sample 4
    report = check_node_side(_traffic([CLOSED, CLOSED, 6.0, 6.0, 6.0, 6.0], replay))
    assert report.stale_frames == 1
    assert report.violations[0] == "node 1 sample 4: valve 6.0000 V open, last new command sample 2"
    fresh = {2: [_valve(6.0, 0)], 4: [_valve(6.0, 1)]}
    assert check_node_side(_traffic([CLOSED, CLOSED, 6.0, 6.0, 6.0, 6.0], fresh)).violations == []
    wrapped = {2: [_valve(6.0, 255)], 3: [_valve(6.0, 0)]}  # 0 follows 255 (mod 256)
    assert check_node_side(_traffic([CLOSED, CLOSED, 6.0, 6.0, 6.0], wrapped)).violations == []


def test_checker_holds_the_valve_to_the_command_and_the_jog_to_its_offset():
    off = check_node_side(_traffic([CLOSED, 6.0 + 2 * 10 / 65536], {1: [_valve(6.0, 0)]}))
    assert off.violations == ["node 1 sample 1: valve 6.0003 V, commanded 6.0000 V"]
    jog = ("NodeCommand", {"command": 4, "argument": 0, "seq": 1})
    assert check_node_side(_traffic([CLOSED, 5.55], {1: [jog]})).violations == []
    fast = check_node_side(_traffic([CLOSED, 5.7], {1: [jog]}))
    assert fast.violations == ["node 1 sample 1: jog valve 5.7000 V beyond offset 0.5 + 0.1 V"]


def test_checker_finds_lock_down_from_the_strokes():
    # strokes of a 35 degree roll, from the inverse kinematics: beyond the 30 degree limit
    inverse = inverse_function()
    tilted = [float(v) for v in inverse(0.0, 0.0, math.radians(35.0))[:3]]
    level = [0.6, 0.6, 0.6]
    strokes = [level, tilted, tilted, tilted]
    commands = {1: [_valve(6.0, 0)], 2: [_valve(6.0, 1)]}
    report = check_node_side(_traffic([CLOSED, 6.0, 6.0], commands, strokes=strokes, nodes=(1, 2, 3)))
    # sample 1 is in lock-down: the valve commanded then is void, and the bits must say so
    assert "node 1 sample 1: valve 6.0000 V open in lock-down" in report.violations
    assert "node 1 tick 1: lock-down bit 0, the strokes say 1" in report.violations
    assert report.lockdown_samples == 3


# --- real runs over the virtual bus -------------------------------------------------------

T = np.arange(200) * 0.01
SINE = 0.6 + 0.2 * np.sin(1.2 * T)[:, None] * np.array([1.0, 0.5, -0.5])


def _bank():
    return CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])


def test_slmc_run_is_safe_on_the_bus_and_the_nodes_report_what_they_applied(tmp_path):
    sniffer = Sniffer("bus-safety-clean")
    rig = TwinRig("thesis")
    config = BusConfig("virtual", "bus-safety-clean")
    with TwinNode(config, rig):
        with CanPlatform(config, "thesis", lockstep=True, can_log=tmp_path / "pc.asc") as interface:
            log = run(interface, _bank(), SINE)
    report = check_node_side(sniffer.records())
    sniffer.close()
    assert report.violations == []
    assert report.samples == 3 * len(T) and report.open_samples > 0.9 * report.samples
    # what the nodes reported holding is what the twin was driven with (its own timeline)
    applied = rig.history.arrays()["valve"]
    for n in (1, 2, 3):
        reported = report.reported[n]
        np.testing.assert_array_equal([reported[k] for k in range(len(T))], applied[: len(T), n - 1])
    assert check_pc_side(read_log(tmp_path / "pc.asc")) == []
    assert log.faults["missing"] == 0


def test_replayed_command_after_the_link_is_lost_does_not_reopen_the_valve():
    """An attacker (or a stuck repeater) replays node 1's last ValveCommand frame, byte for
    byte, two samples after the PC stopped sending: the node must discard it (same seq) and
    keep the valve closed; the checker judges that from the bus."""
    sniffer = Sniffer("bus-safety-replay")
    rig = TwinRig("thesis")
    config = BusConfig("virtual", "bus-safety-replay")
    replayer = config.open()
    with TwinNode(config, rig):
        with CanPlatform(config, "thesis", lockstep=True) as interface:
            interface.activate()
            interface.read()
            for _ in range(3):
                interface.write(Command(valve=[6.5, 5.0, 5.0]))
                interface.read()
            last = [m for m in sniffer.drain() if m.arbitration_id == 0x101][-1]  # ValveCommand1
            interface.read()
            interface.read()  # two samples without a command: closed
            replayer.send(last)
            for _ in range(3):
                interface.read()
            interface.deactivate()
    replayer.shutdown()
    report = check_node_side(sniffer.records())
    sniffer.close()
    assert report.stale_frames == 1 and report.violations == []
    assert report.open_samples == 3 + 1  # three commands, the last held one more sample
    assert rig.nodes[0].counters["duplicates"] == 1
    valves = rig.history.arrays()["valve"][:, 0]
    assert np.all(valves[4:] == CLOSED)


def test_lockdown_over_the_bus_judged_from_the_strokes():
    # thesis 4.1.1: beyond 30 degrees valves zeroed and PC updates ignored until back under;
    # the PC keeps commanding a roll; the checker computes the attitude itself
    sniffer = Sniffer("bus-safety-lock")
    rig = TwinRig("thesis")
    config = BusConfig("virtual", "bus-safety-lock")
    with TwinNode(config, rig):
        with CanPlatform(config, "thesis", lockstep=True) as interface:
            interface.activate()
            interface.read()
            for _ in range(250):
                interface.write(Command(valve=[9.0, 1.0, 5.0]))
                if interface.read().flag("lockdown").all():
                    break
            for _ in range(10):
                interface.write(Command(valve=[9.0, 1.0, 5.0]))
                interface.read()
            for _ in range(2000):
                interface.jog(1, -1)
                if not interface.read().flag("lockdown").any():
                    break
            interface.deactivate()
    report = check_node_side(sniffer.records())
    sniffer.close()
    assert report.violations == []
    assert report.lockdown_samples > 10 and rig.counters["lockdowns"] == 1
    assert not rig.lockdown  # the jog brought it back


@pytest.mark.parametrize("age", [1, 2, 3])
def test_pc_side_checker_wants_stale_cylinders_closed(age):
    records = [Record("TwinClockAck", None, {"tick": 0}, True), Record("Position", 1, {"tick": 0}, True),
               Record("TwinClockAck", None, {"tick": age}, True),
               Record("ValveCommand", 1, {"valve_voltage": 6.0, "seq": 0}, False),
               Record("NodeCommand", 1, {"command": 2, "argument": 0, "seq": 0}, False)]
    found = check_pc_side(records)
    assert found == ([] if age <= 2 else [f"PC sample {age}: cylinder 1 commanded 6.0000 V with its position {age} samples old"])


def test_node_rejects_frames_it_cannot_apply_and_goes_on():
    """Frames no node can apply, put on the bus by hand between the PC's commands: a
    ControlUpdate1 of mode 3 and other offsets, one with phi = 0 (the SLMC wants phi > 0), and a
    NodeCommand1 of command 9 (the 2-bit mode and 8-bit command fields reach beyond the DBC's
    [0, 1] and [0, 6]). The node must neither die nor change: it broadcasts every sample, in
    valve mode, and its valve follows the PC's next commands, judged from the bus."""
    sniffer = Sniffer("bus-safety-reject")
    rig = TwinRig("thesis")
    config = BusConfig("virtual", "bus-safety-reject")
    injector = config.open()
    db = database()

    def raw(name, signals):
        message = db.get_message_by_name(name)
        return can.Message(arbitration_id=message.frame_id, data=message.encode(signals, strict=False), is_extended_id=False)

    control = {"phi": 320.0, "c1": 511.0, "c2": 17.5, "V_hi": 0.2, "V_low": 0.2}
    with TwinNode(config, rig):
        with CanPlatform(config, "thesis", lockstep=True) as interface:
            interface.activate()
            interface.read()
            interface.write(Command(valve=[6.5, 5.0, 5.0]))
            interface.read()
            injector.send(raw("ControlUpdate1", {**control, "mode": 3}))
            injector.send(raw("ControlUpdate1", {**control, "phi": 0.0, "mode": 0}))
            injector.send(raw("NodeCommand1", {"command": 9, "argument": 0, "seq": 200}))
            for _ in range(3):
                interface.write(Command(valve=[6.5, 5.0, 5.0]))
                interface.read()
            interface.read()
            interface.read()  # the last command's hold, then closed
            interface.deactivate()
    injector.shutdown()
    records = sniffer.records()
    sniffer.close()
    report = check_node_side(records)
    assert report.violations == []
    positions = [r.signals for r in records if r.name == "Position" and r.node == 1]
    ticks = [int(s["tick"]) for s in positions]
    assert ticks[:7] == list(range(7))  # one every sample
    assert {int(s["mode"]) for s in positions} == {0}
    # commands in samples 0 to 3 (after the reads of ticks 0 to 3), each held 20 ms: open over 0 to 4
    assert [k for k in range(6) if report.reported[1][k] != CLOSED] == [0, 1, 2, 3, 4]
    assert report.open_samples == 5
    assert rig.nodes[0].counters["rejected"] == 3 and rig.nodes[0].V_hi == rig.params.cylinders[0].V_hi
