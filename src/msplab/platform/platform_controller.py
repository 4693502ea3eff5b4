"""The platform controller of section 7.2 (fig. 7.8), with the master node's lock-down (4.1).

Per 10 ms sample:

1. the heave/pitch/roll reference preview goes through the inverse kinematics
   (:func:`msplab.models.kinematics.inverse`) to three stroke references, which must lie
   within the stroke limits ``[margin, stroke - margin]`` (else :class:`ControllerError`
   naming the sample time and the preview row);
2. each cylinder's own controller (the SLMC with Table 7.1's values by default) turns its
   measured stroke and stroke reference into a valve voltage;
3. the measured strokes go through the forward kinematics to the heave, pitch and roll the
   platform shows; if the measured roll or pitch is beyond 30 degrees (or the strokes have
   no pose), the platform is in lock-down: every valve is commanded 5 V (closed) and the
   cylinder controllers' commands are ignored until roll and pitch are back inside
   (thesis 4.1: "all valves will be zeroed and valve updates from the PC will no longer be
   processed, until roll and pitch angles are less than 30 degrees").

During lock-down the cylinder controllers keep stepping (their filters follow the measured
strokes), so the first command after recovery starts from current velocity estimates.

Conventions: heave is the platform heave H above h0 (m, :mod:`msplab.models.kinematics`),
pitch and roll the ship's 3-2-1 angles (rad), strokes from the retracted end (m).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from msplab.compiled import BufferedCall
from msplab.models import kinematics
from msplab.models.parameters import Parameters, PlatformGeometry, resolve
from msplab.platform.controller import Controller, ControllerError, make_controller
from msplab.models.parameters import VALVE_CLOSED


STROKE_MARGIN = kinematics.STROKE_MARGIN


class PlatformController:
    """Three cylinder controllers behind the platform kinematics, with lock-down.

    Parameters
    ----------
    cylinders : sequence of three Controller
        Controllers of cylinders 1, 2, 3 (strokes in m).
    geometry : PlatformGeometry
        Table B.3.
    stroke : float
        Cylinder stroke length, m.
    stroke_margin : float
        Clearance a stroke reference must keep from each end stop, m.
    lockdown : float
        Roll and pitch limit beyond which the platform locks down, rad.

    Attributes
    ----------
    preview : int
        Reference rows read per step (the largest of the cylinders').
    locked : bool
        The last step was in lock-down.
    lockdowns : int
        Number of times lock-down was entered since :meth:`reset`.
    measured : ndarray, shape (3,)
        Heave (m), pitch and roll (rad) the measured strokes show (last step; NaN if no pose).
    stroke_reference : ndarray, shape (3,)
        Stroke references of the last step, m.
    """

    def __init__(
        self,
        cylinders: Sequence[Controller],
        geometry: PlatformGeometry,
        stroke: float = kinematics.STROKE_RANGE[1],
        stroke_margin: float = STROKE_MARGIN,
        lockdown: float = kinematics.LOCKDOWN,
    ) -> None:
        self.cylinders = tuple(cylinders)
        if len(self.cylinders) != 3:
            raise ControllerError(f"PlatformController needs 3 cylinder controllers, got {len(self.cylinders)}")
        if not (math.isfinite(stroke_margin) and 0.0 <= stroke_margin < stroke / 2):
            raise ControllerError(
                f"PlatformController stroke_margin = {stroke_margin!r} m: allowed [0, {stroke / 2}) m"
            )
        if not (math.isfinite(lockdown) and 0.0 < lockdown <= kinematics.LOCKDOWN):
            raise ControllerError(
                f"PlatformController lockdown = {lockdown!r} rad: allowed (0, {kinematics.LOCKDOWN:.6g}] rad"
            )
        self.geometry = geometry
        self.limits = (stroke_margin, stroke - stroke_margin)
        self.lockdown = lockdown
        self.preview = max(int(getattr(c, "preview", 1)) for c in self.cylinders)
        # evaluated into bound arrays: the lock-down check runs it every sample on the master node
        self._forward = BufferedCall(kinematics.forward_chunk_function(geometry, chunk=1))
        self.reset()

    @classmethod
    def from_params(
        cls,
        params: Parameters | str | None = None,
        controller: str = "slmc",
        stroke_margin: float = STROKE_MARGIN,
        **options: Any,
    ) -> "PlatformController":
        """The thesis's platform controller: one ``controller`` per cylinder, Table 7.1 values.

        Parameters
        ----------
        params : Parameters, str or None
            Parameter set (None: ``"thesis"``); its ``cylinders`` give the per-cylinder
            values, its ``geometry`` the kinematics.
        controller : str
            Cylinder controller name for :func:`~msplab.platform.make_controller`, built
            with ``cylinder=0, 1, 2``.
        stroke_margin : float
            Clearance from the end stops, m.
        **options
            Passed to every cylinder controller (e.g. ``friction_function=False``).
        """
        params = resolve(params)
        cylinders = [make_controller(controller, params, cylinder=i, **options) for i in range(3)]
        return cls(cylinders, params.geometry, params.actuator.stroke, stroke_margin)

    def reset(self) -> None:
        """Reset the cylinder controllers and the lock-down state."""
        for c in self.cylinders:
            c.reset()
        self.locked = False
        self.lockdowns = 0
        self.measured = np.full(3, np.nan)
        self.stroke_reference = np.full(3, np.nan)

    def attitude(self, strokes: np.ndarray) -> np.ndarray:
        """Heave (m), pitch, roll (rad) shown by one set of strokes (m); NaN where no pose.

        Unlike :func:`msplab.models.kinematics.forward` this does not raise outside the
        lock-down: detecting that is this controller's job.

        Parameters
        ----------
        strokes : array_like, shape (3,)
            p1, p2, p3, m.

        Returns
        -------
        ndarray, shape (3,)
            Heave (m), ship pitch and roll (rad).
        """
        (out,) = self._forward(np.asarray(strokes, float).reshape(3))
        if not out[-1] <= kinematics.RESIDUAL_TOL:
            return np.full(3, np.nan)
        return out[:3].copy()

    def stroke_references(self, reference: np.ndarray, t0: float | None = None) -> np.ndarray:
        """Stroke references for heave/pitch/roll rows, checked against the stroke limits.

        Parameters
        ----------
        reference : array_like, shape (N, 3)
            Heave (m), pitch (rad), roll (rad) per sample.
        t0 : float or None
            Time of row 0, s, for error messages (None: name rows by index).

        Returns
        -------
        ndarray, shape (N, 3)
            p1, p2, p3 per sample, m.

        Raises
        ------
        ControllerError
            Naming the first row (sample) out of the workspace or the stroke limits.
        """
        ref = np.asarray(reference, float).reshape(-1, 3)
        where = "reference" if t0 is None else f"reference at t = {t0:.2f} s, preview"
        try:
            strokes = np.column_stack(kinematics.inverse(ref[:, 0], ref[:, 1], ref[:, 2], self.geometry))
        except ValueError as err:  # WorkspaceError or a non-finite value, naming the sample
            raise ControllerError(f"{where}: {err}") from None
        low, high = self.limits
        tol = kinematics.STROKE_TOL
        bad = np.argwhere((strokes < low - tol) | (strokes > high + tol))
        if bad.size:
            k, i = bad[0]
            raise ControllerError(
                f"{where} sample {k}: heave {ref[k, 0]:.4g} m, pitch {math.degrees(ref[k, 1]):.4g} deg, "
                f"roll {math.degrees(ref[k, 2]):.4g} deg needs p{i + 1} = {strokes[k, i]:.4g} m, outside "
                f"the stroke limits [{low:.4g}, {high:.4g}] m"
            )
        return strokes

    def step(self, t: float, y: Any, r: Any) -> np.ndarray:
        """One sample of the platform controller.

        Parameters
        ----------
        t : float
            Sample time, s.
        y : array_like, shape (3,)
            Measured strokes p1, p2, p3, m.
        r : array_like, shape (K, 3) or (3,)
            Heave (m), pitch, roll (rad) reference preview, row 0 now.

        Returns
        -------
        ndarray, shape (3,)
            Valve voltages of cylinders 1, 2, 3, V.

        Raises
        ------
        ControllerError
            For a non-finite measurement, or a reference out of the workspace or stroke
            limits (naming ``t`` and the preview row).
        """
        y = np.asarray(y, float).reshape(-1)
        if y.shape != (3,):
            raise ControllerError(f"PlatformController.step at t = {t!r} s: y has shape {y.shape}, expected (3,)")
        bad = np.flatnonzero(~np.isfinite(y))
        if bad.size:
            raise ControllerError(
                f"PlatformController.step at t = {t!r} s: measured p{bad[0] + 1} = {float(y[bad[0]])!r} m is not finite"
            )
        strokes = self.stroke_references(r, t0=t)
        self.stroke_reference = strokes[0]
        u = np.array([c.step(t, y[i], strokes[:, i]) for i, c in enumerate(self.cylinders)])
        self.measured = shown = self.attitude(y)
        inside = abs(shown[1]) <= self.lockdown and abs(shown[2]) <= self.lockdown  # False for NaN
        if not inside:
            if not self.locked:
                self.lockdowns += 1
            self.locked = True
            return np.full(3, VALVE_CLOSED)
        self.locked = False
        return u
