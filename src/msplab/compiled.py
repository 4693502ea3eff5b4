"""CasADi Functions generated as C, compiled once and cached across processes.

:func:`compile_function` writes a Function's C code with CasADi's ``CodeGenerator``,
compiles it with the machine's C compiler into a shared library and loads it back with
``casadi.external``. The library is kept in :func:`cache_dir` under the SHA-256 of the
generated source, the CasADi version, the compiler and its flags: every parameter value
that is baked into the model is a literal of that source, so the key changes exactly when
the model or a baked-in value does, and another process (a Dask worker, the next run) that
builds the same model loads the library instead of compiling it. Libraries are written to a
temporary name and renamed into place, so processes compiling the same model at once never
load a half-written file.

Where no C compiler is found (``$CC``, ``cc``, ``gcc``), or compiling fails, the Function
runs on CasADi's virtual machine instead: the same numbers, slower; a RuntimeWarning says so
once per process. ``MSPLAB_COMPILE=0`` in the environment forces the virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

CACHE_ENV = "MSPLAB_CACHE"
"""Environment variable naming the cache directory (default ``~/.cache/msplab/casadi``)."""
COMPILE_ENV = "MSPLAB_COMPILE"
"""Environment variable: ``0`` runs every Function on the CasADi virtual machine."""
FLAGS = ("-O2", "-shared", "-fPIC")
"""C compiler flags of the cached libraries."""

_fallback_warned = False


def c_compiler() -> str | None:
    """The C compiler to use (``$CC``, else cc or gcc on the PATH), or None."""
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def cache_dir() -> Path:
    """Directory of the compiled libraries (``$MSPLAB_CACHE``, default ``~/.cache/msplab/casadi``)."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "msplab" / "casadi"


def compiling_enabled() -> bool:
    """True unless ``MSPLAB_COMPILE=0`` or no C compiler is found."""
    return os.environ.get(COMPILE_ENV, "1") != "0" and c_compiler() is not None


def _warn_fallback(reason: str) -> None:
    global _fallback_warned
    if not _fallback_warned:
        _fallback_warned = True
        warnings.warn(
            f"msplab runs its CasADi models on the virtual machine, not compiled: {reason}",
            RuntimeWarning,
            stacklevel=3,
        )


def library_path(fun: ca.Function) -> tuple[Path, str]:
    """Where :func:`compile_function` keeps ``fun``'s library, and its C source.

    Returns
    -------
    (Path, str)
        The library path in :func:`cache_dir` (named by the key) and the generated C code.
    """
    gen = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
    gen.add(fun)
    source = gen.dump()
    key = hashlib.sha256(
        "\0".join([source, ca.__version__, str(c_compiler()), *FLAGS]).encode()
    ).hexdigest()[:32]
    return cache_dir() / f"{fun.name()}_{key}.so", source


def _build(source: str, target: Path, compiler: str) -> None:
    """Compile ``source`` into the shared library ``target`` (atomic rename into place)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build_") as tmp:
        c_file = Path(tmp) / (target.stem + ".c")
        c_file.write_text(source)
        so_file = Path(tmp) / target.name
        done = subprocess.run(
            [compiler, *FLAGS, str(c_file), "-o", str(so_file), "-lm"],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            raise RuntimeError(f"{compiler} failed on {target.stem}.c: {done.stderr.strip()[-500:]}")
        os.replace(so_file, target)


def compile_function(fun: ca.Function) -> ca.Function:
    """``fun`` compiled to C and loaded from the cache, or ``fun`` itself on the VM.

    Parameters
    ----------
    fun : casadi.Function
        A Function CasADi can generate code for (SX, MX, ``fast_newton`` rootfinders,
        ``map``/``mapaccum``), with the name the library's entry point takes.

    Returns
    -------
    casadi.Function
        The compiled Function (same inputs, outputs and numbers), or ``fun`` if compiling
        is off or impossible (see the module docstring; warned once per process).
    """
    compiler = c_compiler()
    if os.environ.get(COMPILE_ENV, "1") == "0":
        return fun
    if compiler is None:
        _warn_fallback("no C compiler found (set CC, or install cc or gcc)")
        return fun
    target, source = library_path(fun)
    try:
        if not target.exists():
            _build(source, target, compiler)
        return ca.external(fun.name(), str(target))
    except (OSError, RuntimeError) as err:
        _warn_fallback(str(err))
        return fun


class BufferedCall:
    """A dense Function evaluated on numpy arrays bound once (CasADi's buffer interface).

    A plain call converts every argument to a DM and back (about 50 us for the twin's
    sample); evaluating into bound arrays takes a few microseconds.

    Parameters
    ----------
    fun : casadi.Function
        Every input and output dense.
    """

    def __init__(self, fun: ca.Function) -> None:
        for kind, n, sparsity in (("input", fun.n_in(), fun.sparsity_in), ("output", fun.n_out(), fun.sparsity_out)):
            for i in range(n):
                if not sparsity(i).is_dense():
                    raise ValueError(f"{fun.name()} {kind} {i} is sparse: BufferedCall takes dense Functions only")
        self._buffer, self._evaluate = fun.buffer()
        self._inputs = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._outputs = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        for i, a in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Evaluate on ``args``, each a vector of its input's length (a matrix input
        column-major); the outputs are the bound vectors, overwritten by the next call."""
        for bound, value in zip(self._inputs, args, strict=True):
            bound[:] = value
        return self.evaluate()

    @property
    def inputs(self) -> list[np.ndarray]:
        """The bound input vectors: write into them (``call.inputs[1][:] = p``) to set some
        inputs once and the rest per :meth:`evaluate`; never rebind them."""
        return self._inputs

    @property
    def outputs(self) -> list[np.ndarray]:
        """The bound output vectors of the last evaluation (column-major)."""
        return self._outputs

    def evaluate(self) -> list[np.ndarray]:
        """Evaluate on the bound :attr:`inputs` as they are; returns the bound outputs."""
        self._evaluate()
        return self._outputs

    @property
    def return_code(self) -> int:
        """The last evaluation's return code (generated code: non-zero when it failed)."""
        return int(self._buffer.ret())

    def stats(self) -> dict:
        """The last evaluation's statistics (``Function.stats`` of this buffer's memory)."""
        return self._buffer.stats()
