"""DAQP's C sources, for the MPC's single-precision build (``msplab codegen mpc --float``).

The casadi wheel ships DAQP as ``libdaqpstat.a`` compiled for double, so CasADi's generated
daqp interface cannot run with ``casadi_real = float`` against it. DAQP itself supports
single precision at compile time (``-DDAQP_SINGLE_PRECISION`` makes its ``c_float`` a
``float``), so the float package compiles DAQP from its sources, which the ``daqp`` source
distribution on PyPI carries (``csrc/``, MIT licence). ``make test`` fetches them once into
the virtual environment (``python -m msplab.codegen.daqp_source``: ``pip download`` of the
sdist, unpacked under ``<venv>/src/``); ``$MSPLAB_DAQP_SRC`` points elsewhere. Nothing is
fetched while generating code or testing.

The sources are DAQP :data:`VERSION`, newer than the one inside casadi: CasADi's generated
interface still names the exit flag ``EXIT_OPTIMAL`` (:data:`DEFINES` maps it to
``DAQP_EXIT_OPTIMAL``) and declares its solve with ``double**`` arguments it never reads
(:data:`CFLAGS` lets gcc pass the float pointers). Whether that DAQP solves the same QP as
casadi's is not assumed: the tests build the same package in double against these sources
and compare it with the Python MPC to 1e-9 V.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from msplab.codegen.package import CodegenError, CSources

VERSION = "0.11.0"
"""The ``daqp`` source distribution whose ``csrc/`` the float build compiles."""
DEFINES = ("-DEXIT_OPTIMAL=DAQP_EXIT_OPTIMAL",)
"""Preprocessor flags of every build against these sources (module docstring)."""
SINGLE = ("-DDAQP_SINGLE_PRECISION",)
"""... and of a float build: DAQP's ``c_float`` is ``float``."""
CFLAGS = ("-Wno-incompatible-pointer-types",)
"""Compiler flags of such a build (module docstring)."""
ENVIRONMENT = "MSPLAB_DAQP_SRC"
"""Environment variable naming an unpacked ``daqp-VERSION`` directory (one holding ``csrc/``)."""


def default_directory() -> Path:
    """Where :func:`fetch` unpacks the sources: ``<sys.prefix>/src/daqp-VERSION``."""
    return Path(sys.prefix) / "src" / f"daqp-{VERSION}"


def source_directory() -> Path:
    """The unpacked ``daqp-VERSION`` directory (``$MSPLAB_DAQP_SRC`` or :func:`default_directory`).

    Raises
    ------
    CodegenError
        If it holds no ``csrc/src/daqp.c`` (the message says how to fetch the sources).
    """
    directory = Path(os.environ.get(ENVIRONMENT) or default_directory())
    if not (directory / "csrc" / "src" / "daqp.c").is_file():
        raise CodegenError(
            f"DAQP {VERSION} sources not found in {directory} (a float MPC build compiles DAQP in single "
            f"precision): run `make test` once, or `{sys.executable} -m msplab.codegen.daqp_source`, or set "
            f"${ENVIRONMENT} to an unpacked daqp-{VERSION} sdist"
        )
    return directory


def daqp_sources(precision: str) -> CSources:
    """The :class:`~msplab.codegen.package.CSources` of DAQP for a package of ``precision``."""
    root = source_directory() / "csrc"
    return CSources(
        name="daqp", headers=root / "include", sources=root / "src", license=source_directory() / "LICENSE",
        cppflags=DEFINES + (SINGLE if precision == "float" else ()), cflags=CFLAGS,
        note=f"DAQP {VERSION} from its PyPI source distribution (MIT)",
    )


def fetch(directory: Path | None = None) -> Path:
    """Download the ``daqp`` sdist with pip and unpack it into ``directory`` (default
    :func:`default_directory`); nothing is done if it is there already.

    Raises
    ------
    CodegenError
        If pip fails or the archive holds no ``csrc/``.
    """
    directory = Path(directory or default_directory())
    if (directory / "csrc" / "src" / "daqp.c").is_file():
        return directory
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--no-binary", "daqp",
             f"daqp=={VERSION}", "-d", tmp], capture_output=True, text=True)
        archive = Path(tmp) / f"daqp-{VERSION}.tar.gz"
        if done.returncode != 0 or not archive.is_file():
            raise CodegenError(f"pip download daqp=={VERSION} failed ({done.returncode}): {done.stderr.strip()[-1500:]}")
        with tarfile.open(archive) as tar:
            # the "data" filter (no links out, no special files) where this Python has it (3.11.4+)
            tar.extractall(tmp, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
        unpacked = Path(tmp) / f"daqp-{VERSION}"
        if not (unpacked / "csrc" / "src" / "daqp.c").is_file():
            raise CodegenError(f"{archive.name}: no csrc/src/daqp.c inside")
        directory.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(directory, ignore_errors=True)
        shutil.copytree(unpacked, directory)
    return directory


if __name__ == "__main__":
    print(fetch())


__all__ = ["CFLAGS", "DEFINES", "ENVIRONMENT", "SINGLE", "VERSION", "daqp_sources", "default_directory", "fetch",
           "source_directory"]
