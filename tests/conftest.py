"""Shared fixtures: the thesis parameter set and small helpers."""

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402

from msplab import twin  # noqa: E402
from msplab.identification import experiments  # noqa: E402
from msplab.models.parameters import preset  # noqa: E402


@pytest.fixture(scope="session")
def thesis():
    """The ``thesis`` preset (Tables B.1-B.3, 7.1, calibrated valve)."""
    return preset("thesis")


@pytest.fixture(scope="session")
def far(thesis):
    """Parameters far from the thesis's (issue 5): mass +30 %, friction x1.5, supply 6 bar."""
    a = thesis.actuator
    return dataclasses.replace(thesis, actuator=dataclasses.replace(
        a, mass_piston=1.3 * a.mass_piston, F_static=1.5 * a.F_static, F_coulomb=1.5 * a.F_coulomb,
        beta=1.5 * a.beta, P_supply=600000.0))


@pytest.fixture(scope="session")
def far_kv(far):
    """True K_v of the ``far`` twin (m/(V s)): the true steady velocity (state, not encoder) of
    the u = 0.5 V step of fig. 5.6 over the middle of the stroke, per volt."""
    control = far.control
    run = twin.single(far).simulate(experiments.step(0.5, 5.0, control.V_hi, control.V_low).u_valve, 0.06)
    inside = (run.x[:, 0] > 0.3) & (run.x[:, 0] < 0.9)
    return float(np.mean(run.xdot[inside, 0])) / 0.5


@pytest.fixture(scope="session")
def sine_and_steps():
    """``reference(duration=30.0) -> ndarray (N,)``, m at 100 Hz: a 0.3 m, 1.2 rad/s sine about
    0.6 m (the valve saturates at its turns) to 40 % of the run, a step down to 0.25 m, a step
    up to 0.95 m at 67 %, held (reference monitoring engages)."""

    def reference(duration: float = 30.0) -> np.ndarray:
        t = np.arange(int(round(duration / 0.01))) * 0.01
        r = 0.6 + 0.3 * np.sin(1.2 * t)
        r[t >= 0.4 * duration] = 0.25
        r[t >= 0.67 * duration] = 0.95
        return r

    return reference


@pytest.fixture(autouse=True)
def _build_twin_samples_afresh_in_mutmut_stats(monkeypatch):
    """In mutmut's stats run (``MUTANT_UNDER_TEST=stats``) every test starts with an empty
    twin sample memo (``twin._SAMPLES``).

    The stats run records which tests call each mutated function, and a mutant is then run
    only against those tests. With the memo a sample is built (``Twin._symbols``,
    ``_build_sample``, ``implicit_euler_sample`` and the model expressions under them) only by
    the first test of its structure, so every later test of that structure, however closely
    it checks the model, would never be run against the model's mutants. Elsewhere the memo
    stays (it is what makes the suite fast).
    """
    if os.environ.get("MUTANT_UNDER_TEST") == "stats":
        monkeypatch.setattr(twin, "_SAMPLES", {})
