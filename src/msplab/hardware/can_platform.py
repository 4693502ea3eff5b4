"""The platform over any python-can bus: :class:`CanPlatform`, and what it shares with the twin node.

The bus is chosen by configuration only (:class:`BusConfig`: interface name, channel,
bitrate, options passed to ``can.Bus``): ``virtual`` in tests, ``serial`` for the PC's
RS-232 or Bluetooth link to the master node, ``socketcan``, ``pcan``, ``kvaser`` ... on a
rig. Nothing here knows which.

:class:`BusEndpoint` is one side's bus: a ``can.Notifier`` thread fills a queue, every
frame in and out goes to the CAN log (python-can's ``can.Logger``: ``.asc``, ``.blf``,
...), and frames that are not protocol messages are counted (``rx_errors``) and logged,
never fatal. Both the PC (:class:`CanPlatform`) and the twin node
(:mod:`msplab.hardware.node`) use it.

Lockstep
--------
With ``lockstep=True`` the bus partner is a twin node in simulated time: each
:meth:`~msplab.hardware.interface.PlatformInterface.read` sends ``TwinClock`` (advance one
sample) and collects the frames up to the node's ``TwinClockAck``. These two frames exist
only for the twin; a rig never sees them.
"""

from __future__ import annotations

import logging
import queue
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import can

from msplab.hardware.interface import FramePlatform, LinkError
from msplab.hardware.protocol import NODES, Frame, Mode, ProtocolError, decode, encode
from msplab.models.parameters import Parameters

log = logging.getLogger(__name__)

PROBE_TIMEOUT = 1.0
"""How long the PC waits for the master's NodeList, s (wall clock)."""
LOCKSTEP_TIMEOUT = 5.0
"""How long a lockstep PC waits for a TwinClockAck, s (wall clock)."""


@dataclass(frozen=True)
class BusConfig:
    """Which python-can bus to open (the only place an interface is named).

    Attributes
    ----------
    interface : str
        python-can interface name (``virtual``, ``serial``, ``socketcan``, ...).
    channel : str
        Channel (virtual channel name, serial device path, ``can0``, ...).
    bitrate : int or None
        Bit rate, bit/s, for interfaces that take one (serial: the baud rate).
    options : dict
        Further keyword arguments for ``can.Bus``.
    """

    interface: str = "virtual"
    channel: str = "msplab"
    bitrate: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    def open(self) -> can.BusABC:
        """Open the bus; errors name the configuration."""
        kwargs = dict(self.options)
        if self.bitrate is not None:
            kwargs["baudrate" if self.interface == "serial" else "bitrate"] = self.bitrate
        try:
            return can.Bus(interface=self.interface, channel=self.channel, **kwargs)
        except (can.CanError, ValueError, OSError, ImportError) as err:
            raise LinkError(f"cannot open python-can bus interface={self.interface!r} channel={self.channel!r} {kwargs}: {err}") from err

    @staticmethod
    def parse_options(items: Sequence[str]) -> dict[str, Any]:
        """``["key=value", ...]`` (CLI ``--bus-option``) as keyword arguments (ints and floats converted)."""
        options: dict[str, Any] = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not key:
                raise ValueError(f"bus option {item!r}: expected key=value")
            for kind in (int, float):
                try:
                    options[key] = kind(value)
                    break
                except ValueError:
                    continue
            else:
                options[key] = {"true": True, "false": False}.get(value.lower(), value)
        return options


class _Queue(can.Listener):
    def __init__(self) -> None:
        self.queue: queue.Queue = queue.Queue()

    def on_message_received(self, msg: can.Message) -> None:
        self.queue.put(msg)


class BusEndpoint:
    """One side of the link: a bus, its receive queue, its CAN log and its counters.

    Parameters
    ----------
    bus : can.BusABC or BusConfig
        An open bus (not closed here) or a configuration (opened and closed here).
    can_log : str, Path or None
        CAN log file for ``can.Logger`` (``.asc``, ``.blf``, ``.log``, ``.csv``...).
    clock : callable or None
        Timestamp source for logged frames, s (default ``time.time``); a lockstep side
        passes the simulated time so the log replays on the twin's timeline.

    Attributes
    ----------
    counters : collections.Counter
        ``rx_errors``: frames that are not protocol messages.
    """

    def __init__(self, bus: can.BusABC | BusConfig, can_log: str | Path | None = None, clock=None) -> None:
        self._owned = isinstance(bus, BusConfig)
        self.bus = bus.open() if isinstance(bus, BusConfig) else bus
        self.counters: Counter = Counter()
        self.clock = clock or time.time
        self._writer = can.Logger(str(can_log)) if can_log is not None else None
        self._rx = _Queue()
        self._notifier = can.Notifier(self.bus, [self._rx], timeout=0.05)

    def _log(self, msg: can.Message, is_rx: bool) -> None:
        if self._writer is not None:
            stamped = can.Message(
                timestamp=self.clock(), arbitration_id=msg.arbitration_id, data=msg.data, dlc=msg.dlc,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, is_rx=is_rx, channel=0,
            )
            self._writer.on_message_received(stamped)

    def send(self, frame: Frame) -> None:
        """Encode and send one frame (and log it)."""
        self.send_raw(encode(frame))

    def send_raw(self, msg: can.Message) -> None:
        """Send one CAN message as it is (and log it)."""
        self.bus.send(msg)
        self._log(msg, is_rx=False)

    def receive(self, timeout: float | None) -> Frame | None:
        """The next protocol frame within ``timeout`` s (0: only what is queued), or None.

        Frames that do not decode are counted, logged and skipped.
        """
        give_up = None if timeout is None else time.perf_counter() + timeout
        while True:
            left = None if give_up is None else max(give_up - time.perf_counter(), 0.0)
            try:
                msg = self._rx.queue.get_nowait() if left == 0 else self._rx.queue.get(timeout=left)
            except queue.Empty:
                return None
            self._log(msg, is_rx=True)
            try:
                return decode(msg)
            except ProtocolError as err:
                self.counters["rx_errors"] += 1
                log.warning("%s: %s", self.bus.channel_info, err)

    def queued(self) -> int:
        """Messages received and not yet taken by :meth:`receive` (each at most one frame)."""
        return self._rx.queue.qsize()

    def close(self) -> None:
        """Stop the receive thread, close the log (and the bus if it was opened here)."""
        self._notifier.stop()
        if self._writer is not None:
            self._writer.stop()
        if self._owned:
            self.bus.shutdown()


class _BusTransport:
    """A :class:`~msplab.hardware.interface.Transport` over a :class:`BusEndpoint`."""

    def __init__(self, bus, lockstep: bool, can_log) -> None:
        self.realtime = not lockstep
        self._tick = -1
        self.endpoint = BusEndpoint(bus, can_log, clock=self._sim_time if lockstep else None)
        self.counters = self.endpoint.counters
        self._started = False
        self._pending: list[Frame] = []

    @property
    def tick(self) -> int | None:
        return None if self.realtime else self._tick

    def _sim_time(self) -> float:
        return max(self._tick, 0) * 0.01

    def send(self, frame: Frame) -> None:
        self.endpoint.send(frame)

    def probe(self) -> Frame | None:
        self.endpoint.send(Frame("Probe", None, {"requester": 0}))
        give_up = time.perf_counter() + PROBE_TIMEOUT
        while (left := give_up - time.perf_counter()) > 0:
            frame = self.endpoint.receive(left)
            if frame is not None and frame.name == "NodeList":
                return frame
            if frame is not None:
                self._pending.append(frame)
        return None

    def receive_tick(self, timeout: float = 0.0) -> list[Frame]:
        frames, self._pending = self._pending, []
        if self.realtime:
            first = self.endpoint.receive(timeout) if not frames else None
            frames += [first] if first is not None else []
            while (frame := self.endpoint.receive(0)) is not None:
                frames.append(frame)
            return frames
        self.endpoint.send(Frame("TwinClock", None, {"samples": 1}))
        while True:
            frame = self.endpoint.receive(LOCKSTEP_TIMEOUT)
            if frame is None:
                raise LinkError(
                    f"no TwinClockAck within {LOCKSTEP_TIMEOUT} s on {self.endpoint.bus.channel_info}: is a "
                    "lockstep twin node (msplab node --clock lockstep) on this channel?"
                )
            if frame.name == "TwinClockAck":
                self._tick = int(frame.signals["tick"])
                return frames
            frames.append(frame)

    def close(self) -> None:
        self.endpoint.close()


class CanPlatform(FramePlatform):
    """The platform over a python-can bus (a rig's nodes or the twin node).

    Parameters
    ----------
    bus : can.BusABC or BusConfig
        The PC's bus (or link to the master node).
    params : Parameters, str or None
        Parameter set for the control variables sent on activation.
    cylinders : sequence of int
        Node ids to drive.
    mode : str or Mode
        ``"valve"`` or ``"reference"`` (onboard SLMC).
    buffer : float
        Reference buffer, s (reference mode; 0.5 s for the Bluetooth link).
    lockstep : bool
        The partner is a twin node in simulated time (see the module docstring).
    can_log : str, Path or None
        CAN log file (``.asc`` or ``.blf``).
    """

    def __init__(
        self,
        bus: can.BusABC | BusConfig,
        params: Parameters | str | None = None,
        cylinders: Sequence[int] = NODES,
        mode: str | Mode = Mode.VALVE,
        buffer: float = 0.0,
        lockstep: bool = False,
        can_log: str | Path | None = None,
    ) -> None:
        super().__init__(_BusTransport(bus, lockstep, can_log), params, cylinders, mode, buffer)
