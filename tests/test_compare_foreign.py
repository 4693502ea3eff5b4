"""The SLMC and the MPC designed from identified parameters, run on plants msplab did not build.

``tests/plants.py`` holds actuators written apart from msplab's models (ISO 6358 valve with
its own dead band, LuGre or Stribeck friction, polytropic chambers, RK4). Each is identified
the thesis's way with msplab's pipeline (ramp offsets, then steps and the linear model), both
controllers are designed from that parameter set alone, and both then track a sine on the
plant itself: no controller ever sees the plant's own numbers. Criteria as on the twin
(``tests/test_compare.py``): the MPC's raw RMS below the SLMC's delay-aligned RMS.
"""

import dataclasses
import functools

import numpy as np
import pytest

import plants
from msplab.identification import experiments, openloop, pipeline
from msplab.platform.controller import make_controller
from msplab.platform.metrics import best_delay, rms

SPECS = {"small": plants.SMALL, "heavy": plants.HEAVY}
"""The 12 kg LuGre rig on 5 bar and the 45 kg Stribeck rig on 8.5 bar (tests/plants.py)."""


@functools.lru_cache(maxsize=None)
def _identified(name, thesis):
    """The parameter set msplab's pipeline identifies from the rig's ramp and step logs."""
    spec = SPECS[name]
    offsets = {}
    for direction, x0 in (("up", 0.1), ("down", 0.9)):
        design = dataclasses.replace(experiments.ramp(0.05, direction, 24.0, spec.stroke), x0=x0 * spec.stroke)
        log = experiments.run(design, plants.ForeignPlant(spec, noise_std=1e-4, seed=1), stroke=spec.stroke)
        offsets.update(openloop.fit_ramps(log).estimates)
    steps = experiments.run(experiments.steps(seed=3, stroke=spec.stroke), plants.ForeignPlant(spec, noise_std=1e-4, seed=1),
                            stroke=spec.stroke, margin=0.1)
    prior = plants.user_prior(spec, thesis)
    result = pipeline.identify(steps, prior, stroke=spec.stroke, run_nonlinear=False,
                               offsets=(offsets["V_hi"], offsets["V_low"]))
    return result.params


def _track(controller, spec, reference):
    plant = plants.ForeignPlant(spec, noise_std=1e-4, seed=5)
    plant.reset([reference[0]])
    controller.reset()
    P = int(getattr(controller, "preview", 1))
    padded = np.concatenate([reference, np.repeat(reference[-1:], P)])
    y = np.empty(reference.size)
    y_now = float(plant._measure(np.array([reference[0]]))[0])
    for k in range(reference.size):
        y[k] = y_now
        u = controller.step(0.01 * k, y_now, padded[k : k + P])
        y_now = float(plant.step([u])[0])
    return y


@pytest.mark.parametrize("name", ["small", pytest.param("heavy", marks=pytest.mark.heavy)])
def test_mpc_beats_slmc_on_a_foreign_plant(name, thesis):
    spec = SPECS[name]
    params = _identified(name, thesis)
    t = np.arange(2000) * 0.01
    mid = 0.5 * spec.stroke
    ref = mid + 0.25 * spec.stroke * np.sin(1.2 * t)
    out = {}
    for c in ("slmc", "mpc"):
        y = _track(make_controller(c, params), spec, ref)
        fit = best_delay(y, ref, max_delay=1.0, start=300)
        out[c] = (rms(y[300:] - ref[300:]) * 1e3, fit.rms * 1e3, fit.delay)
    raw_mpc, (raw_slmc, aligned_slmc, lag_slmc) = out["mpc"][0], out["slmc"]
    assert raw_mpc <= aligned_slmc and raw_mpc < 0.1 * raw_slmc, out
    # the SLMC lags as its linear loop predicts (about 0.2 s or more on these rigs); the MPC does not
    assert lag_slmc > 0.15 and abs(out["mpc"][2]) < 0.01, out
