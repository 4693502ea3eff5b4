"""The EMPS benchmark's own identification: inverse dynamics, least squares (IDIM-LS).

The benchmark (Janot, Gautier, Brunot 2019; ``/work/shared/data/emps/SOURCE.md``) identifies
``gtau vir = M qdd + Fv qd + Fc sign(qd) + offset`` by ordinary least squares on filtered,
differentiated and decimated data, in this order:

1. force ``y = gtau vir`` (N);
2. the position through a 4th-order Butterworth low-pass at 5 x 20 Hz, zero phase
   (:func:`scipy.signal.butter`, :func:`scipy.signal.filtfilt` with MATLAB's edge padding of
   3 (filter order) samples, where scipy's default pads 3 (order + 1));
3. velocity and acceleration by central differences of the filtered position, then of the
   velocity (:func:`numpy.gradient`);
4. the first :data:`SKIP` samples dropped (edge effects);
5. the observation matrix ``[qdd, qd, sign(qd), 1]``;
6. "parallel filtering": every column and the force decimated by ``nd = round(0.8 fs / 2 /
   (2 x 20 Hz)) = 10`` (the filter of :func:`scipy.signal.decimate`: an order-8 Chebyshev I low-pass at 0.8 of
   the new Nyquist frequency, zero phase, then every nd-th sample aligned on the last one, as
   MATLAB's ``decimate`` keeps them);
7. ordinary least squares (:func:`numpy.linalg.lstsq`); standard errors from the residual
   standard deviation and ``diag((X^T X)^-1)``; relative error ``100 ||y - X theta|| / ||y||``.

:func:`idim_ls` returns that fit; :func:`relative_error` applies the same processing to another
experiment (the benchmark's cross-test validation on the pulses file). It sits beside msplab's
simulation-error fit (:func:`msplab.identification.load.fit_emps`), which the CLI reports too.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, cheby1, filtfilt

from msplab.identification.fitting import FitReport, residual_stats
from msplab.identification.realdata import EmpsData

BANDWIDTH = 20.0
"""Position-loop bandwidth the benchmark's filters are sized from, Hz."""
SKIP = 49
"""Leading samples dropped after differentiation."""
NAMES = ("mass", "viscous", "F_coulomb", "offset")
"""Parameters in the order of the observation matrix's columns (kg, N s/m, N, N)."""


def observation(data: EmpsData) -> tuple[np.ndarray, np.ndarray]:
    """Decimated observation matrix (n, 4) and force (n,) of one experiment (steps 1-6)."""
    dt = float(np.median(np.diff(data.t)))
    nyquist = 0.5 / dt
    b, a = butter(4, 5.0 * BANDWIDTH / nyquist)
    q = filtfilt(b, a, data.q, padlen=3 * (len(b) - 1))
    qd = np.gradient(q, dt)
    qdd = np.gradient(qd, dt)
    X = np.column_stack([qdd, qd, np.sign(qd), np.ones_like(q)])[SKIP:]
    y = (data.gtau * data.vir)[SKIP:]
    nd = int(round(0.8 * nyquist / (2.0 * BANDWIDTH)))
    return np.column_stack([_decimate(X[:, j], nd) for j in range(X.shape[1])]), _decimate(y, nd)


def _decimate(x: np.ndarray, nd: int) -> np.ndarray:
    """MATLAB's ``decimate(x, nd)``: scipy's zero-phase Chebyshev I filter, samples aligned on the last."""
    filtered = x if nd == 1 else _lowpass(x, nd)
    n_out = -(-len(x) // nd)
    first = nd - (nd * n_out - len(x)) - 1
    return filtered[first::nd]


def _lowpass(x: np.ndarray, nd: int) -> np.ndarray:
    """The anti-aliasing filter of :func:`scipy.signal.decimate` (order-8 Chebyshev I, 0.05 dB ripple,
    cut-off 0.8 of the new Nyquist frequency), run forward and backward, not yet downsampled."""
    b, a = cheby1(8, 0.05, 0.8 / nd)
    return filtfilt(b, a, x, padlen=3 * (len(b) - 1))


def relative_error(data: EmpsData, theta: np.ndarray) -> float:
    """``100 ||y - X theta|| / ||y||`` (percent) on ``data`` processed as in :func:`observation`."""
    X, y = observation(data)
    return float(100.0 * np.linalg.norm(y - X @ theta) / np.linalg.norm(y))


def idim_ls(data: EmpsData) -> FitReport:
    """IDIM-LS of the module docstring on one EMPS experiment.

    Returns
    -------
    FitReport
        ``mass`` (kg), ``viscous`` (N s/m), ``F_coulomb``, ``offset`` (N) with the benchmark's
        standard errors; ``extra``: ``relative_error_percent``, ``condition_number``,
        ``samples`` (decimated rows).
    """
    X, y = observation(data)
    theta, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ theta
    sigma = np.linalg.norm(r) / np.sqrt(len(y) - len(theta))
    std = sigma * np.sqrt(np.diag(np.linalg.inv(X.T @ X)))
    return FitReport(
        method="idim-ls",
        estimates=dict(zip(NAMES, map(float, theta))),
        std=dict(zip(NAMES, map(float, std))),
        residuals=residual_stats(r),
        extra={
            "relative_error_percent": float(100.0 * np.linalg.norm(r) / np.linalg.norm(y)),
            "condition_number": float(np.linalg.cond(X)),
            "samples": int(len(y)),
        },
    )
