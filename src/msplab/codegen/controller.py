"""A controller of the protocol (:mod:`msplab.platform.controller`) run by a generated SLMC Function.

:class:`GeneratedSLMC` steps any Function with the signature of
:func:`msplab.codegen.slmc.slmc_function`: that SX Function itself, or the compiled C of a
generated package loaded with :func:`casadi.external` (:meth:`GeneratedSLMC.from_package`),
as a node runs it on board. It keeps the controller's state and gains between calls, checks
its inputs as :class:`~msplab.platform.slmc.SLMC` does, and can be reconfigured over the
bus in the tunable gains only (:data:`~msplab.codegen.slmc.GAINS`).

The Function is evaluated through :meth:`casadi.Function.buffer` on numpy arrays bound once
(about 1 us a call, against 30-80 us for a ``Function.__call__`` that converts its
arguments each time).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from msplab.codegen.package import CodegenError, load_function, read_package
from msplab.codegen.slmc import GAINS, STATE, compiled_settings, gains, initial_state
from msplab.platform.controller import ControllerError
from msplab.platform.slmc import SLMCSettings, sample_inputs


class GeneratedSLMC:
    """The SLMC stepped through a CasADi Function (module docstring).

    Parameters
    ----------
    function : casadi.Function
        ``(y, r0, state, gains) -> (u_valve, state_next, u, sigma)``.
    settings : SLMCSettings
        The settings the Function was built from (its gains are the initial ``gains``).

    Attributes
    ----------
    preview : int
        Reference samples read per step (1).
    velocity, acceleration : float
        Filtered derivative estimates of the last step, m/s and m/s^2.
    sigma : float
        Switching function of the last step, m/s^2.
    u : float
        Control input of the last step before the friction function, V.
    """

    preview = 1

    def __init__(self, function: ca.Function, settings: SLMCSettings) -> None:
        self.function = function
        self.settings = settings
        self._y, self._r0 = np.zeros(1), np.zeros(1)
        self._state, self._gains = initial_state(), gains(settings)
        self._u_valve, self._state_next, self._u, self._sigma = np.zeros(1), np.zeros(len(STATE)), np.zeros(1), np.zeros(1)
        self._buffer, self._eval = function.buffer()
        for k, array in enumerate((self._y, self._r0, self._state, self._gains)):
            self._buffer.set_arg(k, memoryview(array))
        for k, array in enumerate((self._u_valve, self._state_next, self._u, self._sigma)):
            self._buffer.set_res(k, memoryview(array))
        self.reset()

    @classmethod
    def from_package(cls, directory: str | Path, settings: SLMCSettings) -> "GeneratedSLMC":
        """The compiled SLMC of a built double-precision package (``msplab codegen slmc``).

        Parameters
        ----------
        directory : str or Path
            The package directory (built: ``libslmc_step.so`` present).
        settings : SLMCSettings
            This controller's settings; the fields compiled into the package must agree.

        Raises
        ------
        CodegenError
            If the directory holds no built double SLMC package, or its compiled-in settings
            differ from ``settings`` (the message names the fields).
        """
        package = read_package(directory)
        if package.manifest.get("meta", {}).get("controller") != "slmc":
            raise CodegenError(f"{directory}: holds {package.name!r}, not a generated SLMC (msplab codegen slmc)")
        built = package.manifest["meta"]["compiled"]
        wanted = compiled_settings(settings)
        differ = {k: (built.get(k), v) for k, v in wanted.items() if built.get(k) != v}
        if differ:
            raise CodegenError(
                f"{directory}: compiled with settings that differ from the controller's "
                f"(field: (compiled, wanted)) {differ}; regenerate it with these settings"
            )
        return cls(load_function(package), settings)

    def reset(self) -> None:
        """Forget the filter states and the reference-monitoring counter."""
        self._state[:] = initial_state()
        self.velocity = self.acceleration = self.sigma = self.u = 0.0

    def configure(self, **changes: Any) -> None:
        """Change tunable gains (:data:`~msplab.codegen.slmc.GAINS`) without resetting the filters.

        Raises
        ------
        ControllerError
            For a field compiled into the Function (or unknown), or a value out of range.
        """
        fixed = sorted(set(changes) - set(GAINS))
        if fixed:
            raise ControllerError(
                f"generated SLMC: {fixed} are compiled in; only {list(GAINS)} can change (regenerate for others)"
            )
        self.settings = replace(self.settings, **changes)
        self._gains[:] = gains(self.settings)

    def step(self, t: float, y: Any, r: Any) -> float:
        """One sample: valve voltage (V, [0, 10]) for position ``y`` (m) and preview ``r`` (m).

        Raises
        ------
        ControllerError
            If ``y`` or ``r[0]`` is not finite (the state is left unchanged).
        """
        self._y[0], self._r0[0] = sample_inputs(t, y, r)
        self._eval()
        self._state[:] = self._state_next
        self.velocity, self.acceleration = float(self._state[1]), float(self._state[2])
        self.u, self.sigma = float(self._u[0]), float(self._sigma[0])
        return float(self._u_valve[0])
