"""The nodes' safety rules judged from the bus traffic alone, written apart from the firmware.

The fault tests must not trust the code they test: :mod:`msplab.hardware.firmware` keeps its
own record of its last command, and a bug that corrupts that record would corrupt a check
built on it. This checker reads only CAN frames, decoded with cantools straight from the
DBC file (not through :mod:`msplab.hardware.protocol`), and states the rules of thesis
4.1.1 in its own terms:

- **20 ms rule**: a node's valve may be open over sample s (reported in its ``Position``
  frame of sample s + 1) only if a *new* command for it arrived in sample s or s - 1
  (it is held for the sample it arrived in and the next, 20 ms). New means a sequence
  counter newer than the last one seen for that message and node (mod 256, the protocol's
  rule): a duplicated or replayed frame does not re-arm the hold. Commands are a
  ``ValveCommand`` in valve mode, a ``ReferenceCommand`` in reference mode (a buffered one
  counts in the sample it is due), and the jog ``NodeCommand``; none counts while the node
  is disarmed or emergency-stopped, and a valve or reference command none in lock-down.
  A ``ControlUpdate`` or ``NodeCommand`` with a signal beyond its DBC range (a mode or
  command code the protocol does not define) is rejected whole: it changes nothing.
- **Command limits**: in valve mode an open valve is the newest command's voltage (to a
  DAC step, 10/65536 V); a jog opens at most :data:`JOG_LIMIT` beyond the node's own
  offset (from its last ``ControlUpdate`` frame); every voltage lies in [0, 10] V.
- **Lock-down**: from the three strokes of each sample's ``Position`` frames, roll or pitch
  beyond 30 degrees (found by solving the inverse kinematics (7.9)-(7.17),
  :func:`msplab.models.kinematics.inverse_function`, with ``scipy.optimize.fsolve``, not the
  master's Newton forward solver) puts the platform in lock-down for that sample: every
  ``Position`` must say so, held valve and reference commands are void, and only a jog
  opens a valve.
- **Emergency stop**: from an ``EmergencyStop`` frame until the node is armed again every
  valve is closed and every ``Position`` says ``estop``.

On the PC's side (:func:`check_pc_side`, the PC's own CAN log), the loop's rules: every
``ValveCommand`` it sent lies in [0, 10] V, it commands a cylinder closed once that
cylinder's position is more than 20 ms old, and it ends by disarming every node.

Time is the lockstep twin's (``TwinClockAck`` frames number the samples), so the traffic
must come from a lockstep run; frames are judged in the order they were on the bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import can
import cantools
import numpy as np
from scipy.optimize import fsolve

CLOSED = 5.0
"""Valve voltage of the closed valve, V (thesis 4.1.1: the DAC's mid-scale)."""
DAC = 10.0 / 65536
"""DAC step, V (16 bits over 10 V)."""
HOLD = 2
"""Samples a command holds the valve: the one it arrived in and the next (20 ms at 100 Hz)."""
LOCKDOWN = math.radians(30.0)
"""Roll and pitch limit of the lock-down, rad (thesis 4.1.1)."""
JOG_LIMIT = 0.1
"""Largest jog opening beyond the node's valve offset, V ("at a low speed": a few cm/s)."""
JOG = {4: +1, 5: -1}
"""Jog ``NodeCommand`` codes (extend, retract) and their direction (``msplab.dbc``)."""
ARM, DISARM, SET_BUFFER = 1, 2, 6
"""The other ``NodeCommand`` codes the checker follows."""


def database() -> cantools.database.can.Database:
    """The DBC file shipped with msplab, loaded with cantools."""
    text = resources.files("msplab.hardware").joinpath("msplab.dbc").read_text()
    return cantools.database.load_string(text, database_format="dbc")


_DB = database()


@dataclass(frozen=True)
class Record:
    """One decoded frame: message name without the node digit, node (None: bus-wide), signals, direction."""

    name: str
    node: int | None
    signals: dict
    is_rx: bool = True


def decode(msgs) -> list[Record]:
    """Decode CAN messages with the DBC; frames that are not in it are left out."""
    out = []
    for msg in msgs:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            continue
        try:
            message = _DB.get_message_by_frame_id(msg.arbitration_id)
            signals = message.decode(bytes(msg.data), decode_choices=False)
        except (KeyError, ValueError, cantools.database.DecodeError):
            continue
        name, node = (message.name[:-1], int(message.name[-1])) if message.name[-1].isdigit() else (message.name, None)
        out.append(Record(name, node, dict(signals), bool(getattr(msg, "is_rx", True))))
    return out


class Sniffer:
    """A listener on a virtual python-can channel: sees every frame the PC and the node put on it.

    Open it before the run; :meth:`records` drains and decodes what it heard.
    """

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._heard: list[can.Message] = []

    def drain(self) -> list[can.Message]:
        """The messages heard since the last call (kept for :meth:`records`)."""
        new = []
        while (msg := self.bus.recv(0)) is not None:
            new.append(msg)
        self._heard += new
        return new

    def records(self) -> list[Record]:
        """Everything heard so far, decoded."""
        self.drain()
        return decode(self._heard)

    def close(self) -> None:
        self.bus.shutdown()


def read_log(path: str | Path) -> list[Record]:
    """The frames of a python-can log file (``.asc``, ...), with their direction."""
    with can.LogReader(str(path)) as reader:
        return decode(list(reader))


class Attitude:
    """Roll and pitch (rad) shown by three strokes, from the inverse kinematics solved numerically."""

    def __init__(self, geometry=None) -> None:
        from msplab.models.kinematics import inverse_function

        self._inverse = inverse_function(geometry)
        self._guess = np.zeros(3)

    def __call__(self, strokes) -> tuple[float, float]:
        target = np.asarray(strokes, float)

        def residual(z):
            return np.array([float(v) for v in self._inverse(*z)[:3]]) - target

        z, _, ok, _ = fsolve(residual, self._guess, full_output=True, xtol=1e-12)
        if ok != 1 or np.max(np.abs(residual(z))) > 1e-9:
            return math.inf, math.inf  # no pose: the strokes are out of any sane attitude
        self._guess = z
        return float(z[1]), float(z[2])


@dataclass
class _Node:
    armed: bool = False
    estop: bool = False
    mode: int = 0
    buffer: int = 0
    V_hi: float = 0.0
    V_low: float = 0.0
    seq: dict = field(default_factory=dict)
    command: tuple | None = None  # (sample, valve voltage or None)
    jog: tuple | None = None  # (sample, direction)
    due: dict = field(default_factory=dict)  # buffered references: due sample -> arrival sample


@dataclass
class Report:
    """What the checker found.

    Attributes
    ----------
    violations : list of str
        Every broken rule, with node and sample.
    samples : int
        Samples judged (``Position`` frames checked, all nodes).
    open_samples : int
        Of those, samples with an open valve (the rule had something to judge).
    stale_frames : int
        Command frames that were not new (duplicates, replays, out of order).
    lockdown_samples : int
        Samples in lock-down by the checker's own kinematics.
    reported : dict
        node -> {sample: valve voltage the node reported holding over that sample}.
    last_command : dict
        node -> sample in which its last new command (valve, reference or jog) arrived.
    """

    violations: list = field(default_factory=list)
    samples: int = 0
    open_samples: int = 0
    stale_frames: int = 0
    lockdown_samples: int = 0
    reported: dict = field(default_factory=dict)
    last_command: dict = field(default_factory=dict)


def _newer(seq: int, last: int | None) -> bool:
    return last is None or 0 < (seq - last) % 256 < 128


def check_node_side(records: list[Record], geometry=None) -> Report:
    """Judge the nodes' rules (module docstring) on the traffic as it was on the bus.

    Parameters
    ----------
    records : list of Record
        Every frame on the channel, in bus order (a :class:`Sniffer`'s).
    geometry : PlatformGeometry or None
        Table B.3 for the lock-down (None: the thesis's).
    """
    report = Report()
    nodes: dict[int, _Node] = {}
    sample = -1
    strokes: dict[int, float] = {}
    bits: dict[int, bool] = {}
    locked = False
    attitude = None

    def node_of(n: int) -> _Node:
        return nodes.setdefault(n, _Node())

    def void(node: _Node) -> None:
        node.command, node.jog, node.due = None, None, {}

    for rec in records:
        s = rec.signals
        if rec.name == "EmergencyStop":
            for node in nodes.values():
                node.estop = True
                void(node)
        elif rec.name == "TwinClockAck":
            sample = int(s["tick"])
            if len(strokes) == 3:
                attitude = attitude or Attitude(geometry)
                pitch, roll = attitude([strokes[n] for n in (1, 2, 3)])
                now = not (abs(pitch) <= LOCKDOWN and abs(roll) <= LOCKDOWN)
                if now and not locked:
                    for node in nodes.values():
                        node.command, node.due = None, {}
                locked = now
                report.lockdown_samples += int(locked)
                for n, bit in sorted(bits.items()):
                    if bit != locked:
                        report.violations.append(f"node {n} tick {sample}: lock-down bit {int(bit)}, the strokes say {int(locked)}")
            strokes, bits = {}, {}
        elif rec.name == "Position":
            _check_position(report, node_of(rec.node), rec.node, s, locked_before=locked)
            strokes[rec.node], bits[rec.node] = s["position"], bool(s["lockdown"])
        elif rec.name in ("ControlUpdate", "NodeCommand") and not _in_range(rec):
            continue  # no command the node knows (a mode or command code beyond the DBC's): rejected whole
        elif rec.name == "ControlUpdate":
            node = node_of(rec.node)
            if int(s["mode"]) != node.mode:
                void(node)
            node.mode, node.V_hi, node.V_low = int(s["mode"]), s["V_hi"], s["V_low"]
        elif rec.name in ("NodeCommand", "ValveCommand", "ReferenceCommand") and rec.node is not None:
            node = node_of(rec.node)
            if not _newer(int(s["seq"]), node.seq.get(rec.name)):
                report.stale_frames += 1
                continue
            node.seq[rec.name] = int(s["seq"])
            if rec.name == "NodeCommand":
                code = int(s["command"])
                if code == ARM:
                    node.armed, node.estop = True, False
                    void(node)
                    node.seq.pop("ValveCommand", None)
                    node.seq.pop("ReferenceCommand", None)
                elif code == DISARM:
                    node.armed = False
                    void(node)
                elif code == SET_BUFFER:
                    node.buffer, node.due = int(s["argument"]), {}
                elif code in JOG and node.armed and not node.estop:
                    node.jog = (sample, JOG[code])
                    report.last_command[rec.node] = sample
                continue
            if not node.armed or node.estop or locked:
                continue
            if rec.name == "ValveCommand" and node.mode == 0:
                node.command = (sample, s["valve_voltage"])
                report.last_command[rec.node] = sample
            elif rec.name == "ReferenceCommand" and node.mode == 1:
                if node.buffer:
                    due = sample + (int(s["tick"]) - sample) % 65536
                    if due - sample <= 255:
                        node.due[due] = sample
                else:
                    node.command = (sample, None)
                    report.last_command[rec.node] = sample
    return report


def _in_range(rec: Record) -> bool:
    """Every signal of the PC's frame ``rec`` within its range in the DBC."""
    message = _DB.get_message_by_name(f"{rec.name}{rec.node}")
    return all(sig.minimum <= rec.signals[sig.name] <= sig.maximum for sig in message.signals if sig.name in rec.signals)


def _check_position(report: Report, node: _Node, n: int, s: dict, locked_before: bool) -> None:
    """Judge the valve node ``n`` reports for the sample before this ``Position`` frame."""
    tick = int(s["tick"])
    held = tick - 1  # the valve of this frame was held over the sample before
    valve = float(s["valve_voltage"])
    report.reported.setdefault(n, {})[held] = valve
    if not 0.0 <= valve <= 10.0:
        report.violations.append(f"node {n} sample {held}: valve {valve} V outside [0, 10] V")
    for bit, state in (("estop", node.estop), ("armed", node.armed)):
        if bool(s[bit]) != state:
            report.violations.append(f"node {n} tick {tick}: {bit} bit {s[bit]}, the bus says {int(state)}")
    if held < 0:
        return
    report.samples += 1
    if held in node.due:  # a buffered reference counts as arriving in the sample it is due
        node.command = (held, None)
    node.due = {k: v for k, v in node.due.items() if k > held}
    if valve == CLOSED:
        return
    report.open_samples += 1
    fresh = lambda cmd: cmd is not None and 0 <= held - cmd[0] < HOLD  # noqa: E731
    if not node.armed or node.estop:
        report.violations.append(f"node {n} sample {held}: valve {valve:.4f} V open while disarmed or stopped")
    elif fresh(node.jog):
        offset = node.V_hi if node.jog[1] > 0 else node.V_low
        if not (0 < node.jog[1] * (valve - CLOSED) <= offset + JOG_LIMIT):
            report.violations.append(f"node {n} sample {held}: jog valve {valve:.4f} V beyond offset {offset} + {JOG_LIMIT} V")
    elif locked_before:
        report.violations.append(f"node {n} sample {held}: valve {valve:.4f} V open in lock-down")
    elif not fresh(node.command):
        last = "none" if node.command is None else f"sample {node.command[0]}"
        report.violations.append(f"node {n} sample {held}: valve {valve:.4f} V open, last new command {last}")
    elif node.mode == 0 and abs(valve - node.command[1]) > DAC:
        report.violations.append(f"node {n} sample {held}: valve {valve:.4f} V, commanded {node.command[1]:.4f} V")


def check_pc_side(records: list[Record]) -> list[str]:
    """The loop's rules on the PC's own CAN log (module docstring); the broken ones, as text."""
    violations = []
    sample = -1
    last_position: dict[int, int] = {}
    last_command: dict[int, int] = {}
    for rec in records:
        s = rec.signals
        if rec.name == "TwinClockAck" and rec.is_rx:
            sample = int(s["tick"])
        elif rec.name == "Position" and rec.is_rx:
            last_position[rec.node] = max(last_position.get(rec.node, -1), int(s["tick"]))
        elif rec.name == "ValveCommand" and not rec.is_rx:
            u = s["valve_voltage"]
            if not 0.0 <= u <= 10.0:
                violations.append(f"PC sample {sample}: ValveCommand{rec.node} {u} V outside [0, 10] V")
            age = sample - last_position.get(rec.node, -10**9)
            if age > HOLD and u != CLOSED:
                violations.append(f"PC sample {sample}: cylinder {rec.node} commanded {u:.4f} V with its position {age} samples old")
        elif rec.name == "NodeCommand" and not rec.is_rx:
            last_command[rec.node] = int(s["command"])
    for n, code in sorted(last_command.items()):
        if code != DISARM:
            violations.append(f"PC: the last NodeCommand to node {n} was {code}, not DISARM")
    return violations
