"""The MPC + EKF run from generated C on the twin's nodes (issue 9), the preview from the reference buffer.

Sources: the Python :class:`~msplab.mpc.linear_mpc.LinearMPC` (the onboard controller must
give its commands to 1e-9 V along a closed loop on a twin off from the design: it is the
same controller with its QP and EKF compiled); the buffered stream the PC sent (the
preview a node hands its controller must be the stream's rows ahead); and the issue's
target for a preview controller against the SLMC's lag (raw RMS under a tenth of the
SLMC's), both run on board through the bus in lockstep.
"""

from __future__ import annotations

import numpy as np
import pytest

from msplab.cli import main
from msplab.codegen.onboard_mpc import OnboardMPC, build_set, write_onboard_mpc
from msplab.codegen.mpc import record_mpc_loop
from msplab.codegen.package import CodegenError
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.firmware import TwinRig
from msplab.hardware.interface import TwinPlatform
from msplab.hardware.loop import run as hardware_run
from msplab.hardware.node import TwinNode
from msplab.platform import make_controller

HORIZON = 20


@pytest.fixture(scope="module")
def platform_set(tmp_path_factory):
    """A built onboard set of the thesis platform's three cylinders, horizon 20."""
    directory = tmp_path_factory.mktemp("onboard") / "mpc"
    build_set(write_onboard_mpc("thesis", directory, horizon=HORIZON))
    return directory


def test_onboard_mpc_equals_the_python_mpc(platform_set, far, sine_and_steps):
    # cylinder 2's compiled QP and EKF inside the Python MPC's logic (reference monitoring,
    # fallback SLMC): the same commands as the Python MPC of cylinder 2 on the mismatched twin
    onboard = OnboardMPC.from_set(platform_set, "thesis", cylinder=1)
    python = make_controller("mpc", "thesis", cylinder=1, horizon=HORIZON)
    reference = sine_and_steps(10.0)
    a, b = record_mpc_loop(python, far, reference), record_mpc_loop(onboard, far, reference)
    assert np.max(np.abs(a.u_valve - b.u_valve)) <= 1e-9
    assert (~a.solved).sum() > 50 and np.array_equal(a.solved, b.solved)  # reference monitoring held the same samples
    assert onboard.solves == python.solves and not onboard.fallbacks


def test_onboard_mpc_falls_back_where_the_python_mpc_does(far, sine_and_steps, tmp_path):
    # a solve past daqp's iteration limit: the compiled step returns non-zero, the onboard
    # MPC takes its SLMC's command on the same samples as the Python MPC
    build_set(write_onboard_mpc("thesis", tmp_path / "set", cylinders=1, horizon=HORIZON, max_iter=2))
    onboard = OnboardMPC.from_set(tmp_path / "set", "thesis")
    python = make_controller("mpc", "thesis", horizon=HORIZON, max_iter=2)
    reference = sine_and_steps(6.0)
    a, b = record_mpc_loop(python, far, reference), record_mpc_loop(onboard, far, reference)
    assert python.fallbacks["solver"] > 20 and onboard.fallbacks == python.fallbacks
    assert np.array_equal(a.solved, b.solved) and np.max(np.abs(a.u_valve - b.u_valve)) <= 1e-9


def test_onboard_set_refuses_other_settings(tmp_path):
    with pytest.raises(CodegenError, match="not an onboard set"):
        OnboardMPC.from_set(tmp_path, "thesis", cylinder=0)
    directory = tmp_path / "set"
    write_onboard_mpc("thesis", directory, horizon=HORIZON)
    manifest = directory / "manifest.json"
    manifest.write_text(manifest.read_text().replace(f'"horizon": {HORIZON}', '"horizon": 8'))
    with pytest.raises(CodegenError, match="compiled with settings"):
        OnboardMPC.from_set(directory, "thesis", cylinder=0)


class _Recorder:
    """A controller that records the previews a node gives it and keeps the valve closed."""

    preview = 6

    def __init__(self):
        self.previews = []

    def reset(self):
        pass

    def configure(self, **changes):
        pass

    def step(self, t, y, r):
        self.previews.append(list(r))
        return 5.0


def test_node_hands_its_controller_the_buffered_stream_as_preview():
    t = np.arange(80) * 0.01
    strokes = np.repeat((0.5 + 0.1 * t)[:, None], 3, axis=1)  # every row different
    interface = TwinPlatform("thesis", mode="reference", buffer=0.2)
    recorder = _Recorder()
    interface.rig.nodes[0].controller = recorder
    hardware_run(interface, None, strokes)
    previews = np.array(recorder.previews)
    # each row's preview is the stream's rows from the one due now on: consecutive rows
    # of the reference, so every preview equals the next one shifted by one sample
    # (the last ones, past the end of the stream, hold its last row)
    first = int(np.argmin(np.abs(strokes[:, 0] - previews[0, 0])))
    assert np.allclose(previews[0], strokes[first : first + 6, 0], atol=1e-6)  # the DBC's resolution
    np.testing.assert_allclose(previews[1:-10, :-1], previews[:-11, 1:], atol=0, rtol=0)
    assert len(previews) > 50


def test_bus_nodes_running_the_mpc_on_board_track_without_the_slmc_lag(platform_set):
    # the platform's nodes on a bus in lockstep, the PC streaming references 0.5 s ahead:
    # the onboard MPC's raw error under a tenth of the onboard SLMC's (its ~200 ms lag)
    t = np.arange(600) * 0.01
    strokes = 0.6 + 0.2 * np.sin(1.2 * t)[:, None] * np.array([1.0, 0.5, -0.5])
    errors = {}
    for name, onboard in (("slmc", None), ("mpc", platform_set)):
        config = BusConfig("virtual", f"codegen-onboard-mpc-{name}")
        rig = TwinRig("thesis", onboard=onboard)
        with TwinNode(config, rig):
            with CanPlatform(config, "thesis", mode="reference", buffer=0.5, lockstep=True) as interface:
                log = hardware_run(interface, None, strokes)
        assert log.faults["timing_violations"] == 0 and log.faults["watchdog_trips"] == 0
        row = log.tick - log.tick[0] - 50  # the stream row due at each position's sample
        ok = (row >= 100) & (row < len(strokes))  # after the start-up transient
        errors[name] = float(np.sqrt(np.mean((log.y[ok] - strokes[row[ok]]) ** 2)))
        if name == "mpc":
            assert all(isinstance(n.controller, OnboardMPC) and not n.controller.fallbacks for n in rig.nodes)
    assert errors["mpc"] < 0.1 * errors["slmc"], errors


def test_cli_writes_and_builds_the_onboard_set(tmp_path, capsys):
    assert main(["codegen", "onboard-mpc", "--out", str(tmp_path / "set"), "--horizon", "8", "--json"]) == 0
    assert '"packages": ["mpc-1", "mpc-2", "mpc-3", "ekf"]' in capsys.readouterr().out
    assert main(["codegen", "onboard-mpc", "--out", str(tmp_path / "f"), "--float"]) == 2
    assert "--float and --cylinder do not apply" in capsys.readouterr().err
