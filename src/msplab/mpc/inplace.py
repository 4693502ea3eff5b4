"""CasADi Functions evaluated in place on numpy arrays, for the controllers' per-sample calls.

Calling a :class:`casadi.Function` from Python converts every input to a ``DM`` and every
output back (``.full()``): for the EKF's 4-state transition that is about 35 us of a 2 us
evaluation, and half the cost of the MPC's QP call. ``Function.buffer()`` binds the
Function's inputs and outputs to memory given once; :class:`InPlaceFunction` gives it numpy
arrays, so a call is: write the changed inputs into :attr:`InPlaceFunction.inputs`, call,
read :attr:`InPlaceFunction.outputs` (overwritten by the next call; copy what is kept).
Results are bitwise those of an ordinary call (the same compiled evaluation).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def _dense(function: ca.Function) -> ca.Function:
    """``function`` itself when all its inputs and outputs are dense, else a wrapper that is."""
    sparse = [function.sparsity_in(i) for i in range(function.n_in())]
    sparse += [function.sparsity_out(i) for i in range(function.n_out())]
    if all(s.is_dense() for s in sparse):
        return function
    args = [ca.MX.sym(function.name_in(i), *function.size_in(i)) for i in range(function.n_in())]
    res = [ca.densify(r) for r in function.call(args)]
    return ca.Function(function.name(), args, res, function.name_in(), function.name_out())


class InPlaceFunction:
    """``function`` bound to numpy arrays (module docstring).

    Parameters
    ----------
    function : casadi.Function
        Any Function; sparse inputs or outputs are densified by a wrapper.

    Attributes
    ----------
    function : casadi.Function
        The (dense) Function evaluated.
    inputs, outputs : list of ndarray
        One array per input / output, of its shape (column-major views of the bound memory):
        assign into them (``f.inputs[0][:] = z``), never rebind them.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = _dense(function)
        f = self.function
        buffer, self._evaluate = f.buffer()
        self._buffer = buffer
        flat_in = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        flat_out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(flat_in):
            buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(flat_out):
            buffer.set_res(i, memoryview(a))
        self._memory = (flat_in, flat_out)  # the bound arrays; the views below share them
        self.inputs = [a.reshape(f.size_in(i), order="F") for i, a in enumerate(flat_in)]
        self.outputs = [a.reshape(f.size_out(i), order="F") for i, a in enumerate(flat_out)]

    def __call__(self) -> list[np.ndarray]:
        """Evaluate on the current :attr:`inputs`; returns :attr:`outputs`."""
        self._evaluate()
        return self.outputs

    @property
    def return_code(self) -> int:
        """The last evaluation's return code (0: no error raised by the Function)."""
        return int(self._buffer.ret())

    def stats(self) -> dict:
        """The last evaluation's statistics (``Function.stats`` of this memory)."""
        return self._buffer.stats()
