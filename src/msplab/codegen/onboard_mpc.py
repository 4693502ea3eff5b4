"""The MPC + EKF run from generated C on the nodes, as the thesis's nodes ran the SLMC.

:class:`OnboardMPC` is :class:`~msplab.mpc.linear_mpc.LinearMPC` (the same reference
monitoring, fallback SLMC stepping alongside, deadline and counters) whose QP solve and EKF
step are the compiled double packages of :mod:`msplab.codegen.mpc`, loaded with
:func:`casadi.external`. A node gets its preview from the reference buffer (the PC streams
the reference ``buffer`` ahead, tagged with the sample it is due: the thesis's
reference-position mode, no new frames): the buffer must reach at least the horizon ahead.

An onboard set (:func:`write_onboard_mpc`, ``msplab codegen onboard-mpc``) is one directory
with a ``manifest.json`` (``"controller": "onboard-mpc"``, the MPC options), one MPC package
per cylinder (``mpc-1`` .. ``mpc-3``, or ``mpc`` for the single actuator: the friction
function's offsets and the valve bounds are compiled in) and the EKF package ``ekf`` (the
linear model is the parameter set's, one for every cylinder).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from msplab.codegen.controller import GeneratedSLMC
from msplab.compiled import BufferedCall
from msplab.codegen.mpc import write_ekf_package, write_mpc_package
from msplab.codegen.package import MANIFEST, CodegenError, Package, build, load_function, read_package
from msplab.models.parameters import Parameters, resolve
from msplab.mpc.linear_mpc import LinearMPC
from msplab.mpc.observer import EKF
from msplab.platform.controller import ControllerError
from msplab.platform.slmc import SLMCSettings

SET = "onboard-mpc"
"""The ``controller`` of an onboard set's manifest."""


class CompiledEKF:
    """The EKF stepped through a compiled ``ekf_step`` (the Python filter's interface).

    The first sample after a reset goes through the Python filter ``ekf`` (it only sets
    the position, which ``ekf_step``'s predict-and-update cannot); every later one through
    ``function`` from the estimate and covariance before.
    """

    def __init__(self, function: ca.Function, ekf: EKF) -> None:
        self.ekf, self.model = ekf, ekf.model
        self._step = BufferedCall(function)
        self.reset()

    def reset(self, y0: float | None = None) -> None:
        """Forget the estimate (as :meth:`msplab.mpc.observer.EKF.reset`)."""
        self.ekf.reset(y0)
        self._started = False

    def step(self, y: float, u_prev: float) -> np.ndarray:
        """Estimate (5,) after the predict with ``u_prev`` (V) and the update with ``y`` (m)."""
        z, P, u, y_in = self._step.inputs
        if not self._started:
            estimate = self.ekf.step(y, u_prev)
            z[:], P[:] = self.ekf.z, self.ekf.P.reshape(-1, order="F")
            self._started = True
            return estimate
        u[0], y_in[0] = u_prev, y
        z[:], P[:] = self._step.evaluate()
        return z.copy()


class OnboardMPC(LinearMPC):
    """:class:`~msplab.mpc.linear_mpc.LinearMPC` with its QP and EKF from compiled packages (module docstring).

    Build it with :meth:`from_set`; ``mpc_step`` and ``ekf_step`` are
    :meth:`LinearMPC.step_function` and :meth:`msplab.mpc.observer.EKF.step_function`
    compiled for this controller's settings and cylinder.
    """

    def attach(self, mpc_step: ca.Function, ekf_step: ca.Function) -> "OnboardMPC":
        """Solve through ``mpc_step`` and estimate through ``ekf_step`` from now on; returns self."""
        self._mpc_step = BufferedCall(mpc_step)
        self.observer = CompiledEKF(ekf_step, self.observer)
        self.reset()
        return self

    @classmethod
    def from_set(cls, directory: str | Path, params: Parameters | str | None = None,
                 cylinder: int | None = None) -> "OnboardMPC":
        """The controller of cylinder ``cylinder`` (None: the single actuator) from a built onboard set.

        Raises
        ------
        CodegenError
            If ``directory`` is no built onboard set, lacks the cylinder's package, or was
            compiled with other settings than its manifest's options give for ``params``.
        """
        directory = Path(directory)
        manifest = read_set(directory)
        mpc = cls.from_params(params, cylinder=cylinder, **manifest["options"])
        name = "mpc" if cylinder is None else f"mpc-{cylinder + 1}"
        packages = {key: read_package(directory / key) for key in (name, "ekf")}
        built = packages[name].manifest["meta"].get("settings")
        if built != _settings(mpc):
            raise CodegenError(f"{directory / name}: compiled with settings {built}, the controller has "
                               f"{_settings(mpc)}; regenerate the set")
        return mpc.attach(load_function(packages[name]), load_function(packages["ekf"]))

    def configure(self, **changes: Any) -> None:
        """A node's control-variable update: the fallback SLMC takes ``phi, c1, c2``; the offsets
        are compiled into the MPC and must equal its own.

        Raises
        ------
        ControllerError
            For offsets other than the compiled ones.
        """
        offsets = {k: changes.pop(k) for k in ("V_hi", "V_low") if k in changes}
        differ = {k: v for k, v in offsets.items() if not math.isclose(v, getattr(self.control, k), abs_tol=1e-9)}
        if differ:
            raise ControllerError(f"onboard MPC: offsets {differ} V differ from the compiled "
                                  f"{ {k: getattr(self.control, k) for k in differ} }; regenerate the set")
        if self.fallback is not None:
            self.fallback.configure(**changes, **offsets)

    def solve(self, z: np.ndarray, r: np.ndarray, u_prev: float) -> tuple[np.ndarray, bool, float]:
        """:meth:`LinearMPC.solve` through the compiled ``mpc_step`` (a non-zero return is a failed solve)."""
        step = self._mpc_step
        z_in, r_in, u_in = step.inputs[:3]  # the warm-start inputs stay 0: a cold start, as solve's
        z_in[:], r_in[:], u_in[0] = z, r[: r_in.size], u_prev
        start = time.perf_counter()
        step.evaluate()
        failed = step.return_code
        seconds = time.perf_counter() - start
        U = step.outputs[2].copy()
        return U, not failed and bool(np.all(np.isfinite(U))), seconds


def _settings(mpc: LinearMPC) -> dict:
    return {k: v if v != math.inf else "inf" for k, v in asdict(mpc.settings).items()}


def read_set(directory: str | Path) -> dict:
    """The manifest of the onboard set in ``directory``.

    Raises
    ------
    CodegenError
        If ``directory`` holds none.
    """
    path = Path(directory) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CodegenError(f"{path}: not an onboard set ({err}); write one with `msplab codegen onboard-mpc`") from None
    if manifest.get("controller") != SET:
        raise CodegenError(f"{path}: not an onboard MPC set (msplab codegen onboard-mpc)")
    return manifest


def write_onboard_mpc(params: Parameters | str | None, out: str | Path, cylinders: int = 3,
                      **options: Any) -> list[Package]:
    """Write the onboard set (module docstring) for ``cylinders`` (3: the platform, 1: the single
    actuator) of ``params`` with MPC ``options`` (:class:`~msplab.mpc.linear_mpc.MPCSettings` fields).

    Returns
    -------
    list of Package
        The MPC packages in cylinder order, then the EKF's.
    """
    params = resolve(params)
    directory = Path(out)
    which = [None] if cylinders == 1 else list(range(cylinders))
    packages = []
    for cylinder in which:
        mpc = LinearMPC.from_params(params, cylinder=cylinder, **options)
        packages.append(write_mpc_package(mpc, directory / ("mpc" if cylinder is None else f"mpc-{cylinder + 1}")))
    packages.append(write_ekf_package(mpc.observer, directory / "ekf"))
    (directory / MANIFEST).write_text(json.dumps({"controller": SET, "cylinders": cylinders, "options": options},
                                                 indent=1) + "\n")
    return packages


def build_set(packages: list[Package]) -> float:
    """Build every package of an onboard set; returns the wall time, s."""
    return sum(build(package) for package in packages)


def onboard_controller(directory: str | Path, params: Parameters, cylinder: int | None, settings: SLMCSettings):
    """The controller a node runs from ``directory``: a generated SLMC package (with the node's
    SLMC ``settings``) or an onboard MPC set (for ``cylinder`` of ``params``)."""
    if (Path(directory) / MANIFEST).is_file() and json.loads((Path(directory) / MANIFEST).read_text()).get("controller") == SET:
        return OnboardMPC.from_set(directory, params, cylinder)
    return GeneratedSLMC.from_package(directory, settings)


__all__ = ["CompiledEKF", "OnboardMPC", "SET", "build_set", "onboard_controller", "read_set", "write_onboard_mpc"]
