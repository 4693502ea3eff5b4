"""The one platform interface (ros2_control style) and its in-process digital twin.

A :class:`PlatformInterface` offers :meth:`~PlatformInterface.read` (a
:class:`Measurement`: node time, the strokes of the cylinders present, node status) and
:meth:`~PlatformInterface.write` (a :class:`Command`: valve voltages, or reference
positions for the nodes' onboard SLMC). :func:`msplab.hardware.loop.run` drives any
controller through any implementation:

- :class:`TwinPlatform`: the nodes' firmware (:mod:`msplab.hardware.firmware`) on the
  digital twin, frames passed as Python objects (no bus); simulated time, as fast as the
  twin integrates.
- :class:`~msplab.hardware.can_platform.CanPlatform`: the same protocol encoded through
  the DBC on any python-can bus (a rig, or the twin node of :mod:`msplab.hardware.node`).

Both are the PC's half of the protocol, :class:`FramePlatform`, over a different
transport, so what the in-process twin checks is what goes on the bus.
"""

from __future__ import annotations

import abc
import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from msplab.hardware.firmware import SAMPLE_TIME, TwinRig
from msplab.hardware.protocol import (
    DAC_MAX_CODE,
    DAC_STEP,
    NODES,
    SEQ_MODULUS,
    TICK_MODULUS,
    VALVE_CLOSED,
    Frame,
    Mode,
    NodeCommand,
    unwrap_tick,
)
from msplab.models.parameters import Parameters, resolve
from msplab.platform.controller import ControllerError
from msplab.platform.slmc import SLMC, SLMCSettings


class HardwareError(RuntimeError):
    """The platform cannot be driven as asked (link, nodes); the message says what and where."""


class LinkError(HardwareError):
    """No answer on the link within the stated time."""


class NodeMissingError(HardwareError):
    """A node the run needs did not answer the master's probe."""


class CommandError(ValueError):
    """A command that must not reach the bus (non-finite, out of range, wrong shape or mode)."""


@dataclass(frozen=True)
class NodeStatus:
    """What one node reported with its last position.

    Attributes
    ----------
    node : int
        Node id.
    armed, lockdown, timing_violation, watchdog_trip, estop, index_pulse : bool
        Status bits of the ``Position`` frame (see ``msplab.dbc``).
    mode : int
        0 valve voltage, 1 reference position.
    valve : float
        Valve voltage the node held over the sample before this position, V.
    rx_errors : int
        Malformed or unknown frames the node has seen (mod 256).
    """

    node: int
    armed: bool
    lockdown: bool
    timing_violation: bool
    watchdog_trip: bool
    estop: bool
    index_pulse: bool
    mode: int
    valve: float
    rx_errors: int


@dataclass(frozen=True)
class Measurement:
    """One sample as the PC sees it (n cylinders in the interface's order).

    Attributes
    ----------
    t : float
        Node time of the sample, s (tick times 10 ms; NaN before any position).
    tick : int
        Node sample number (unwrapped; -1 before any position).
    strokes : ndarray, shape (n,)
        Latest measured strokes, m from the retracted end; NaN where none arrived yet.
    fresh : ndarray of bool, shape (n,)
        The stroke is from this sample (False: the node's position did not arrive).
    status : tuple of NodeStatus or None, length n
        Latest status of each node (None: never heard).
    """

    t: float
    tick: int
    strokes: np.ndarray
    fresh: np.ndarray
    status: tuple

    def flag(self, name: str) -> np.ndarray:
        """A status bit of every node as a bool array of shape (n,) (False where unheard)."""
        return np.array([bool(s is not None and getattr(s, name)) for s in self.status])


@dataclass(frozen=True)
class Command:
    """What the PC sends for one sample; exactly one of ``valve``, ``reference`` is set.

    Attributes
    ----------
    valve : ndarray, shape (n,), or None
        Valve voltages, V in [0, 10] (5 V closed).
    reference : ndarray, shape (P, n), or None
        Stroke reference preview for the onboard controllers, m: row 0 for this sample
        (the onboard SLMC reads only row 0).
    """

    valve: np.ndarray | None = None
    reference: np.ndarray | None = None


def check_command(command: Command, n: int, mode: Mode, stroke: float) -> Command:
    """``command`` as float arrays, or :class:`CommandError` naming the cylinder and value.

    Parameters
    ----------
    command : Command
    n : int
        Number of cylinders.
    mode : Mode
        The interface's command mode.
    stroke : float
        Cylinder stroke, m (references must lie in [0, stroke]).
    """
    if (command.valve is None) == (command.reference is None):
        raise CommandError("Command needs exactly one of valve (V) and reference (m)")
    if command.valve is not None:
        if mode != Mode.VALVE:
            raise CommandError("valve command on an interface in reference-position mode")
        u = np.asarray(command.valve, float).reshape(-1)
        if u.shape != (n,):
            raise CommandError(f"valve command has {u.size} values: expected {n} (one per cylinder)")
        bad = np.flatnonzero(~np.isfinite(u) | (u < 0.0) | (u > 10.0))
        if bad.size:
            i = bad[0]
            raise CommandError(f"valve command for cylinder {i + 1} is {float(u[i])!r} V: must be finite and in [0, 10] V")
        return Command(valve=u)
    if mode != Mode.REFERENCE:
        raise CommandError("reference command on an interface in valve-voltage mode")
    r = np.asarray(command.reference, float)
    r = r.reshape(-1, n) if r.ndim < 2 and r.size % n == 0 else r
    if r.ndim != 2 or r.shape[1] != n or r.shape[0] < 1:
        raise CommandError(f"reference preview has shape {np.shape(command.reference)}: expected (P, {n}) m")
    bad = np.argwhere(~np.isfinite(r) | (r < 0.0) | (r > stroke))
    if bad.size:
        j, i = bad[0]
        raise CommandError(
            f"reference for cylinder {i + 1}, {j} samples ahead, is {float(r[j, i])!r} m: must be finite and in [0, {stroke}] m"
        )
    return Command(reference=r)


class PlatformInterface(abc.ABC):
    """The platform as a controller sees it (ros2_control's hardware interface).

    Attributes
    ----------
    params : Parameters
        The parameter set (stroke for the reference check, control variables).
    cylinders : tuple of int
        Node ids of the cylinders driven, in the order of every array.
    mode : Mode
        Valve-voltage or reference-position mode.
    realtime : bool
        Samples come at the wall-clock rate (the loop must keep time); False: each
        :meth:`read` advances simulated time one sample.
    counters : collections.Counter
        Faults the PC side has seen (``rx_errors``, ``missing``, ``duplicates``, ...).
    """

    params: Parameters
    cylinders: tuple[int, ...]
    mode: Mode
    realtime: bool
    sample_time: float = SAMPLE_TIME
    counters: Counter

    @abc.abstractmethod
    def activate(self) -> None:
        """Find the nodes, send their control variables and mode, arm them."""

    @abc.abstractmethod
    def read(self, timeout: float = 0.0) -> Measurement:
        """The next sample (simulated time) or the latest one (real time).

        In real time, wait up to ``timeout`` s for a new position of every cylinder.
        """

    @abc.abstractmethod
    def write(self, command: Command) -> None:
        """Send one sample's command; :class:`CommandError` before anything is sent if it is bad."""

    def reference_backlog(self) -> int:
        """Buffered reference mode: samples of the stream the nodes' buffer lacks beyond the next
        row (a PC that fell behind writes this many more rows now); 0 otherwise."""
        return 0

    @abc.abstractmethod
    def emergency_stop(self) -> None:
        """Close every valve now and latch the nodes until re-armed."""

    @abc.abstractmethod
    def deactivate(self) -> None:
        """Disarm the nodes (valves closed)."""

    def close(self) -> None:
        """Release the transport (bus, rig)."""

    def __enter__(self) -> "PlatformInterface":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Transport(Protocol):
    """How a :class:`FramePlatform` reaches the nodes."""

    realtime: bool
    counters: Counter
    tick: int | None
    """The nodes' current sample if the transport knows it (simulated time), else None."""

    def send(self, frame: Frame) -> None:
        """Send one frame to the nodes."""

    def probe(self) -> Frame | None:
        """Ask the master for its node list; the ``NodeList`` frame, or None if none came."""

    def receive_tick(self, timeout: float = 0.0) -> list[Frame]:
        """The frames of the next sample (simulated time), or (real time) what arrived so far,
        waiting up to ``timeout`` s for the first frame if nothing is queued."""

    def close(self) -> None:
        """Release the link."""


class FramePlatform(PlatformInterface):
    """The PC's half of the protocol over a :class:`Transport`.

    Parameters
    ----------
    transport : Transport
    params : Parameters, str or None
        Parameter set whose Table 7.1 values (and linear model for c1, c2) are sent to the
        nodes as control variables (None: ``"thesis"``).
    cylinders : sequence of int
        Node ids to drive (default all three).
    mode : str or Mode
        ``"valve"`` (the PC's controller sends valve voltages) or ``"reference"``
        (the nodes' onboard SLMC tracks the references the PC sends).
    buffer : float
        Reference buffer, s (0 off; the thesis's Bluetooth link needs 0.5 s). Only in
        reference mode: the references form one stream, the first tagged for the node's
        sample this far ahead of the PC's and each later one for the sample after the
        one before, so the platform runs the reference ``buffer`` late and link jitter
        or a stalled PC below ``buffer`` costs nothing (the PC catches up by writing
        :meth:`reference_backlog` extra rows).
    """

    def __init__(
        self,
        transport: Transport,
        params: Parameters | str | None = None,
        cylinders: Sequence[int] = NODES,
        mode: str | Mode = Mode.VALVE,
        buffer: float = 0.0,
    ) -> None:
        self.transport = transport
        self.params = resolve(params)
        self.cylinders = tuple(int(c) for c in cylinders)
        bad = [c for c in self.cylinders if c not in NODES]
        if bad or not self.cylinders or len(set(self.cylinders)) != len(self.cylinders):
            raise ValueError(f"cylinders = {list(cylinders)}: must be distinct node ids from {list(NODES)}")
        self.mode = Mode[mode.upper()] if isinstance(mode, str) else Mode(mode)
        if not (math.isfinite(buffer) and 0.0 <= buffer <= 2.5):
            raise ValueError(f"buffer = {buffer!r} s: must be in [0, 2.5] s")
        if buffer and self.mode != Mode.REFERENCE:
            raise ValueError("the reference buffer needs reference mode (mode='reference')")
        self.buffer_samples = int(round(buffer / SAMPLE_TIME))
        self.realtime = transport.realtime
        self.counters = transport.counters
        self.present: tuple[int, ...] = ()
        self._seq: Counter = Counter()
        self._latest: dict[int, tuple[int, float, NodeStatus]] = {}
        self._tick = -1
        self._sync: tuple[int, float] | None = None
        self._stream_due: int | None = None
        self.control: dict[int, dict[str, float]] = {}
        """Per node id, the control variables last sent (phi, c1, c2, V_hi, V_low), from :meth:`activate` on."""

    def _next_seq(self, key: str) -> int:
        seq = self._seq[key] % SEQ_MODULUS
        self._seq[key] += 1
        return seq

    def _send(self, name: str, node: int | None, signals: dict) -> None:
        if name in ("ValveCommand", "ReferenceCommand", "NodeCommand"):
            signals = {**signals, "seq": self._next_seq(f"{name}{node}")}
        self.transport.send(Frame(name, node, signals))

    def activate(self) -> None:
        """Probe, check the cylinders are present, send control variables, buffer and arm."""
        reply = self.transport.probe()
        if reply is None:
            raise LinkError("the master node did not answer the probe (no NodeList frame): is a node on the link?")
        mask = int(reply.signals["present_mask"])
        self.present = tuple(n for n in NODES if mask & (1 << (n - 1)))
        missing = [c for c in self.cylinders if c not in self.present]
        if missing:
            raise NodeMissingError(
                f"node(s) {missing} did not answer the master's probe; present: {list(self.present)}; "
                f"run with cylinders={list(self.present)} or check the CAN wiring"
            )
        single = self.present == (1,)
        self._stream_due = None
        for c in self.cylinders:
            s = SLMC.from_params(self.params, cylinder=None if single else c - 1).settings
            self.control[c] = {"phi": s.phi, "c1": s.c1, "c2": s.c2, "V_hi": s.V_hi, "V_low": s.V_low}
            self._send("ControlUpdate", c, {**self.control[c], "mode": int(self.mode)})
            self._send("NodeCommand", c, {"command": NodeCommand.SET_BUFFER, "argument": self.buffer_samples})
            self._send("NodeCommand", c, {"command": NodeCommand.ARM, "argument": 0})

    def read(self, timeout: float = 0.0) -> Measurement:
        """The next (simulated time) or latest (real time) positions of the cylinders.

        Parameters
        ----------
        timeout : float
            Real time: wait up to this long (s) until every cylinder's position of a new
            sample has arrived.
        """
        fresh = np.zeros(len(self.cylinders), bool)
        give_up = time.perf_counter() + timeout
        self._receive(self.transport.receive_tick(timeout), fresh)
        while self.realtime and not fresh.all() and (left := give_up - time.perf_counter()) > 0:
            self._receive(self.transport.receive_tick(left), fresh)
        return self._measurement(fresh)

    def _receive(self, frames: list[Frame], fresh: np.ndarray) -> None:
        """Take the newest ``Position`` of each cylinder from ``frames`` (marks ``fresh``)."""
        for frame in frames:
            if frame.name != "Position" or frame.node not in self.cylinders:
                continue
            s = frame.signals
            near = self._latest[frame.node][0] if frame.node in self._latest else max(self._tick, 0)
            tick = unwrap_tick(int(s["tick"]), near)
            if frame.node in self._latest and tick <= self._latest[frame.node][0]:
                self.counters["duplicates" if tick == self._latest[frame.node][0] else "out_of_order"] += 1
                continue
            i = self.cylinders.index(frame.node)
            if fresh[i]:
                self.counters["skipped"] += 1
            fresh[i] = True
            status = NodeStatus(
                frame.node, bool(s["armed"]), bool(s["lockdown"]), bool(s["timing_violation"]),
                bool(s["watchdog_trip"]), bool(s["estop"]), bool(s["index_pulse"]), int(s["mode"]),
                float(s["valve_voltage"]), int(s["rx_errors"]),
            )
            self._latest[frame.node] = (tick, float(s["position"]), status)

    def _measurement(self, fresh: np.ndarray) -> Measurement:
        """The PC's sample: the transport's tick (simulated time); in real time the newest
        node tick, carried on by the wall clock while positions are late (so a late link
        does not make the PC's clock late)."""
        ticks = [self._latest[c][0] for c in self.cylinders if c in self._latest]
        if self.transport.tick is not None:
            self._tick = self.transport.tick
        elif ticks:
            now = time.perf_counter()
            clock = -1 if self._sync is None else self._sync[0] + int((now - self._sync[1]) / SAMPLE_TIME)
            if max(ticks) >= clock:  # the nodes are on time: follow them
                self._sync, clock = (max(ticks), now), max(ticks)
            self._tick = clock
        fresh &= np.array([c in self._latest and self._latest[c][0] == self._tick for c in self.cylinders])
        self.counters["missing"] += int((~fresh).sum())
        strokes = np.array([self._latest[c][1] if c in self._latest else math.nan for c in self.cylinders])
        status = tuple(self._latest[c][2] if c in self._latest else None for c in self.cylinders)
        t = self._tick * SAMPLE_TIME if self._tick >= 0 else math.nan
        return Measurement(t, self._tick, strokes, fresh, status)

    def write(self, command: Command) -> None:
        """Send valve voltages or references (checked first: nothing bad reaches the bus).

        With the reference buffer every row of ``command.reference`` is the stream's next
        sample (a row due no later than the current sample is late: dropped and counted
        as ``late_references``); without it only row 0, for this sample.
        """
        command = check_command(command, len(self.cylinders), self.mode, self.params.actuator.stroke)
        if command.valve is not None:
            for c, u in zip(self.cylinders, command.valve):
                self._send("ValveCommand", c, {"valve_voltage": _dac_safe(u)})
            return
        if not self.buffer_samples:
            for c, x in zip(self.cylinders, command.reference[0]):
                self._send("ReferenceCommand", c, {"reference": x, "tick": self._tick % TICK_MODULUS})
            return
        due = self._tick + self.buffer_samples if self._stream_due is None else self._stream_due
        for row in command.reference:
            if due <= self._tick:
                self.counters["late_references"] += 1
            else:
                for c, x in zip(self.cylinders, row):
                    self._send("ReferenceCommand", c, {"reference": x, "tick": due % TICK_MODULUS})
            due += 1
        self._stream_due = due

    def reference_backlog(self) -> int:
        """Samples up to ``buffer`` ahead of the current one that the stream has not reached
        beyond the next row (0 without the buffer, before the first write, or on time)."""
        if not self.buffer_samples or self._stream_due is None:
            return 0
        return max(self._tick + self.buffer_samples - self._stream_due, 0)

    def jog(self, cylinder: int, direction: int) -> None:
        """The manual buttons: jog ``cylinder`` (node id) out (+1) or in (-1) at low speed for 20 ms.

        Works in lock-down too (the only way to move then); repeat every sample to keep moving.
        """
        if cylinder not in self.cylinders or direction not in (1, -1):
            raise CommandError(f"jog({cylinder!r}, {direction!r}): cylinder must be one of {list(self.cylinders)}, direction +1 or -1")
        command = NodeCommand.JOG_EXTEND if direction > 0 else NodeCommand.JOG_RETRACT
        self._send("NodeCommand", cylinder, {"command": command, "argument": 0})

    def send_control(self, cylinder: int, **changes: float) -> None:
        """Send node ``cylinder`` new control variables (``phi``, ``c1``, ``c2``, ``V_hi``, ``V_low``;
        the others as last sent), as the thesis's GUI does; after :meth:`activate`.

        Raises
        ------
        CommandError
            For a cylinder not driven, an unknown name, or a value the SLMC does not take.
        """
        if cylinder not in self.control:
            raise CommandError(f"send_control: cylinder {cylinder!r} is not an armed cylinder of {list(self.cylinders)}")
        unknown = sorted(set(changes) - set(self.control[cylinder]))
        if unknown:
            raise CommandError(f"send_control: unknown control variable(s) {unknown}; allowed {sorted(self.control[cylinder])}")
        values = {**self.control[cylinder], **{k: float(v) for k, v in changes.items()}}
        try:
            SLMCSettings(**{k: values[k] for k in ("phi", "c1", "c2", "V_hi", "V_low")})
        except ControllerError as err:
            raise CommandError(f"send_control to node {cylinder}: {err}") from None
        self.control[cylinder] = values
        self._send("ControlUpdate", cylinder, {**values, "mode": int(self.mode)})

    def set_mode(self, mode: str | Mode) -> None:
        """Switch every driven node to valve-voltage or reference-position mode (their commands are
        dropped: the next :meth:`write` must be of the new mode); after :meth:`activate`."""
        mode = Mode[mode.upper()] if isinstance(mode, str) else Mode(mode)
        if self.buffer_samples and mode != Mode.REFERENCE:
            raise CommandError("set_mode: the reference buffer needs reference mode")
        self.mode = mode
        for c in self.cylinders:
            self._send("ControlUpdate", c, {**self.control[c], "mode": int(mode)})

    def zero_encoder(self, cylinder: int) -> None:
        """Zero node ``cylinder``'s encoder count at its present position."""
        if cylinder not in self.cylinders:
            raise CommandError(f"zero_encoder: cylinder {cylinder!r} is not one of {list(self.cylinders)}")
        self._send("NodeCommand", cylinder, {"command": NodeCommand.ZERO_ENCODER, "argument": 0})

    def emergency_stop(self) -> None:
        """Broadcast ``EmergencyStop``: every node closes its valve and latches."""
        self.transport.send(Frame("EmergencyStop", None, {"source": 0}))

    def deactivate(self) -> None:
        """Disarm every driven node."""
        for c in self.cylinders:
            self._send("NodeCommand", c, {"command": NodeCommand.DISARM, "argument": 0})

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()


def _dac_safe(u: float) -> float:
    """A checked valve voltage as the DBC signal takes it (10 V is the DAC's top code)."""
    return min(u, DAC_MAX_CODE * DAC_STEP)


class _RigTransport:
    """Frames handed straight to a :class:`TwinRig` (no encoding, no bus)."""

    realtime = False

    @property
    def tick(self) -> int:
        return self.rig.tick

    def __init__(self, rig: TwinRig) -> None:
        self.rig = rig
        self.counters: Counter = Counter()
        self._replies: list[Frame] = []

    def send(self, frame: Frame) -> None:
        self._replies += self.rig.deliver(frame)

    def probe(self) -> Frame | None:
        return self.rig.deliver(Frame("Probe", None, {"requester": 0}))[0]

    def receive_tick(self, timeout: float = 0.0) -> list[Frame]:
        if self.rig.tick >= 0:
            self.rig.end_tick()
        frames, self._replies = self._replies + self.rig.begin_tick(), []
        return frames

    def close(self) -> None:
        pass


class TwinPlatform(FramePlatform):
    """The digital twin in-process: the nodes' firmware on :class:`TwinRig`, no bus.

    Each :meth:`read` closes the previous sample's command window, integrates the twin one
    sample and returns the new positions (simulated time, as fast as possible).

    Parameters
    ----------
    params : Parameters, str or None
        Parameter set of the twin, the nodes and the control variables.
    cylinders : sequence of int
        Node ids to drive; ``(1,)`` with ``rig_cylinders=1`` is the single actuator.
    mode, buffer
        As :class:`FramePlatform`.
    rig_cylinders : int
        3 (platform) or 1 (single actuator on the master node).
    **rig_options
        Passed to :class:`TwinRig` (``silent``, ``glitches``, ``x0``, twin options).

    Attributes
    ----------
    rig : TwinRig
        The emulated nodes and twin (its ``history`` is the twin's timeline).
    """

    def __init__(
        self,
        params: Parameters | str | None = None,
        cylinders: Sequence[int] | None = None,
        mode: str | Mode = Mode.VALVE,
        buffer: float = 0.0,
        rig_cylinders: int = 3,
        **rig_options: Any,
    ) -> None:
        self.rig = TwinRig(params, rig_cylinders, **rig_options)
        if cylinders is None:
            cylinders = NODES[:rig_cylinders]
        super().__init__(_RigTransport(self.rig), params, cylinders, mode, buffer)


__all__ = [
    "Command", "CommandError", "FramePlatform", "HardwareError", "LinkError", "Measurement",
    "NodeMissingError", "NodeStatus", "PlatformInterface", "TwinPlatform", "VALVE_CLOSED", "check_command",
]
