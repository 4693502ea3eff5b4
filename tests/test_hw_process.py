"""The twin node as a separate process behind a serial (pty) link, the CLI, and the logs.

The cross-process link is a null modem of two pseudo-terminals (nothing leaves the machine)
with python-can's stock ``serial`` interface on both ends, the thesis's PC link. Sources:
the in-process twin runs the same firmware, so a lockstep run must match it bit for bit;
the logs must round-trip through python-can's ASC/BLF readers and the identification reader.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from msplab.cli import main
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.interface import TwinPlatform
from msplab.hardware.link import NullModem
from msplab.hardware.logs import read_can_log, write_platform_log
from msplab.hardware.loop import CylinderControllers, run
from msplab.identification.logs import read_log
from msplab.platform import make_controller
from msplab.platform.ship_io import PlatformReference, write_reference

# Real-time across processes: never beside the Dask campaign tests (their worker processes
# would starve it on 2 cores); xdist runs one group on one worker (--dist loadgroup).
pytestmark = pytest.mark.xdist_group("processes")

T = np.arange(300) * 0.01
SINE = 0.6 + 0.2 * np.sin(1.2 * T)[:, None] * np.array([1.0, 0.5, -0.5])
SERIAL = {"timeout": 0.01}


def slmc_bank():
    return CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])


def start_node(port, clock, tmp_path, *extra):
    cmd = [sys.executable, "-m", "msplab.cli", "node", "--interface", "serial", "--channel", port,
           "--bus-option", "timeout=0.01", "--clock", clock, "--can-log", str(tmp_path / "node.blf"), "--json", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert line.startswith("ready"), line + proc.stderr.read()
    return proc


def stop_node(proc):
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    return json.loads(out)


def test_lockstep_node_process_over_pty_matches_in_process(tmp_path):
    with NullModem() as link:
        proc = start_node(link.ports[1], "lockstep", tmp_path)
        try:
            with CanPlatform(BusConfig("serial", link.ports[0], options=SERIAL), lockstep=True,
                             can_log=tmp_path / "pc.asc") as interface:
                log = run(interface, slmc_bank(), SINE)
        finally:
            summary = stop_node(proc)
    direct = run(TwinPlatform("thesis"), slmc_bank(), SINE)
    np.testing.assert_array_equal(log.y, direct.y)
    assert summary["samples"] == 301 and summary["present"] == [1, 2, 3]
    # logs: PC's ASC, node's BLF and the decoded platform log tell the same story
    held = write_platform_log(log, tmp_path / "run.csv")
    platform = read_log(tmp_path / "run.csv")
    node_side = read_can_log(tmp_path / "node.blf")
    pc_side = read_can_log(tmp_path / "pc.asc")
    assert held == 0 and platform.x.shape == (300, 3)
    np.testing.assert_allclose(node_side.x[:300], platform.x, atol=1e-8)
    np.testing.assert_allclose(node_side.u_valve[:300], platform.u_valve, atol=1e-8)
    np.testing.assert_array_equal(pc_side.x, node_side.x)


@pytest.mark.realtime
def test_realtime_node_process_over_pty(tmp_path):
    with NullModem() as link:
        proc = start_node(link.ports[1], "realtime", tmp_path)
        try:
            with CanPlatform(BusConfig("serial", link.ports[0], options=SERIAL)) as interface:
                log = run(interface, slmc_bank(), SINE[:150])
        finally:
            summary = stop_node(proc)
    period = np.diff(log.wall)
    assert np.median(period) == pytest.approx(0.01, abs=2e-4)
    assert log.fresh.mean() > 0.9  # real time across processes on a loaded machine: most samples on time
    assert np.isfinite(log.u).all() and np.all((log.u >= 0) & (log.u <= 10))
    assert summary["samples"] > 150


def test_cli_run_over_virtual_can(tmp_path, capsys):
    ref = tmp_path / "ref.csv"
    zeros = np.zeros_like(T)
    write_reference(PlatformReference(T, zeros, zeros, zeros, SINE), ref)
    code = main(["run", "--backend", "can", "--reference", str(ref), "--duration", "2",
                 "--log", str(tmp_path / "run.csv"), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["samples"] == 200
    assert set(result["metrics"]) == {"p1", "p2", "p3", "heave", "pitch", "roll"}
    # The file's attitude columns are zero but its strokes move: heave is scored against what
    # the strokes show, so it tracks about as well as they do (a combination of them).
    m = result["metrics"]
    worst_stroke = max(m[p]["rms_aligned_mm"] for p in ("p1", "p2", "p3"))
    assert m["heave"]["rms_aligned_mm"] <= 1.5 * worst_stroke
    assert result["faults"]["missing"] == 0 and result["can_log"].endswith("run.asc")
    assert read_can_log(result["can_log"]).x.shape[1] == 3
    code = main(["run", "--backend", "twin", "--controller", "onboard", "--buffer", "0.5", "--reference", str(ref),
                 "--json"])
    assert code == 0
    assert json.loads(capsys.readouterr().out)["faults"]["watchdog_trips"] == 0
    assert main(["run", "--backend", "can", "--interface", "serial", "--channel", str(tmp_path / "none"),
                 "--reference", str(ref)]) == 2
    assert "cannot open python-can bus interface='serial'" in capsys.readouterr().err


def test_cli_node_needs_a_channel(capsys):
    assert main(["node", "--interface", "serial"]) == 2
    assert "--interface and --channel are required" in capsys.readouterr().err


def test_serial_link_carries_python_can_frames():
    # python-can's serial framing: 0xAA, 4-byte ms timestamp, DLC, 4-byte id, data, 0xBB
    with NullModem() as link:
        a = BusConfig("serial", link.ports[0], options=SERIAL).open()
        b = BusConfig("serial", link.ports[1], options=SERIAL).open()
        try:
            from msplab.hardware.protocol import Frame, decode, encode

            a.send(encode(Frame("ValveCommand", 2, {"valve_voltage": 6.25, "seq": 7})))
            give_up = time.time() + 2
            msg = None
            while msg is None and time.time() < give_up:
                msg = b.recv(0.1)
            frame = decode(msg)
            assert frame.node == 2 and frame.signals["valve_voltage"] == 6.25 and frame.signals["seq"] == 7
        finally:
            a.shutdown()
            b.shutdown()


def test_identify_reads_the_can_log_as_the_decoded_log(tmp_path, capsys):
    # One run writes the decoded platform log and the CAN traffic; both give the same log
    # and the same fit (the CAN log decoded through the DBC).
    ref = tmp_path / "ref.csv"
    t = np.arange(800) * 0.01
    strokes = 0.6 + 0.2 * np.sin(1.2 * t)[:, None] * np.array([1.0, 0.5, -0.5])
    zeros = np.zeros_like(t)
    write_reference(PlatformReference(t, zeros, zeros, zeros, strokes), ref)
    assert main(["run", "--backend", "can", "--reference", str(ref), "--duration", "8",
                 "--log", str(tmp_path / "run.csv"), "--json"]) == 0
    capsys.readouterr()
    decoded, csv = read_can_log(tmp_path / "run.asc"), read_log(tmp_path / "run.csv")
    np.testing.assert_allclose(decoded.x, csv.x, atol=1e-8)
    fits = []
    for path in ("run.asc", "run.csv"):
        assert main(["identify", str(tmp_path / path), "--method", "linear", "--cylinder", "3", "--json"]) == 0
        fits.append(json.loads(capsys.readouterr().out))
    assert fits[0]["Kv"] == pytest.approx(fits[1]["Kv"], rel=1e-6)
