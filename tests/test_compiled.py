"""The compiled twin and the cache of compiled CasADi Functions (msplab.compiled)."""

import dataclasses
import warnings

import casadi as ca
import numpy as np
import pytest

from msplab import compiled, twin
from msplab.platform.controller import make_controller
from msplab.platform.loop import run

needs_cc = pytest.mark.skipif(compiled.c_compiler() is None, reason="no C compiler")


def random_valve(n_samples: int, n: int, seed: int) -> np.ndarray:
    """Random valve steps over the whole [0, 10] V range, held 0.3 s (end stops included)."""
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(0.0, 10.0, (n_samples // 30 + 1, n)), 30, axis=0)[:n_samples]


@needs_cc
@pytest.mark.parametrize("build", [twin.single, twin.platform], ids=["single", "platform"])
def test_compiled_twin_agrees_with_vm_to_1e9(thesis, build):
    # Same model, same inputs: the generated C and CasADi's virtual machine (all values
    # constant-folded there, run-time inputs here) land within 1e-9 m over 60 s of
    # random valve steps that drive the piston into both end stops.
    fast, vm = build(thesis), build(thesis, compiled=False)
    assert fast._compile and not vm._compile
    u = random_valve(6000, fast.n, seed=3)
    a, b = fast.simulate(u, 0.6), vm.simulate(u, 0.6)
    assert np.max(np.abs(a.x - b.x)) < 1e-9
    assert np.max(np.abs(a.xdot - b.xdot)) < 1e-9
    assert np.max(np.abs(a.p_A - b.p_A)) < 1e-3  # Pa, of 7e5
    assert a.x.min() < 0.01 and a.x.max() > 1.19  # the run did hit both end stops


@needs_cc
def test_compiled_closed_loop_agrees_with_vm(thesis):
    # Through Twin.step (the bound-buffer path) under the SLMC on a far plant.
    plant = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, mass_load=15.0, F_static=30.0))
    ref = 0.6 + 0.3 * np.sin(1.2 * np.arange(1500) * twin.SAMPLE_TIME)
    out = [run(make_controller("slmc", thesis), twin.single(plant, compiled=c), ref) for c in (True, False)]
    assert np.max(np.abs(out[0].x - out[1].x)) < 1e-9
    np.testing.assert_array_equal(out[0].u_valve, out[1].u_valve)


def test_one_library_serves_every_parameter_value(thesis, monkeypatch):
    # Run-time parameters are inputs of the library: another mass is the same library (the
    # same cache key); a baked-in value (the stroke) is another one.
    monkeypatch.setattr(compiled, "c_compiler", lambda: "/usr/bin/cc")
    monkeypatch.setattr(twin, "_SAMPLES", {})  # what a new process starts with
    built = []
    monkeypatch.setattr(twin, "compile_function", lambda fun: built.append(fun) or fun)

    def keys(actuator):
        built.clear()
        twin.single(dataclasses.replace(thesis, actuator=actuator))
        return [compiled.library_path(f)[0] for f in built]

    a = thesis.actuator
    nominal = keys(a)
    assert len(nominal) == 2  # the sample and its ten-times-finer redo
    monkeypatch.setattr(twin, "_SAMPLES", {})
    assert keys(dataclasses.replace(a, mass_load=12.0, F_static=30.0, P_supply=6e5, u_null=0.1)) == nominal
    monkeypatch.setattr(twin, "_SAMPLES", {})
    stroke = keys(dataclasses.replace(a, stroke=1.0))
    assert len(stroke) == 2 and not set(stroke) & set(nominal)


@needs_cc
def test_cached_library_is_loaded_not_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    x = ca.SX.sym("x", 2)
    f = ca.Function("square_sum", [x], [ca.sumsqr(x)])
    g = compiled.compile_function(f)
    (path,) = tmp_path.glob("square_sum_*.so")
    stamp = path.stat().st_mtime_ns
    builds = []
    monkeypatch.setattr(compiled, "_build", lambda *a: builds.append(a))
    h = compiled.compile_function(f)
    assert builds == [] and path.stat().st_mtime_ns == stamp
    assert float(g([3.0, 4.0])) == float(h([3.0, 4.0])) == 25.0


def test_no_compiler_falls_back_to_vm_once(thesis, monkeypatch):
    monkeypatch.setattr(compiled, "c_compiler", lambda: None)
    monkeypatch.setattr(compiled, "_fallback_warned", False)
    x = ca.SX.sym("x")
    f = ca.Function("double_it", [x], [2 * x])
    with pytest.warns(RuntimeWarning, match="no C compiler found"):
        assert compiled.compile_function(f) is f
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert compiled.compile_function(f) is f  # said once
        tw = twin.single(thesis)
    assert not tw._compile
    np.testing.assert_allclose(tw.simulate(np.full(50, 6.0), 0.6).x, twin.single(thesis, compiled=False).simulate(np.full(50, 6.0), 0.6).x, atol=0)


def test_buffered_call_matches_plain_call():
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p")
    f = ca.Function("f", [x, p], [ca.sin(x) * p, ca.sumsqr(x)])
    call = compiled.BufferedCall(f)
    v = np.array([0.1, 0.2, 0.3])
    a, b = call(v, 2.0)
    np.testing.assert_allclose(a, 2.0 * np.sin(v), rtol=1e-15)
    assert b[0] == pytest.approx(0.14, rel=1e-15)
    with pytest.raises(ValueError, match="sparse"):
        compiled.BufferedCall(ca.Function("s", [x], [ca.SX(3, 3)]))


def test_a_process_keeps_a_bounded_number_of_sample_functions(thesis, monkeypatch):
    # On the virtual machine every value is baked in: a campaign's thousands of plants must
    # not pile up Functions in a worker.
    monkeypatch.setattr(twin, "_SAMPLES", {})
    for k in range(twin.SAMPLE_MEMO + 4):
        twin.single(dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, mass_load=float(k))),
                    compiled=False)
    assert len(twin._SAMPLES) == twin.SAMPLE_MEMO
