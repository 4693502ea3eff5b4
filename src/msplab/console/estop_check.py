"""The emergency stop as the nodes see it: time from a press to each node's report of its closed valve.

Judged from the bus alone (a listener on the link, not the console's state): after the press,
the first ``Position`` frame of each node whose ``estop`` latch is set and whose
``valve_voltage`` (the valve the node held over the sample before) is 5 V, timed by the bus's
own timestamp of the frame (when the node sent it, python-can's ``Message.timestamp``: the
send time on a virtual bus, the interface's receive time on hardware), so a listener that
reads late does not add its own delay. Used by the
console's test and ``benchmarks/bench_estop.py``; on a rig, run it on a second interface of the
same bus.
"""

from __future__ import annotations

import time
from typing import Callable

import can

from msplab.hardware.protocol import NODES, VALVE_CLOSED, ProtocolError, decode


def node_closures(bus: can.BusABC, press: Callable[[], object], timeout: float = 0.5) -> dict[int, float]:
    """Call ``press()`` and return, per node id that reported in time, the seconds until it showed
    its latch and a closed valve (frame timestamps against ``time.time()`` just before the press).

    Frames received before the press are dropped first. Nodes missing from the result did not
    report a closed valve within ``timeout`` s.
    """
    while bus.recv(0) is not None:
        pass
    t0 = time.time()
    press()
    closed: dict[int, float] = {}
    while len(closed) < len(NODES) and (left := t0 + timeout - time.time()) > 0:
        msg = bus.recv(left)
        if msg is None:
            break
        try:
            frame = decode(msg)
        except ProtocolError:
            continue
        s = frame.signals
        if frame.name == "Position" and frame.node not in closed and s["estop"] and s["valve_voltage"] == VALVE_CLOSED:
            closed[frame.node] = msg.timestamp - t0
    return closed
