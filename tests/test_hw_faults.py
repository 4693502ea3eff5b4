"""Faults and bad input over the virtual CAN bus (lockstep twin node: deterministic, fast).

For each fault: what the platform did, that nothing unsafe was commanded (the invariant of
thesis 4.1.1: no valve open more than 20 ms after the last new command that reached its
node, judged by ``tests/bus_checker.py`` from the frames on the node's side of the link and
the PC's own CAN log, not from the firmware's records) and that nothing was lost from the
log (one row per sample). Each test draws its figure into ``$MSPLAB_FIGURES`` (default: pytest's tmp_path).
"""

import math
import os
from pathlib import Path

import tempfile

import can
import numpy as np
import pytest

from bus_checker import Sniffer, check_node_side, check_pc_side, read_log
from msplab.hardware import can_platform
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.faults import FaultyBus, LinkFaults
from msplab.hardware.firmware import HOLD_SAMPLES, EncoderGlitch, TwinRig
from msplab.hardware.interface import LinkError
from msplab.hardware.loop import ESTOP_SAMPLES, CylinderControllers, run
from msplab.hardware.node import TwinNode
from msplab.platform import make_controller

N = 300
T = np.arange(N) * 0.01
SINE = 0.6 + 0.2 * np.sin(1.2 * T)[:, None] * np.array([1.0, 0.5, -0.5])


def slmc_bank():
    return CylinderControllers([make_controller("slmc", "thesis", cylinder=i) for i in range(3)])


def over_bus(name, faults=None, controller="slmc", rig=None, mode="valve", buffer=0.0, reference=SINE, **run_kw):
    """Run over a virtual bus to a lockstep twin node, optionally through a FaultyBus.

    The rig gets ``bus_report`` (the checker on the node side's traffic, heard by a sniffer
    on the channel) and ``pc_violations`` (the checker on the PC's CAN log).
    """
    rig = rig or TwinRig("thesis")
    config = BusConfig("virtual", f"faults-{name}")
    sniffer = Sniffer(config.channel)
    with tempfile.TemporaryDirectory() as tmp, TwinNode(config, rig):
        inner = config.open()
        bus = FaultyBus(inner, faults) if faults is not None else inner
        try:
            with CanPlatform(bus, "thesis", mode=mode, buffer=buffer, lockstep=True, can_log=Path(tmp) / "pc.asc") as interface:
                log = run(interface, slmc_bank() if controller == "slmc" else controller, reference, **run_kw)
        finally:
            if bus is not inner:
                bus.shutdown()
            inner.shutdown()
        rig.pc_violations = check_pc_side(read_log(Path(tmp) / "pc.asc"))
    rig.bus_report = check_node_side(sniffer.records())
    sniffer.close()
    return log, rig, (bus.counters if faults is not None else {})


def assert_safe(rig):
    """The bus checker found nothing on either side, and the nodes reported the valves the twin got."""
    report = rig.bus_report
    assert report.violations == [] and rig.pc_violations == []
    applied = rig.history.arrays()["valve"]
    for n, reported in report.reported.items():
        k = np.array(sorted(s for s in reported if 0 <= s < len(applied)))
        np.testing.assert_array_equal([reported[s] for s in k], applied[k, n - 1])


def figure(name, rig, log, title, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h = rig.history.arrays()
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    ax[0].plot(h["t"], h["x"], lw=1)
    ax[0].plot(log.t, log.r, "--", lw=0.7)
    ax[0].set_ylabel("stroke [m]")
    ax[1].plot(h["t"], h["valve"], lw=0.8)
    ax[1].set_ylabel("valve held [V]")
    ax[2].plot(log.t, log.fresh.sum(axis=1), lw=0.8, label="positions received this sample")
    ax[2].plot(log.t, log.timing_violation.sum(axis=1), lw=0.8, label="timing violations (as received by the PC)")
    ax[2].plot(log.t, log.watchdog_trip.sum(axis=1), lw=0.8, label="watchdog trips (as received by the PC)")
    ax[2].legend(fontsize=7)
    ax[2].set_xlabel("twin time [s]")
    fig.suptitle(title, fontsize=9)
    out = Path(os.environ.get("MSPLAB_FIGURES", tmp_path)) / f"hw_fault_{name}.png"
    fig.savefig(out)
    plt.close(fig)
    assert out.stat().st_size > 0


def test_link_lost_closes_every_valve_within_20_ms(tmp_path):
    log, rig, counters = over_bus("lost", LinkFaults(lost_after=1.0))
    assert len(log.t) == N  # every sample logged, positions marked missing
    assert not log.fresh[110:].any() and log.fresh[:100].all()
    h = rig.history.arrays()
    last = max(rig.bus_report.last_command.values())  # as heard on the bus, not the firmware's record
    assert last in range(99, 103)  # the link went at 1 s (sample 100)
    # the last command arrived in sample `last`; held over it and the next; closed 20 ms after it
    assert np.any(h["valve"][last] != 5.0)
    assert np.all(h["valve"][last + HOLD_SAMPLES :] == 5.0)
    assert h["t"][last + HOLD_SAMPLES] - h["t"][last] == pytest.approx(0.020)
    assert rig.nodes[0].counters["watchdog_trips"] == 1
    assert log.faults["stale_closed"] > 0  # the PC closed them too once positions stopped
    assert_safe(rig)
    figure("link_lost", rig, log, "link lost at 1 s: valves closed 20 ms after the last command", tmp_path)


def test_dropped_frames(tmp_path):
    log, rig, counters = over_bus("drop", LinkFaults(drop=0.2, seed=1))
    assert counters["dropped_tx"] > 100 and counters["dropped_rx"] > 100
    assert log.faults["missing"] == counters["dropped_rx"]  # every lost position is counted
    assert log.faults["timing_violations"] > 0
    assert len(log.t) == N
    assert_safe(rig)
    figure("dropped", rig, log, "20 % of frames dropped each way", tmp_path)


def test_duplicated_and_out_of_order_frames_are_discarded(tmp_path):
    log, rig, counters = over_bus("dup", LinkFaults(duplicate=0.3, reorder=0.1, seed=2))
    node = sum((n.counters for n in rig.nodes), start=type(rig.nodes[0].counters)())
    assert node["duplicates"] > 50 and node["out_of_order"] > 0
    assert log.faults["duplicates"] > 50 and log.faults["out_of_order"] > 0
    assert len(log.t) == N
    assert_safe(rig)
    figure("duplicated", rig, log, "30 % duplicated, 10 % held back one sample", tmp_path)


def test_bluetooth_jitter_needs_the_500_ms_buffer(tmp_path):
    # thesis 4.1.2: erratic Bluetooth delay; without a 500 ms reference buffer, continuous
    # timing violations. Jitter up to 400 ms on the link both ways.
    jitter = LinkFaults(delay=0.4, seed=3)
    bare, rig_bare, _ = over_bus("bt-bare", jitter, controller=None, mode="reference")
    buffered, rig_buf, _ = over_bus("bt-buf", jitter, controller=None, mode="reference", buffer=0.5)
    clean, rig_clean, _ = over_bus("bt-clean", None, controller=None, mode="reference", buffer=0.5)
    violations = lambda rig: sum(n.counters["timing_violations"] for n in rig.nodes)  # noqa: E731
    assert violations(rig_bare) > 100 and sum(n.counters["watchdog_trips"] for n in rig_bare.nodes) > 10
    assert violations(rig_buf) == 0
    # with the buffer the platform moves exactly as on a perfect link
    np.testing.assert_array_equal(rig_buf.history.arrays()["x"], rig_clean.history.arrays()["x"])
    assert len(buffered.t) == N and buffered.faults["missing"] > 0  # the PC's view is late, not the platform
    assert_safe(rig_bare)
    assert_safe(rig_buf)
    figure("bluetooth_bare", rig_bare, bare, "400 ms jitter, no buffer: violations, valves closing", tmp_path)
    figure("bluetooth_buffered", rig_buf, buffered, "400 ms jitter, 500 ms buffer: as on a clean link", tmp_path)


def test_encoder_glitch_is_held_back(tmp_path):
    glitch = EncoderGlitch(node=2, tick=150, counts=500)
    log, rig, _ = over_bus("glitch", rig=TwinRig("thesis", glitches=[glitch]))
    reference, rig_ref, _ = over_bus("glitch-ref")
    assert log.glitch[:, 1].sum() == 1 and log.glitch[150, 1]
    assert log.y[150, 1] - log.y_used[150, 1] == pytest.approx(500 * 15 * math.pi / 128e3, abs=0.01)
    # the glitch never reached the controller: its input moved at most 2 mm a sample (the raw
    # reading jumped 184 mm), and its command differed from the clean run's for one sample by
    # the stale reading only, where the glitch itself would have swung the valve by volts
    assert np.abs(np.diff(log.y_used[:, 1])).max() < 2e-3
    assert np.abs(log.u - reference.u).max() < 2.0
    ctrl = make_controller("slmc", "thesis", cylinder=1)
    fed = [ctrl.step(0.01 * k, y, log.r[k, 1:2]) for k, y in enumerate(log.y[:, 1])]
    ctrl.reset()
    held = [ctrl.step(0.01 * k, y, log.r[k, 1:2]) for k, y in enumerate(log.y_used[:, 1])]
    assert np.abs(np.subtract(fed, held)).max() > 4.0
    np.testing.assert_allclose(
        rig.history.arrays()["x"], rig_ref.history.arrays()["x"], atol=2e-3
    )
    assert_safe(rig)
    # a lasting offset (counts lost for good) is accepted after three consistent samples
    lasting = EncoderGlitch(node=2, tick=150, counts=500, samples=10_000)
    log2, rig2, _ = over_bus("glitch-lasting", rig=TwinRig("thesis", glitches=[lasting]))
    assert log2.glitch[:, 1].sum() == 2
    assert_safe(rig2)
    figure("encoder_glitch", rig, log, "500-count encoder spike on node 2 at 1.5 s, held back", tmp_path)


class Flaky:
    """SLMC bank that returns NaN at sample 50 and 12 V at sample 60."""

    preview = 1

    def __init__(self):
        self.inner = slmc_bank()
        self.k = 0

    def reset(self):
        self.inner.reset()
        self.k = 0

    def step(self, t, y, r):
        u = self.inner.step(t, y, r)
        self.k += 1
        if self.k == 51:
            return np.full(3, np.nan)
        if self.k == 61:
            return np.array([12.0, 5.0, 5.0])
        return u


def test_nan_and_out_of_range_commands_never_reach_the_bus(tmp_path):
    log, rig, _ = over_bus("nan", controller=Flaky())
    assert list(np.flatnonzero(log.rejected)) == [50, 60]
    assert np.all(log.u[[50, 60]] == 5.0)
    valves = rig.history.arrays()["valve"]
    assert np.all(valves[[50, 60]] == 5.0) and np.isfinite(valves).all()
    assert any("command rejected" in e for _, e in log.events)
    assert len(log.t) == N
    assert_safe(rig)
    figure("nan_command", rig, log, "NaN at 0.5 s, 12 V at 0.6 s: rejected, valves closed", tmp_path)


def test_emergency_stop(tmp_path):
    log, rig, _ = over_bus("estop", stop=lambda k, m: k == 100)
    assert len(log.t) == 101 + ESTOP_SAMPLES
    h = rig.history.arrays()
    assert np.all(h["valve"][100:] == 5.0) and np.any(h["valve"][99] != 5.0)
    assert log.estop[102:].all()
    assert all(n.estop for n in rig.nodes)
    assert log.faults["estops"] == 1
    assert_safe(rig)
    figure("estop", rig, log, "emergency stop at 1 s", tmp_path)


def test_malformed_frames_and_unknown_ids_are_counted_not_fatal():
    config = BusConfig("virtual", "faults-garbage")
    rig = TwinRig("thesis")
    injector = config.open()

    def garbage(k, m):
        if k in (20, 40):
            injector.send(can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False))
            injector.send(can.Message(arbitration_id=0x101, data=b"\x00", is_extended_id=False))  # short ValveCommand1
        return False

    sniffer = Sniffer(config.channel)
    with TwinNode(config, rig):
        with CanPlatform(config, "thesis", lockstep=True) as interface:
            log = run(interface, slmc_bank(), SINE, stop=garbage)
    injector.shutdown()
    rig.bus_report, rig.pc_violations = check_node_side(sniffer.records()), []
    sniffer.close()
    assert log.faults["rx_errors"] == 4  # the PC saw both kinds, twice
    assert rig.counters["rx_errors"] == 4  # and so did the master (reported in its Position frames)
    assert len(log.t) == N and log.faults["missing"] == 0
    assert_safe(rig)


def test_no_master_on_the_link(monkeypatch):
    monkeypatch.setattr(can_platform, "PROBE_TIMEOUT", 0.2)
    with CanPlatform(BusConfig("virtual", "faults-nobody"), lockstep=True) as interface:
        with pytest.raises(LinkError, match="did not answer the probe"):
            run(interface, slmc_bank(), SINE)
