"""A generated C package for one CasADi Function: source, header, Makefile, example loop.

:func:`write_package` writes into one directory

``NAME.c``, ``NAME.h``
    The Function from :class:`casadi.CodeGenerator` (``with_header``; ``casadi_real`` is
    ``double``, or ``float`` for a controller without a double unit, as the thesis's dsPIC).
``main.c``
    An example loop: per line of stdin the *streamed* inputs' numbers (comma or space
    separated, in the order of ``stream``), one call, one line of the *printed* outputs on
    stdout; *fed-back* inputs take the named output of the previous call (a controller's
    state); every other input keeps its initial value. On end of input it prints
    ``calls=N median_ns=... p99_ns=... max_ns=... failures=F`` on stderr, the wall time of
    the calls alone (``clock_gettime(CLOCK_MONOTONIC)``).
``Makefile``
    ``make`` builds ``libNAME.so`` (for :func:`casadi.external`) and ``NAME_loop`` with
    ``$(CC) $(CFLAGS)`` (default ``gcc -O2``).
``LIB/`` (only with :class:`CSources`)
    A library's headers, its ``src/*.c`` and its licence, compiled with the package.
``manifest.json``
    What the package holds (name, precision, inputs, outputs, the loop's wiring, the
    caller's ``meta``), read back by :func:`read_package`.

:func:`build` runs ``make``, :func:`load_function` loads the shared library as a
Function, :func:`run_program` pipes rows through the example loop.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

PRECISIONS = ("double", "float")
"""``casadi_real`` choices."""
PRINT_FORMAT = {"double": "%.17g", "float": "%.9g"}
"""printf format of the example loop's outputs: enough digits to round-trip the type."""
MANIFEST = "manifest.json"


class CodegenError(ValueError):
    """Generated code could not be written, built, loaded or run (the message says which and why)."""


@dataclass(frozen=True)
class CSources:
    """A C library compiled into a package from its sources (e.g. DAQP in single precision).

    :func:`write_package` copies ``headers`` to ``NAME/`` and ``sources`` (its ``*.c``) to
    ``NAME/src/`` inside the package, with the licence, so the package is self-contained
    (the generated code includes ``<NAME/...h>``); the Makefile compiles them into the
    library and the example loop.

    Attributes
    ----------
    name : str
        Directory name in the package (and the generated code's include prefix).
    headers, sources : Path
        Directories of the library's ``.h`` and ``.c`` files.
    license : Path
        The library's licence file, copied beside its headers.
    cppflags, cflags : tuple of str
        Preprocessor and compiler flags its build needs.
    note : str
        What it is, for the Makefile's comment.
    """

    name: str
    headers: Path
    sources: Path
    license: Path
    cppflags: tuple[str, ...] = ()
    cflags: tuple[str, ...] = ()
    note: str = ""


@dataclass(frozen=True)
class Package:
    """A generated package on disk (module docstring).

    Attributes
    ----------
    directory : Path
    manifest : dict
        Contents of ``manifest.json``.
    """

    directory: Path
    manifest: dict

    @property
    def name(self) -> str:
        """Function name (its C symbol)."""
        return self.manifest["function"]

    @property
    def precision(self) -> str:
        """``"double"`` or ``"float"``."""
        return self.manifest["precision"]

    @property
    def library(self) -> Path:
        """The shared library ``make`` builds."""
        return self.directory / f"lib{self.name}.so"

    @property
    def program(self) -> Path:
        """The example loop ``make`` builds."""
        return self.directory / f"{self.name}_loop"

    def files(self) -> dict[str, int]:
        """Files of the package and their sizes, bytes."""
        return {p.name: p.stat().st_size for p in sorted(self.directory.iterdir()) if p.is_file()}


def _vector(value: Any, size: int, what: str) -> list[float]:
    arr = np.asarray(value, float).reshape(-1, order="F")  # a matrix column by column, as CasADi stores it
    if arr.size != size or not np.all(np.isfinite(arr)):
        raise CodegenError(f"{what} has {arr.size} values ({arr.tolist()[:6]}...): expected {size} finite numbers")
    return arr.tolist()


def write_package(
    function: ca.Function,
    out: str | Path,
    stream: Sequence[str],
    feedback: Mapping[str, str] | None = None,
    initial: Mapping[str, Any] | None = None,
    print_outputs: Sequence[str] | None = None,
    precision: str = "double",
    meta: Mapping[str, Any] | None = None,
    casadi_libraries: Sequence[str] = (),
    sources: CSources | None = None,
) -> Package:
    """Write ``function``'s C package into ``out`` (created; an older package's files replaced
    and its build outputs removed, so nothing stale is loaded before :func:`build`).

    Parameters
    ----------
    function : casadi.Function
        With named inputs and outputs; its name is the C symbol.
    out : str or Path
        Directory.
    stream : sequence of str
        Inputs the example loop reads from each stdin line, in this order.
    feedback : mapping of str to str
        ``input -> output`` carried from one call to the next (e.g. ``{"state": "state_next"}``).
    initial : mapping of str to array_like
        Values of the non-streamed inputs (the first call's, for fed-back ones); a matrix
        as a 2-D array (or its nonzeros column by column, as CasADi stores it); default 0.
    print_outputs : sequence of str or None
        Outputs printed per line (None: every output that is not fed back).
    precision : str
        ``"double"`` or ``"float"`` (``casadi_real``).
    meta : mapping or None
        JSON-serialisable notes kept in the manifest (e.g. the settings compiled in).
    casadi_libraries : sequence of str
        Static libraries shipped inside the ``casadi`` package that the code links
        against (e.g. ``"libdaqpstat.a"`` for the daqp QP solver); the Makefile then
        takes headers and libraries from ``CASADI_DIR`` (this installation's, overridable).
    sources : CSources or None
        A library compiled from its sources into the package instead (:class:`CSources`).

    Returns
    -------
    Package

    Raises
    ------
    CodegenError
        For an unknown precision, input or output name, an input both streamed and fed
        back, or initial values of the wrong size; or if ``out`` is a file.
    """
    if precision not in PRECISIONS:
        raise CodegenError(f"precision = {precision!r}: allowed {', '.join(PRECISIONS)}")
    if casadi_libraries and sources is not None:
        raise CodegenError(f"{function.name()}: link casadi's libraries {list(casadi_libraries)} or compile "
                           f"{sources.name} from its sources, not both")
    feedback = dict(feedback or {})
    initial = dict(initial or {})
    names_in, names_out = function.name_in(), function.name_out()
    for what, names, allowed in (
        ("stream", list(stream), names_in), ("feedback input", list(feedback), names_in),
        ("feedback output", list(feedback.values()), names_out), ("initial", list(initial), names_in),
        ("print_outputs", list(print_outputs or ()), names_out),
    ):
        bad = [n for n in names if n not in allowed]
        if bad:
            raise CodegenError(f"{what} {bad} of {function.name()}: allowed {allowed}")
    both = sorted(set(stream) & (set(feedback) | set(initial)))
    if both:
        raise CodegenError(f"inputs {both} of {function.name()} are streamed and also fed back or given initial values")
    for i, o in feedback.items():
        if function.sparsity_in(i).nnz() != function.sparsity_out(o).nnz():
            raise CodegenError(f"feedback {i} <- {o}: {function.sparsity_in(i).nnz()} vs {function.sparsity_out(o).nnz()} values")
    if print_outputs is None:
        print_outputs = [o for o in names_out if o not in feedback.values()]
    values = {
        name: _vector(initial.get(name, np.zeros(function.nnz_in(k))), function.nnz_in(k), f"initial {name!r}")
        for k, name in enumerate(names_in) if name not in stream
    }
    directory = Path(out)
    if directory.exists() and not directory.is_dir():
        raise CodegenError(f"{directory}: is a file, expected a directory for the package")
    directory.mkdir(parents=True, exist_ok=True)
    name = function.name()
    for stale in (f"{name}.o", f"lib{name}.so", f"{name}_loop"):
        (directory / stale).unlink(missing_ok=True)
    if sources is not None:
        _copy_sources(sources, directory)
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": precision})
    generator.add(function)
    generator.generate(f"{directory}/")
    manifest = {
        "function": name, "precision": precision, "casadi": ca.__version__,
        "inputs": {n: function.nnz_in(k) for k, n in enumerate(names_in)},
        "outputs": {n: function.nnz_out(k) for k, n in enumerate(names_out)},
        "stream": list(stream), "feedback": feedback, "initial": values, "print": list(print_outputs),
        "meta": dict(meta or {}),
        "sources": None if sources is None else {"name": sources.name, "note": sources.note,
                                                  "cppflags": list(sources.cppflags), "cflags": list(sources.cflags)},
    }
    (directory / "main.c").write_text(_main_c(function, manifest))
    (directory / "Makefile").write_text(_makefile(name, casadi_libraries, sources))
    try:
        text = json.dumps(manifest, indent=1, allow_nan=False)
    except ValueError as err:
        raise CodegenError(f"meta of {name}: {err} (write inf or nan as strings)") from None
    (directory / MANIFEST).write_text(text + "\n")
    return Package(directory, manifest)


def read_package(directory: str | Path) -> Package:
    """The package :func:`write_package` wrote into ``directory``.

    Raises
    ------
    CodegenError
        If ``directory`` holds no readable ``manifest.json``.
    """
    path = Path(directory) / MANIFEST
    try:
        return Package(Path(directory), json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError) as err:
        raise CodegenError(f"{path}: not a generated package ({err}); write one with `msplab codegen`") from None


def build(package: Package, cflags: str = "-O2") -> float:
    """Run ``make`` in the package (library and example loop); returns the wall time, s.

    Raises
    ------
    CodegenError
        If ``make`` or ``gcc`` is missing, or the build fails (with the compiler's message).
    """
    missing = [tool for tool in ("make", "gcc") if shutil.which(tool) is None]
    if missing:
        raise CodegenError(f"building {package.directory} needs {' and '.join(missing)} on PATH")
    start = time.perf_counter()
    done = subprocess.run(["make", "-s", "-C", str(package.directory), f"CFLAGS={cflags}"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise CodegenError(f"make in {package.directory} failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return time.perf_counter() - start


def load_function(package: Package) -> ca.Function:
    """The built shared library as a CasADi Function (``casadi.external``), double precision only.

    Raises
    ------
    CodegenError
        For a float package (its interface is ``float*``; use :func:`run_program`) or a
        library that has not been built.
    """
    if package.precision != "double":
        raise CodegenError(
            f"{package.directory}: a {package.precision} package cannot be loaded as a CasADi Function "
            "(casadi.external passes double); run its example loop with run_program"
        )
    if not package.library.is_file():
        raise CodegenError(f"{package.library} does not exist: build the package first (make -C {package.directory})")
    return ca.external(package.name, str(package.library))


def run_program(package: Package, rows: np.ndarray) -> tuple[np.ndarray, dict[str, int]]:
    """Pipe ``rows`` through the built example loop.

    Parameters
    ----------
    package : Package
    rows : array_like, shape (N, n_stream)
        One row per call: the streamed inputs' values, in the manifest's ``stream`` order.

    Returns
    -------
    outputs : ndarray, shape (N, n_print)
        The printed outputs per call.
    timing : dict
        ``calls``, ``median_ns``, ``p99_ns``, ``max_ns`` (wall time per call) and ``failures``
        (calls that returned non-zero).

    Raises
    ------
    CodegenError
        If the program is not built or exits with an error.
    """
    if not package.program.is_file():
        raise CodegenError(f"{package.program} does not exist: build the package first (make -C {package.directory})")
    data = np.atleast_2d(np.asarray(rows, float))
    text = "\n".join(",".join(repr(float(v)) for v in row) for row in data) + "\n"
    done = subprocess.run([str(package.program)], input=text, capture_output=True, text=True)
    if done.returncode != 0:
        raise CodegenError(f"{package.program} exited with {done.returncode}: {done.stderr.strip()[-2000:]}")
    lines = done.stdout.split()
    outputs = np.array([[float(v) for v in line.split(",")] for line in lines]).reshape(len(lines), -1)
    summary = done.stderr.strip().splitlines()[-1]
    timing = {key: int(value) for key, value in (item.split("=") for item in summary.split())}
    return outputs, timing


def _copy_sources(sources: CSources, directory: Path) -> None:
    target = directory / sources.name
    shutil.rmtree(target, ignore_errors=True)
    (target / "src").mkdir(parents=True)
    for header in sorted(sources.headers.glob("*.h")):
        shutil.copy2(header, target)
    for source in sorted(sources.sources.glob("*.c")):
        shutil.copy2(source, target / "src")
    shutil.copy2(sources.license, target / "LICENSE")


def _makefile(name: str, casadi_libraries: Sequence[str], sources: CSources | None = None) -> str:
    casadi = ""
    if casadi_libraries:
        casadi = (f"# headers and {', '.join(casadi_libraries)} as shipped inside the casadi Python package\n"
                  f"CASADI_DIR = {Path(ca.__file__).parent}\nCPPFLAGS = -I$(CASADI_DIR)/include\n")
    objects = f"{name}.o"
    if sources is not None:
        casadi += (f"# {sources.note}: {sources.name}/, compiled with the package\n"
                   f"CPPFLAGS = -I. -I{sources.name} {' '.join(sources.cppflags)}\n"
                   f"EXTRA_CFLAGS = {' '.join(sources.cflags)}\n"
                   f"LIB_SRC = $(wildcard {sources.name}/src/*.c)\n")
        objects += " $(LIB_SRC:.c=.o)"
    libs = " ".join([*(f"$(CASADI_DIR)/{lib}" for lib in casadi_libraries), "-lm"])
    return f"""# Generated by msplab codegen: `make` builds the shared library and the example loop.
CC = gcc
CFLAGS = -O2
{casadi}LDLIBS = {libs}

all: lib{name}.so {name}_loop

%.o: %.c
\t$(CC) $(CPPFLAGS) $(CFLAGS) $(EXTRA_CFLAGS) -fPIC -c $< -o $@

{name}.o: {name}.c {name}.h

lib{name}.so: {objects}
\t$(CC) -shared {objects} -o $@ $(LDLIBS)

{name}_loop: main.c {objects}
\t$(CC) $(CPPFLAGS) $(CFLAGS) main.c {objects} -o $@ $(LDLIBS)

clean:
\trm -f {objects} lib{name}.so {name}_loop

.PHONY: all clean
"""


def _c_array(values: Sequence[float]) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}" if values else "{0}"


def _main_c(function: ca.Function, manifest: dict) -> str:
    name = manifest["function"]
    inputs, outputs = manifest["inputs"], manifest["outputs"]
    buffers, wiring, reads, feeds, prints = [], [], [], [], []
    for k, (n, size) in enumerate(inputs.items()):
        init = manifest["initial"].get(n, [])
        buffers.append(f"static casadi_real in_{k}[{max(size, 1)}] = {_c_array(init)};  /* {n} */")
        wiring.append(f"  arg[{k}] = in_{k};")
    for k, (n, size) in enumerate(outputs.items()):
        buffers.append(f"static casadi_real out_{k}[{max(size, 1)}];  /* {n} */")
        wiring.append(f"  res[{k}] = out_{k};")
    offset = 0
    for n in manifest["stream"]:
        k, size = function.index_in(n), inputs[n]
        reads.append(f"    for (i = 0; i < {size}; ++i) in_{k}[i] = (casadi_real) row[{offset} + i];  /* {n} */")
        offset += size
    for i_name, o_name in manifest["feedback"].items():
        k, j = function.index_in(i_name), function.index_out(o_name)
        feeds.append(f"    memcpy(in_{k}, out_{j}, sizeof(casadi_real) * {inputs[i_name]});  /* {i_name} <- {o_name} */")
    fmt = PRINT_FORMAT[manifest["precision"]]
    for n in manifest["print"]:
        j = function.index_out(n)
        prints.append(f'    for (i = 0; i < {outputs[n]}; ++i, sep = ",") printf("%s{fmt}", sep, (double) out_{j}[i]);  /* {n} */')
    n_stream = max(offset, 1)
    nl = "\n"
    return f"""/* Example loop for {name} ({manifest['precision']}), generated by msplab codegen.
 *
 * stdin:  one line per call with the streamed inputs {', '.join(manifest['stream'])}
 *         ({offset} numbers, comma or space separated)
 * stdout: one line per call with the outputs {', '.join(manifest['print'])}
 * stderr: at the end, calls=N median_ns=.. p99_ns=.. max_ns=.. failures=F (time of the calls alone)
 * Fed back from call to call: {', '.join(f'{i} <- {o}' for i, o in manifest['feedback'].items()) or 'nothing'}.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "{name}.h"

{nl.join(buffers)}
static const casadi_real* arg[{name}_SZ_ARG];
static casadi_real* res[{name}_SZ_RES];
static casadi_int iw[{name}_SZ_IW + 1];
static casadi_real w[{name}_SZ_W + 1];

static int compare(const void* a, const void* b) {{
  long long x = *(const long long*) a, y = *(const long long*) b;
  return (x > y) - (x < y);
}}

static int parse(char* line, double* row, int n) {{
  int k = 0;
  char* p = line;
  while (k < n) {{
    char* end;
    while (*p == ',' || *p == ' ' || *p == '\\t') ++p;
    if (*p == '\\n' || *p == '\\0') break;
    row[k] = strtod(p, &end);
    if (end == p) return -1;
    p = end;
    ++k;
  }}
  while (*p == ',' || *p == ' ' || *p == '\\t' || *p == '\\r' || *p == '\\n') ++p;
  return *p == '\\0' ? k : -1;
}}

int main(void) {{
  char line[65536];
  double row[{n_stream}];
  long long* ns = NULL;
  long long calls = 0, capacity = 0, failures = 0, lineno = 0;
  int i, mem;
  const char* sep;
  struct timespec t0, t1;
{nl.join(wiring)}
  {name}_incref();
  mem = {name}_checkout();
  while (fgets(line, sizeof line, stdin)) {{
    ++lineno;
    if (parse(line, row, {offset}) != {offset}) {{
      fprintf(stderr, "stdin line %lld: expected {offset} numbers ({', '.join(manifest['stream'])})\\n", lineno);
      return 2;
    }}
{nl.join(reads)}
    clock_gettime(CLOCK_MONOTONIC, &t0);
    if ({name}(arg, res, iw, w, mem)) ++failures;
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (calls == capacity) {{
      capacity = capacity ? 2 * capacity : 4096;
      ns = realloc(ns, sizeof(long long) * capacity);
      if (!ns) return 3;
    }}
    ns[calls++] = (t1.tv_sec - t0.tv_sec) * 1000000000LL + (t1.tv_nsec - t0.tv_nsec);
    sep = "";
{nl.join(prints)}
    printf("\\n");
{nl.join(feeds)}
  }}
  {name}_release(mem);
  {name}_decref();
  if (calls) qsort(ns, calls, sizeof(long long), compare);
  fprintf(stderr, "calls=%lld median_ns=%lld p99_ns=%lld max_ns=%lld failures=%lld\\n", calls,
          calls ? ns[calls / 2] : 0, calls ? ns[(calls * 99) / 100] : 0, calls ? ns[calls - 1] : 0, failures);
  free(ns);
  return 0;
}}
"""
