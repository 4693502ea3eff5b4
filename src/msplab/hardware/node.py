"""The digital-twin node: the master node (and its slaves) on the twin, speaking the protocol on a bus.

:class:`TwinNode` serves a :class:`~msplab.hardware.firmware.TwinRig` on a python-can bus:
in a thread for tests (``start``/``stop``, a ``virtual`` bus) or in the foreground of its
own process (``msplab node --interface serial --channel /dev/pts/N``), the master node
behind the PC link. The CAN bus between the master and its slaves is emulated inside the
rig (one process, one crystal); the PC link is the real python-can bus.

Clocks
------
``lockstep`` (simulated time)
    The node waits for the PC's ``TwinClock``: on it, it closes the current sample's
    command window (every frame received before the clock frame counts as arrived in
    that sample), integrates the twin one sample, broadcasts the new positions and
    answers ``TwinClockAck``. Deterministic and as fast as the link; the twin's timeline
    is the frame order.
``realtime``
    Samples on ``time.perf_counter`` deadlines every 10 ms; the command window closes
    :data:`COMMAND_WINDOW` after the broadcast. Frames arriving later count for the next
    sample, except an ``EmergencyStop``, which closes the valves for the present one
    (:class:`~msplab.hardware.firmware.TwinRig` integrates it again). A node that does not
    get the processor in time (a loaded PC) runs its samples late, back to back, and says
    so: the rig's ``late_samples`` counts samples begun more than one period after their
    deadline, :attr:`TwinNode.max_lag` is the worst lag, s. A rig's nodes are never late;
    the twin's timing figures are only the rig's while these stay 0.

Either way a ``Probe`` is answered at once with ``NodeList`` and an ``EmergencyStop`` acts
in the sample it arrives in. Frames that are not protocol messages are counted (the
master's ``rx_errors``, reported in its ``Position`` frames) and never stop the node.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from msplab.hardware.can_platform import BusConfig, BusEndpoint
from msplab.hardware.firmware import SAMPLE_TIME, TwinRig
from msplab.hardware.protocol import Frame

COMMAND_WINDOW = 5.0e-3
"""Real time: how long after its broadcast a node takes PC commands for the same sample, s."""
CLOCKS = ("lockstep", "realtime")
"""Clock choices of :class:`TwinNode`."""


class TwinNode:
    """Serve a twin rig on a bus (module docstring).

    Parameters
    ----------
    bus : can.BusABC or BusConfig
        The PC link.
    rig : TwinRig
        The emulated nodes and twin.
    clock : str
        ``"lockstep"`` or ``"realtime"``.
    can_log : str, Path or None
        CAN log of the node's side of the link (twin timeline in lockstep).

    Attributes
    ----------
    max_lag : float
        Real time: the latest a sample began after its deadline, s (module docstring).
    """

    def __init__(self, bus: can.BusABC | BusConfig, rig: TwinRig, clock: str = "lockstep", can_log: str | Path | None = None):
        if clock not in CLOCKS:
            raise ValueError(f"clock = {clock!r}: allowed {', '.join(CLOCKS)}")
        self.rig = rig
        self.clock = clock
        sim_time = (lambda: max(rig.tick, 0) * SAMPLE_TIME) if clock == "lockstep" else None
        self.endpoint = BusEndpoint(bus, can_log, clock=sim_time)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.max_lag = 0.0

    def _broadcast(self, frames: list[Frame]) -> None:
        for frame in frames:
            if frame.name != "LockDown":  # master-to-slave traffic stays on the rig's CAN bus
                self.endpoint.send(frame)

    def _on_frame(self, frame: Frame) -> None:
        if frame.name == "TwinClock":
            if self.clock == "lockstep":
                self._advance(int(frame.signals["samples"]))
            return
        self._broadcast(self.rig.deliver(frame))

    def _advance(self, samples: int) -> None:
        for _ in range(samples):
            if self.rig.tick >= 0:
                self.rig.end_tick()
            self._broadcast(self.rig.begin_tick())
        self.endpoint.send(Frame("TwinClockAck", None, {"tick": max(self.rig.tick, 0)}))

    def _drain(self, until: float | None) -> None:
        """Handle frames until ``until`` (perf_counter s), or one batch if None.

        Past ``until`` (a real-time node running late) the frames already queued are still
        handled, no more: a late node takes the references that came in meanwhile instead of
        leaving them queued until they are past due.
        """
        while True:
            timeout = 0.05 if until is None else until - time.perf_counter()
            if timeout <= 0:
                for _ in range(self.endpoint.queued()):
                    self._handle(self.endpoint.receive(0))
                return
            self._handle(self.endpoint.receive(timeout))
            if until is None or self._stop.is_set():
                return

    def _handle(self, frame: Frame | None) -> None:
        """One received frame (None: nothing came) to the rig; the master's rx_errors follow the link's."""
        self.rig.counters["rx_errors"] = self.endpoint.counters["rx_errors"]
        if frame is not None:
            self._on_frame(frame)

    def serve(self, duration: float | None = None) -> None:
        """Run until :meth:`stop` (or ``duration`` s of wall time) in the calling thread."""
        give_up = None if duration is None else time.perf_counter() + duration
        try:
            if self.clock == "lockstep":
                while not self._stop.is_set() and (give_up is None or time.perf_counter() < give_up):
                    self._drain(None)
                return
            deadline = time.perf_counter()
            while not self._stop.is_set() and (give_up is None or deadline < give_up):
                lag = time.perf_counter() - deadline
                self.max_lag = max(self.max_lag, lag)
                if lag > SAMPLE_TIME:
                    self.rig.counters["late_samples"] += 1
                self._broadcast(self.rig.begin_tick())
                self._drain(deadline + COMMAND_WINDOW)
                self.rig.end_tick()
                deadline += SAMPLE_TIME
                self._drain(deadline)
        except BaseException as err:  # surfaced by stop() in the owning thread
            self.error = err
            raise

    def start(self) -> "TwinNode":
        """Serve in a daemon thread."""
        self._thread = threading.Thread(target=self.serve, name="msplab-twin-node", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask :meth:`serve` to return after the frame or sample in hand (safe from a signal handler)."""
        self._stop.set()

    def stop(self) -> None:
        """Stop serving, close the bus side; re-raise an error the serving thread hit."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.endpoint.close()
        if self.error is not None:
            raise self.error

    def __enter__(self) -> "TwinNode":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
