"""Generated C controllers (issue 9): the SLMC's CasADi Function, its C package, and the node running it.

Source of every number: the Python SLMC (:class:`msplab.platform.slmc.SLMC`, itself tested
against an independent re-derivation of (6.2)-(6.4) in test_slmc.py) along closed loops on a
twin whose parameters are off from the controller's (mass +30 %, friction x1.5, 6 bar): the
generated code must give the same valve voltages to 1e-9 V in double and within 1e-3 V in
float (issue 9), and the node running it on board the same run as the node running Python.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from msplab import twin
from msplab.cli import main
from msplab.codegen import CodegenError, GeneratedSLMC, build, read_package, run_program, slmc_function, write_slmc_package
from msplab.codegen.package import write_package
from msplab.hardware.can_platform import BusConfig, CanPlatform
from msplab.hardware.firmware import TwinRig
from msplab.hardware.interface import TwinPlatform
from msplab.hardware.loop import run as hardware_run
from msplab.hardware.node import TwinNode
from msplab.platform.controller import ControllerError
from msplab.platform.loop import run
from msplab.platform.slmc import SLMC

DT = 0.01


@pytest.fixture(scope="module")
def python_run(far, sine_and_steps):
    """The Python SLMC (thesis settings) closing the loop on the `far` twin."""
    ctrl = SLMC.from_params("thesis")
    return ctrl.settings, run(ctrl, twin.single(far), sine_and_steps())


@pytest.fixture(scope="module")
def packages(tmp_path_factory, python_run):
    """Built double and float packages of the thesis SLMC (one gcc build each)."""
    settings, _ = python_run
    root = tmp_path_factory.mktemp("codegen")
    built = {}
    for precision in ("double", "float"):
        package = write_slmc_package(settings, root / precision, precision)
        build(package)
        built[precision] = package
    return built


@pytest.mark.parametrize("options", [
    {}, {"saturation": "modified"}, {"friction_function": False}, {"cylinder": 1}, {"reference_monitoring": False},
], ids=["linear", "modified-saturation", "no-friction-function", "cylinder-2", "no-monitoring"])
def test_function_in_the_loop_equals_python_slmc(far, sine_and_steps, options):
    python = SLMC.from_params("thesis", **options)
    generated = GeneratedSLMC(slmc_function(python.settings), python.settings)
    ref = sine_and_steps(20.0)
    a = run(python, twin.single(far), ref)
    b = run(generated, twin.single(far), ref)
    assert np.max(np.abs(b.u_valve - a.u_valve)) <= 1e-9
    np.testing.assert_array_equal(b.y, a.y)
    # the run exercises what the Function must get right: both valve directions, saturation, holds
    u = a.u_valve[:, 0]
    assert np.any(u > 5.0) and np.any(u < 5.0) and np.any((u == 10.0) | (u == 0.0))
    if options.get("reference_monitoring", True) and options.get("friction_function", True):
        assert np.sum(u == 5.0) > 100  # (without the friction function the far twin sticks outside the 2 mm band)
    assert generated.velocity == pytest.approx(python.velocity, abs=1e-12)
    assert generated.acceleration == pytest.approx(python.acceleration, abs=1e-9)


def test_c_double_equals_python_along_the_closed_loop(python_run, packages):
    _, loop = python_run
    rows = np.column_stack([loop.y[:, 0], loop.r[:, 0]])
    out, timing = run_program(packages["double"], rows)
    assert out.shape == (len(rows), 3)
    assert np.max(np.abs(out[:, 0] - loop.u_valve[:, 0])) <= 1e-9
    assert timing["calls"] == len(rows) and timing["failures"] == 0


def test_c_library_in_the_loop_equals_python(far, sine_and_steps, python_run, packages):
    settings, loop = python_run
    onboard = GeneratedSLMC.from_package(packages["double"].directory, settings)
    again = run(onboard, twin.single(far), sine_and_steps())
    assert np.max(np.abs(again.u_valve - loop.u_valve)) <= 1e-9
    np.testing.assert_array_equal(again.y, loop.y)


def test_c_float_within_a_millivolt(python_run, packages):
    _, loop = python_run
    out, _ = run_program(packages["float"], np.column_stack([loop.y[:, 0], loop.r[:, 0]]))
    du = np.abs(out[:, 0] - loop.u_valve[:, 0])
    assert du.max() <= 1e-3
    assert du.max() > 1e-12  # single precision really ran (a double build is exact, above)


def test_float_package_cannot_be_loaded_as_double(python_run, packages):
    settings, _ = python_run
    with pytest.raises(CodegenError, match="float package cannot be loaded"):
        GeneratedSLMC.from_package(packages["float"].directory, settings)


def test_package_refuses_other_compiled_settings(python_run, packages):
    settings, _ = python_run
    other = SLMC.from_params("thesis", w1=60.0).settings
    with pytest.raises(CodegenError, match="w1"):
        GeneratedSLMC.from_package(packages["double"].directory, other)
    # the gains are not compiled in: another cylinder's Table 7.1 values load
    cylinder3 = SLMC.from_params("thesis", cylinder=2).settings
    assert GeneratedSLMC.from_package(packages["double"].directory, cylinder3).settings.phi == cylinder3.phi


def test_reconfigured_gains_follow_the_python_slmc(far, sine_and_steps):
    python = SLMC.from_params("thesis")
    generated = GeneratedSLMC(slmc_function(python.settings), python.settings)
    ref = sine_and_steps(6.0)
    plant_a, plant_b = twin.single(far), twin.single(far)
    plant_a.reset(0.6)
    plant_b.reset(0.6)
    ya = yb = plant_a.measure(plant_a.state[0:1])[0]
    for k, r in enumerate(ref):
        if k == 200:  # a ControlUpdate frame mid-run: new boundary layer and offsets
            for c in (python, generated):
                c.configure(phi=150.0, V_hi=0.65, V_low=0.7)
        ua, ub = python.step(k * DT, ya, [r]), generated.step(k * DT, yb, [r])
        assert abs(ua - ub) <= 1e-9
        ya, yb = plant_a.step(ua)[0], plant_b.step(ub)[0]
    with pytest.raises(ControllerError, match="compiled in"):
        generated.configure(w1=60.0)


def test_non_finite_input_is_refused_and_the_state_kept():
    python = SLMC.from_params("thesis")
    generated = GeneratedSLMC(slmc_function(python.settings), python.settings)
    for k, y in enumerate([0.60, 0.601, 0.603]):
        generated.step(k * DT, y, [0.65]), python.step(k * DT, y, [0.65])
    with pytest.raises(ControllerError, match="not finite"):
        generated.step(0.03, math.nan, [0.65])
    assert generated.step(0.04, 0.606, [0.65]) == pytest.approx(python.step(0.04, 0.606, [0.65]), abs=1e-12)


def test_onboard_generated_slmc_equals_python_onboard(packages):
    t = np.arange(600) * DT
    strokes = 0.6 + 0.2 * np.sin(1.2 * t)[:, None] * np.array([1.0, 0.5, -0.5])
    strokes[400:] = strokes[400]  # then held: the onboard reference monitoring closes the valves
    python = hardware_run(TwinPlatform("thesis", mode="reference"), None, strokes)
    generated = hardware_run(TwinPlatform("thesis", mode="reference", onboard=packages["double"].directory), None, strokes)
    np.testing.assert_array_equal(generated.y, python.y)
    np.testing.assert_array_equal(generated.u_applied[:-1], python.u_applied[:-1])
    assert np.all(np.isnan(generated.u))  # the PC sent references only
    assert np.sum(python.u_applied[450:-1] == 5.0) > 300 and np.any(python.u_applied[:400] != 5.0)


def test_bus_node_with_generated_slmc_equals_bus_node_with_python(packages):
    # the twin node on a bus (lockstep, buffered references as the DBC encodes them) running
    # the compiled SLMC, against the same node running the Python SLMC
    t = np.arange(300) * DT
    strokes = 0.6 + 0.2 * np.sin(1.2 * t)[:, None] * np.array([1.0, 0.5, -0.5])
    logs = []
    for onboard in (None, packages["double"].directory):
        config = BusConfig("virtual", f"codegen-onboard-{onboard is None}")
        with TwinNode(config, TwinRig("thesis", onboard=onboard)):
            with CanPlatform(config, "thesis", mode="reference", buffer=0.2, lockstep=True) as interface:
                logs.append(hardware_run(interface, None, strokes))
    np.testing.assert_array_equal(logs[1].y, logs[0].y)
    np.testing.assert_array_equal(logs[1].u_applied[:-1], logs[0].u_applied[:-1])
    assert logs[1].faults["timing_violations"] == 0 and logs[1].faults["watchdog_trips"] == 0
    assert np.ptp(logs[1].y[:, 0]) > 0.1  # it moved (0.2 m sine, 3 s)


def test_write_package_names_bad_wiring(tmp_path):
    fn = slmc_function(SLMC.from_params("thesis").settings)
    with pytest.raises(CodegenError, match=r"stream \['x'\]"):
        write_package(fn, tmp_path / "a", stream=("x",))
    with pytest.raises(CodegenError, match="precision = 'half'"):
        write_package(fn, tmp_path / "b", stream=("y", "r0"), precision="half")
    with pytest.raises(CodegenError, match="initial 'gains' has 2 values"):
        write_package(fn, tmp_path / "c", stream=("y", "r0"), initial={"gains": [1.0, 2.0]})
    with pytest.raises(CodegenError, match="not a generated package"):
        read_package(tmp_path)


def test_cli_codegen_builds_and_checks(tmp_path, capsys):
    out = tmp_path / "slmc"
    assert main(["codegen", "slmc", "--out", str(out), "--cylinder", "2", "--build", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["check"]["passed"] and result["check"]["max_abs_du"] <= 1e-9
    assert {"slmc_step.c", "slmc_step.h", "Makefile", "main.c", "libslmc_step.so", "slmc_step_loop"} <= set(result["files"])
    assert result["gains"]["phi"] == SLMC.from_params("thesis", cylinder=1).settings.phi
    assert main(["codegen", "slmc", "--out", str(out), "--cylinder", "4"]) == 2
    assert "--cylinder 4: allowed 1 to 3" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    assert main(["codegen", "slmc", "--out", str(tmp_path / "file")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_cli_node_onboard_names_a_package_it_cannot_run(packages, tmp_path, capsys):
    assert main(["node", "--interface", "virtual", "--channel", "codegen-onboard", "--onboard", str(tmp_path)]) == 2
    assert "not a generated package" in capsys.readouterr().err
    float_dir = str(packages["float"].directory)
    assert main(["node", "--interface", "virtual", "--channel", "codegen-onboard", "--onboard", float_dir]) == 2
    assert "float package cannot be loaded" in capsys.readouterr().err


def test_rewritten_package_must_be_built_again(tmp_path):
    settings = SLMC.from_params("thesis").settings
    build(write_slmc_package(settings, tmp_path / "p"))
    write_slmc_package(SLMC.from_params("thesis", phi=150.0).settings, tmp_path / "p")  # not built
    with pytest.raises(CodegenError, match="build the package first"):
        GeneratedSLMC.from_package(tmp_path / "p", settings)
