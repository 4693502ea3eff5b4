"""The operator console: its commands reach the nodes, and its emergency stop closes every valve
within 20 ms as the nodes themselves report it on the bus (not the console's own state).

The e-stop is judged by a separate listener on the same virtual bus
(:func:`msplab.console.estop_check.node_closures`): the time from the press to the arrival of
each node's first ``Position`` frame that shows its estop latch set and its valve held at 5 V
over the sample before (what the node drove, Position.valve_voltage).
"""

from __future__ import annotations

import itertools
import json
import shutil
import subprocess
import time
import urllib.error
import urllib.request

import can
import numpy as np
import pytest

from msplab.console.core import Console, ConsoleError
from msplab.console.estop_check import node_closures
from msplab.console.server import ConsoleServer
from msplab.hardware.protocol import NODES, decode
from msplab.models import kinematics

_channels = itertools.count()
ESTOP_LIMIT = 0.020


def _channel() -> str:
    return f"console-test-{next(_channels)}-{time.monotonic_ns()}"


def _wait(predicate, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def _tracking(console: Console, channel: str) -> None:
    """Connect to the real-time twin, arm, and track a 0.5 Hz heave sine (every valve open)."""
    console.command("connect", backend="twin", channel=channel)
    assert _wait(lambda: np.all(np.isfinite(console.strokes)))
    console.command("arm")
    bias = float(kinematics.forward(*console.strokes[:, None]).heave[0])  # start where it stands
    console.command("reference_sine", bias=bias, amplitude=0.1, frequency=0.5)
    console.command("engage")


def _node_reports(bus: can.BusABC, timeout: float) -> list:
    out, end = [], time.perf_counter() + timeout
    while (left := end - time.perf_counter()) > 0:
        msg = bus.recv(left)
        if msg is None:
            break
        frame = decode(msg)
        if frame.name == "Position":
            out.append((time.perf_counter(), frame))
    return out


@pytest.mark.realtime
def test_estop_closes_every_valve_within_20_ms(tmp_path):
    channel = _channel()
    console = Console("thesis", history=tmp_path / "history.jsonl")
    _tracking(console, channel)
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        time.sleep(1.0)
        before = _node_reports(listener, 0.1)
        valves = {f.node: f.signals["valve_voltage"] for _, f in before}
        assert set(valves) == set(NODES) and all(v != 5.0 for v in valves.values())  # all open: tracking
        closed = node_closures(listener, console.emergency_stop)
        assert set(closed) == set(NODES), f"nodes that reported a closed valve: {closed}"
        assert max(closed.values()) < ESTOP_LIMIT, closed
        # and they stay closed, whatever the console's worker does next
        after = _node_reports(listener, 0.2)
        assert after and all(f.signals["valve_voltage"] == 5.0 and f.signals["estop"] for _, f in after)
        with pytest.raises(ConsoleError, match="not armed"):
            console.command("raw_valve", node=1, voltage=7.0)
    finally:
        listener.shutdown()
        console.command("disconnect")
    history = [json.loads(line) for line in (tmp_path / "history.jsonl").read_text().splitlines()]
    assert [h["action"] for h in history][:4] == ["connect", "arm", "reference_sine", "engage"]
    assert history[-2]["action"] == "raw_valve" and not history[-2]["ok"] and "not armed" in history[-2]["error"]


def test_commands_reach_the_nodes():
    channel = _channel()
    console = Console("thesis")
    console.command("connect", backend="twin", channel=channel)
    try:
        assert _wait(lambda: np.all(np.isfinite(console.strokes)))
        with pytest.raises(ConsoleError, match="not armed"):
            console.command("control", node=2, phi=200.0)
        console.command("arm")
        rig = console._node.rig
        console.command("control", node=2, phi=180.0, V_hi=0.52)
        assert _wait(lambda: rig.nodes[1].V_hi == pytest.approx(0.52, abs=1e-3))
        assert rig.nodes[1].controller.settings.phi == pytest.approx(180.0, abs=0.5)  # the node's own SLMC
        with pytest.raises(ConsoleError, match="V_hi"):
            console.command("control", node=2, V_hi=7.0)
        # a raw valve voltage opens node 1's valve only (what the nodes report)
        console.command("raw_valve", node=1, voltage=6.5)
        assert _wait(lambda: console.status[0].valve == pytest.approx(6.5, abs=1e-3))
        assert console.status[1].valve == 5.0 and console.status[2].valve == 5.0
        assert _wait(lambda: console.strokes[0] > 0.65)  # and it moves out
        console.command("zero_valves")
        assert _wait(lambda: all(s.valve == 5.0 for s in console.status))
        console.command("set_initial", strokes=[0.6, 0.6, 0.6])  # back to holding, in reference mode
        assert console.state == "hold" and _wait(lambda: all(s.mode == 1 for s in console.status))
        assert _wait(lambda: abs(console.strokes[0] - 0.6) < 0.01)
        with pytest.raises(ConsoleError, match=r"\[0, 10\] V"):
            console.command("raw_valve", node=1, voltage=11.0)
        # engaging far from the reference's start is refused with what to do
        console.command("reference_sine", bias=0.9, amplitude=0.05, frequency=0.2)
        with pytest.raises(ConsoleError, match="set the initial strokes to"):
            console.command("engage")
        with pytest.raises(ConsoleError, match="disarm before zeroing"):
            console.command("zero_encoders")
        console.command("disarm")
        time.sleep(0.3)  # valves closed: at rest
        console.command("zero_encoders")
        assert _wait(lambda: np.all(np.abs(console.strokes) < 1e-3))  # the nodes count from zero now
        console.command("arm")  # and holding there does not move the platform
        time.sleep(0.5)
        assert np.all(np.abs(console.strokes) < 2e-3)
        with pytest.raises(ConsoleError, match="unknown action"):
            console.command("launch")
    finally:
        console.command("disconnect")


def _post(url: str, action: str, **args):
    request = urllib.request.Request(url + "api/" + action, data=json.dumps(args).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=5) as reply:
        return json.loads(reply.read())


@pytest.mark.realtime
def test_page_and_estop_over_http():
    channel = _channel()
    console = Console("thesis")
    with ConsoleServer(console, port=0) as server:
        assert server.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(server.url, timeout=5) as reply:
            assert b"EMERGENCY STOP" in reply.read()
        with pytest.raises(urllib.error.HTTPError) as err:
            _post(server.url, "arm")
        assert err.value.code == 400 and "not connected" in json.loads(err.value.read())["error"]
        with pytest.raises(urllib.error.HTTPError) as err:
            _post(server.url, "reference_sine", bias=0.6)
        assert err.value.code == 400 and "missing a required argument" in json.loads(err.value.read())["error"]
        _tracking(console, channel)
        listener = can.Bus(interface="virtual", channel=channel)
        try:
            time.sleep(0.5)
            closed = node_closures(listener, lambda: _post(server.url, "emergency_stop"))
            assert set(closed) == set(NODES) and max(closed.values()) < ESTOP_LIMIT, closed
            assert _post(server.url, "disarm")["state"] == "connected"
        finally:
            listener.shutdown()
            console.command("disconnect")


@pytest.mark.skipif(shutil.which("chromium") is None,
                    reason="headless Chromium not installed (Debian: apt-get install chromium)")
def test_page_shows_the_nodes_in_headless_chromium(tmp_path):
    channel = _channel()
    console = Console("thesis")
    console.command("connect", backend="twin", channel=channel)
    try:
        assert _wait(lambda: np.all(np.isfinite(console.strokes)))
        with ConsoleServer(console, port=0) as server:
            dom = subprocess.run(
                ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--no-first-run", f"--user-data-dir={tmp_path}", "--virtual-time-budget=3000", "--dump-dom", server.url],
                capture_output=True, text=True, timeout=60).stdout
        strokes = [float(x) for x in __import__("re").findall(r'<td class="stroke">([0-9.]+)</td>', dom)]
        assert len(strokes) == 3  # the page's script fetched the state and drew one row per node
        np.testing.assert_allclose(strokes, console.strokes, atol=2e-3)  # at rest, disarmed
    finally:
        console.command("disconnect")


def test_console_command_line(tmp_path, capsys):
    from msplab.cli import main

    history = tmp_path / "h.jsonl"
    assert main(["console", "--port", "0", "--backend", "twin", "--channel", _channel(), "--duration", "0.5",
                 "--history", str(history)]) == 0
    assert "msplab console on http://127.0.0.1:" in capsys.readouterr().out
    assert [json.loads(line)["action"] for line in history.read_text().splitlines()] == ["connect", "disconnect"]
    assert main(["console", "--port", "70000"]) == 2
