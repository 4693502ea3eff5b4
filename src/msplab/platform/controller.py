"""The one controller protocol, its error, and the factory that builds controllers by name.

Every actuator controller in msplab (the thesis's SLMC here, the MPC of :mod:`msplab.mpc`)
offers the same two calls, so one loop (:mod:`msplab.platform.loop`), the scenarios and the
hardware node run any of them:

``reset()``
    Forget all history (filters, counters); the next ``step`` is the first sample.
``step(t, y, r) -> u_valve``
    One 10 ms sample: ``t`` the sample time (s), ``y`` the measured position (m, from the
    retracted end), ``r`` the reference preview (m, ``r[0]`` now, ``r[k]`` k samples ahead
    at 100 Hz). Returns the valve voltage to hold for the next sample (V, [0, 10], 5 closed).

``preview`` says how many reference samples the controller reads (1 for the SLMC); callers
pass at least that many.

Registry
--------
Controllers are registered by name as ``"module:callable"`` strings, imported only when
built (so asking for ``"slmc"`` does not import CasADi's MPC machinery). The callable is
called as ``builder(params, **options)`` with ``params`` a
:class:`~msplab.models.parameters.Parameters`. To add one, put a line in
:data:`BUILTIN_CONTROLLERS` or call :func:`register_controller` at import time.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import fields
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from msplab.models.parameters import ControlParameters, Parameters, resolve


class ControllerError(ValueError):
    """A controller was given something it cannot act on (non-finite input, bad option)."""


@runtime_checkable
class Controller(Protocol):
    """What every actuator controller offers (see the module docstring)."""

    preview: int
    """Number of reference samples ``step`` reads (r[0] .. r[preview - 1])."""

    def reset(self) -> None:
        """Forget all history; the next :meth:`step` is the first sample."""

    def step(self, t: float, y: Any, r: Any) -> Any:
        """Valve voltage(s) (V) for measurement ``y`` (m) and reference preview ``r`` (m) at ``t`` (s)."""


BUILTIN_CONTROLLERS: dict[str, str] = {
    "slmc": "msplab.platform.slmc:SLMC.from_params",
    "slmc-lag": "msplab.platform.slmc:SLMC.lag_matched",
    "mpc": "msplab.mpc.linear_mpc:LinearMPC.from_params",
    "nmpc": "msplab.mpc.nonlinear_mpc:NonlinearMPC.from_params",
}
"""Controller name -> ``"module:attribute"`` of its builder ``builder(params, **options)``."""

_REGISTERED: dict[str, Callable[..., Controller]] = {}


def register_controller(name: str, builder: Callable[..., Controller]) -> None:
    """Register ``builder(params, **options) -> Controller`` under ``name``.

    Parameters
    ----------
    name : str
        Name :func:`make_controller` will take.
    builder : callable
        ``builder(params: Parameters, **options) -> Controller``.

    Raises
    ------
    ControllerError
        If ``name`` is already taken.
    """
    if name in BUILTIN_CONTROLLERS or name in _REGISTERED:
        raise ControllerError(f"controller name {name!r} is already registered")
    _REGISTERED[name] = builder


def controller_names() -> list[str]:
    """Names :func:`make_controller` accepts, sorted."""
    return sorted({*BUILTIN_CONTROLLERS, *_REGISTERED})


def _builder(name: str) -> Callable[..., Controller]:
    if name in _REGISTERED:
        return _REGISTERED[name]
    try:
        target = BUILTIN_CONTROLLERS[name]
    except KeyError:
        raise ControllerError(
            f"unknown controller {name!r}; allowed: {', '.join(controller_names())}"
        ) from None
    module, _, attribute = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attribute.split("."):
        obj = getattr(obj, part)
    return obj


def finite_scalar(value: Any, what: str, t: float, who: str) -> float:
    """One finite float from a float, 0-d or one-element array (a controller's input, m).

    Raises
    ------
    ControllerError
        Naming ``who``'s step, the sample time ``t`` and ``what``, for any other shape or a
        non-finite value.
    """
    if type(value) is not float:
        arr = np.asarray(value, dtype=float)
        if arr.size != 1:
            raise ControllerError(f"{who}.step at t = {t!r} s: {what} has shape {arr.shape}, expected one value")
        value = float(arr.reshape(-1)[0])
    if not math.isfinite(value):
        raise ControllerError(f"{who}.step at t = {t!r} s: {what} = {value!r} m is not finite")
    return value


def cylinder_control(params: Parameters, cylinder: int | None, who: str) -> ControlParameters:
    """The control section a controller of ``cylinder`` uses: ``params.control`` for the single
    actuator (None), Table 7.1's ``params.cylinders[cylinder]`` for 0, 1, 2.

    Raises
    ------
    ControllerError
        Naming ``who`` for any other ``cylinder``.
    """
    if cylinder is None:
        return params.control
    if isinstance(cylinder, int) and not isinstance(cylinder, bool) and 0 <= cylinder < len(params.cylinders):
        return params.cylinders[cylinder]
    raise ControllerError(
        f"{who} cylinder = {cylinder!r}: allowed None (single actuator) or 0..{len(params.cylinders) - 1}"
    )


def check_options(settings: type, options: Mapping[str, Any], who: str) -> None:
    """Raise :class:`ControllerError` naming ``who`` for options that are not fields of the
    settings dataclass ``settings`` (``cylinder`` is the builders' own)."""
    names = {f.name for f in fields(settings)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise ControllerError(f"unknown {who} options {unknown}; allowed: {sorted(names)} and cylinder")


def make_controller(name: str, params: Parameters | str | None = None, **options: Any) -> Controller:
    """Build the controller called ``name`` for a parameter set.

    Parameters
    ----------
    name : str
        A name from :func:`controller_names`: ``"slmc"``, ``"slmc-lag"`` (phi per cylinder for
        equal lags), ``"mpc"`` (:mod:`msplab.mpc.linear_mpc`), ``"nmpc"`` (:mod:`msplab.mpc.nonlinear_mpc`).
    params : Parameters, str or None
        A parameter set, a preset name, or None for the ``"thesis"`` preset.
    **options
        Passed to the controller's builder: ``cylinder=0`` for Table 7.1's cylinder 1, and the
        fields of :class:`msplab.platform.slmc.SLMCSettings` (``friction_function=False``,
        ``saturation="modified"``) or :class:`msplab.mpc.linear_mpc.MPCSettings`
        (``horizon=30``, ``deadline=0.005``).

    Returns
    -------
    Controller
        A fresh controller (already reset).

    Raises
    ------
    ControllerError
        For an unknown name or option.
    """
    return _builder(name)(resolve(params), **options)
