"""Start-up identification (recommendation 9.2): its sequence on a recording rig, and its answer
on a rig msplab did not build (tests/plants.py), against that rig's answer key.

The sequence (startup.py's docstring): per cylinder, others at 5 V, both ramps of fig. 5.9, then
a random control input through the offsets the ramps gave (seed + cylinder), fitted with
those offsets as the prior; the offsets are written into the returned parameter set.
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from msplab.identification import experiments, startup
from msplab.identification.fitting import FitReport

sys.path.insert(0, str(Path(__file__).parent))
import plants  # noqa: E402


class Rig:
    """Three integrating cylinders, x' = 0.05 (u_valve - 5) m/s per V, recording every command."""

    n = 3

    def __init__(self):
        self.x = np.full(3, 0.6)
        self.commands = []

    def reset(self, positions):
        self.x = np.array(positions, float)

    def step(self, u):
        self.commands.append(np.array(u, float))
        self.x = self.x + 0.05 * (np.asarray(u, float) - 5.0) * 0.01
        return self.x.copy()


@pytest.fixture
def recorded(monkeypatch):
    """startup with its two fits replaced by recorders (the sequence alone is under test)."""
    calls = {"ramps": [], "linear": []}

    def fit_ramps(log):
        calls["ramps"].append(log)
        k = len(calls["ramps"])
        return FitReport("ramp", {"V_hi": 0.5 + 0.01 * k}, {"V_hi": 0.001})  # no V_low: the prior's stays

    def fit_linear(log, prior):
        calls["linear"].append((log, prior))
        return FitReport("linear", {"Kv": 0.6}, {"Kv": 0.01}, fit_percent=99.0)

    monkeypatch.setattr(startup.openloop, "fit_ramps", fit_ramps)
    monkeypatch.setattr(startup.linearfit, "fit_linear", fit_linear)
    return calls


def test_sequence_per_cylinder(recorded, thesis):
    rig = Rig()
    prior = dataclasses.replace(thesis, cylinders=tuple(dataclasses.replace(c, V_hi=0.3, V_low=0.4) for c in thesis.cylinders))
    fitted, results = startup.startup(rig, prior, cylinders=(2, 0), random_seconds=3.0, seed=7)
    assert [r.cylinder for r in results] == [2, 0]
    assert fitted.name == f"start-up identification of {thesis.name}"
    # Cylinder 2 first: V_hi from its ramps (0.51 V), V_low kept from the prior (0.4 V); then 0.
    assert (fitted.cylinders[2].V_hi, fitted.cylinders[2].V_low) == (0.51, 0.4)
    assert (fitted.cylinders[0].V_hi, fitted.cylinders[0].V_low) == (0.52, 0.4)
    assert fitted.cylinders[1] == prior.cylinders[1] and fitted.actuator == prior.actuator
    ramps = experiments.ramps(stroke=thesis.actuator.stroke)
    for k, i in enumerate((2, 0)):
        ramp_log, (random_log, fit_prior) = recorded["ramps"][k], recorded["linear"][k]
        assert ramp_log.source == f"{ramps.name} on cylinder {i + 1}"
        assert len(ramp_log.t) == len(ramps.u_valve)
        # The random design through the ramps' offsets, seeded seed + cylinder.
        design = experiments.random_control(3.0, 0.51 + 0.01 * k, 0.4, seed=7 + i, stroke=thesis.actuator.stroke)
        assert random_log.source == f"{design.name} on cylinder {i + 1}"
        np.testing.assert_array_equal(random_log.u_valve[:50, 0], design.u_valve[:50])
        assert random_log.x[0, 0] == pytest.approx(design.x0)
        # The prior of the linear fit carries the same offsets.
        assert (fit_prior.linear.V_hi, fit_prior.linear.V_low) == (0.51 + 0.01 * k, 0.4)
        assert (fit_prior.control.V_hi, fit_prior.control.V_low) == (0.51 + 0.01 * k, 0.4)
        assert results[k].offsets.estimates["V_hi"] == 0.51 + 0.01 * k and results[k].linear.fit_percent == 99.0
    # Every command to the cylinders not under test is 5 V.
    commands = np.array(rig.commands)
    n_one = 2 * (len(ramps.u_valve) + 1 + 300 + 1)  # two cylinders, each: start read + ramps, start read + random
    assert commands.shape == (n_one, 3)
    first = commands[: n_one // 2]
    assert np.all(first[:, [0, 1]] == 5.0) and np.any(first[:, 2] != 5.0)


def test_defaults_every_cylinder_30_s_seed_0(recorded, thesis):
    fitted, results = startup.startup(Rig(), thesis)
    assert [r.cylinder for r in results] == [0, 1, 2]
    for i, (log, _) in enumerate(recorded["linear"]):
        design = experiments.random_control(30.0, 0.5 + 0.01 * (i + 1), thesis.cylinders[i].V_low, seed=i, stroke=1.2)
        assert len(log.t) == 3000
        np.testing.assert_array_equal(log.u_valve[:50, 0], design.u_valve[:50])


def test_offsets_of_a_foreign_rig_within_their_errors(thesis):
    # The 12 kg LuGre rig on 5 bar with its own dead band (tests/plants.py, stroke 1.0 m):
    # the answer key is its constant-valve runs bisected for 2.5 cm/s (plants.key_offsets).
    spec = plants.SMALL
    key = plants.key_offsets(plants.ForeignPlant(spec))
    prior = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, stroke=spec.stroke))
    fitted, (result,) = startup.startup(plants.ForeignPlant(spec, noise_std=1e-4, seed=1), prior, cylinders=(0,), random_seconds=4.0)
    for name, truth in zip(("V_hi", "V_low"), key):
        estimate, std = result.offsets.estimates[name], result.offsets.std[name]
        assert getattr(fitted.cylinders[0], name) == estimate
        # Within 4 of the fit's own standard errors (one ramp each way: 10 and 24 mV), which
        # stay under the 50 mV the ramp tests ask (tests/test_ident_foreign.py).
        assert abs(estimate - truth) < 4 * std and 0 < std < 0.05, name
    # The random input through those offsets moves the rig: the linear model follows it.
    assert result.linear.fit_percent > 90.0


class FastRig(Rig):
    """As :class:`Rig`, four times faster (0.2 m/s per V): the designs reach their guards."""

    def step(self, u):
        self.commands.append(np.array(u, float))
        self.x = self.x + 0.2 * (np.asarray(u, float) - 5.0) * 0.01
        return self.x.copy()


def test_short_stroke_reaches_every_design_and_guard(monkeypatch, thesis):
    logs = {"ramps": [], "linear": []}
    monkeypatch.setattr(startup.openloop, "fit_ramps",
                        lambda log: logs["ramps"].append(log) or FitReport("ramp", {"V_low": 0.45}, {"V_low": 0.01}))
    monkeypatch.setattr(startup.linearfit, "fit_linear",
                        lambda log, prior: logs["linear"].append(log) or FitReport("linear", {}, {}))
    prior = dataclasses.replace(thesis, actuator=dataclasses.replace(thesis.actuator, stroke=0.5))
    fitted, _ = startup.startup(FastRig(), prior, cylinders=(1,), random_seconds=20.0)
    # V_hi not read by the ramps: the prior's stays; V_low from the ramps.
    assert fitted.cylinders[1].V_hi == thesis.cylinders[1].V_hi and fitted.cylinders[1].V_low == 0.45
    ramp_log, random_log = logs["ramps"][0], logs["linear"][0]
    # On a 0.5 m stroke: the ramps start at 7.5 cm and stop 5 cm before the end (0.45 m), the
    # random input starts at mid-stroke (0.25 m) and is mirrored 15 cm from the ends.
    assert ramp_log.x[0, 0] == pytest.approx(0.075) and 0.45 < ramp_log.x.max() < 0.45 + 0.05
    assert random_log.x[0, 0] == pytest.approx(0.25)
    assert random_log.x.max() < 0.35 + 0.05 and random_log.x.min() > 0.15 - 0.05
