"""Fast numeric evaluation of CasADi Functions from Python.

A plain ``f(x)`` call costs tens of microseconds of argument conversion;
:class:`FastFunction` binds numpy buffers once (``Function.buffer``) so that a
call costs about two microseconds plus the arithmetic.  :func:`compiled`
turns a Function into machine code with the system C compiler (CasADi's
``shell`` JIT), and :class:`BatchFunction` evaluates many configurations
through a compiled ``Function.map`` parallelised with OpenMP.  Without a
working compiler both fall back to CasADi's virtual machine, with a logged
warning.  Set ``EQPLAN_NO_JIT=1`` to skip the compiler.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import logging
import os
import shutil
import sys
import tempfile
import threading

import casadi as ca
import numpy as np

log = logging.getLogger(__name__)

#: Configurations per compiled map call; a batch is cut into chunks of this size.
CHUNK = 16384
#: Batches up to this size are evaluated one by one (no compilation needed).
SMALL_BATCH = 64
#: Compiler flags of the JIT.  No -ffast-math: the model relies on IEEE NaN semantics.
JIT_FLAGS = ["-O3", "-march=native", "-fopenmp"]


_jit_dir: str | None = None


def jit_options(flags: list[str], linker_flags: list[str] | None = None) -> dict:
    """CasADi Function options that compile it with the system C compiler.

    Generated sources and libraries go to one temporary folder per process
    (removed at exit), never to the current directory.
    """
    global _jit_dir
    if _jit_dir is None:
        _jit_dir = tempfile.mkdtemp(prefix="eqplan-jit-")
        atexit.register(shutil.rmtree, _jit_dir, ignore_errors=True)
    # the folder is removed as a whole at exit, so CasADi need not clean up file by file
    opts = {"flags": flags, "directory": _jit_dir, "cleanup": False}
    if linker_flags:
        opts["linker_flags"] = linker_flags
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": True, "jit_cleanup": False, "jit_options": opts}


@contextlib.contextmanager
def _quiet_native_stderr():
    """Silence C++ messages on file descriptor 2 (CasADi warns, falsely for
    generated code, that its own virtual machine has no OpenMP)."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def compiled(f: ca.Function) -> ca.Function:
    """``f`` compiled to machine code by the system C compiler, or ``f`` itself
    (with a logged warning) when that fails or ``EQPLAN_NO_JIT`` is set."""
    if os.environ.get("EQPLAN_NO_JIT"):
        return f
    args = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
    try:
        return ca.Function(f.name(), args, f.call(args), jit_options(["-O2"]))
    except RuntimeError as exc:
        log.warning("could not compile %s, using CasADi's VM: %s", f.name(), exc)
        return f


class FastFunction:
    """Call a CasADi Function of dense inputs on numpy vectors with little overhead.

    Not thread-safe: one instance owns one set of buffers.  Returns views of the
    output buffers (column-major nonzeros), valid until the next call; copy
    them to keep them.
    """

    def __init__(self, f: ca.Function):
        self.function = f
        self._buf, self._trigger = f.buffer()
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        if len(args) != len(self._args):
            raise TypeError(f"{self.function.name()} takes {len(self._args)} arguments, got {len(args)}")
        for dst, src in zip(self._args, args, strict=True):
            dst[:] = src
        self._trigger()
        return self._res


#: Compiled batch functions are never unloaded: unloading a JIT library while
#: the OpenMP runtime it pulled in still has worker threads crashes the process.
_KEEP_LOADED: list[ca.Function] = []
_openmp_pinned = False


def _pin_openmp() -> None:
    """Load the OpenMP runtime once for the whole process, so no dlclose can unload it."""
    global _openmp_pinned
    if not _openmp_pinned:
        # idle workers sleep instead of spinning on the other core between batches
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        name = ctypes.util.find_library("gomp") or "libgomp.so.1"
        try:
            ctypes.CDLL(name, mode=ctypes.RTLD_GLOBAL)
        except OSError as exc:
            log.debug("could not pre-load %s: %s", name, exc)
        _openmp_pinned = True


class BatchFunction:
    """Evaluate a one-input, one-output Function on many rows at once.

    The map over :data:`CHUNK` columns (OpenMP threads in compiled code) is
    built and compiled on the first large batch (about 0.3 s), then reused.
    """

    def __init__(self, f: ca.Function):
        self.function = f
        self._one: FastFunction | None = None
        self._many: FastFunction | None = None
        self._lock = threading.Lock()

    def _compiled(self) -> FastFunction:
        with self._lock:
            if self._many is None:
                f = self.function
                x = ca.MX.sym("x", f.nnz_in(0), CHUNK)
                name = f.name() + "_batch"
                g = None
                if not os.environ.get("EQPLAN_NO_JIT"):
                    opts = jit_options(JIT_FLAGS, ["-fopenmp"])
                    try:  # the generated C code parallelises the map with OpenMP
                        _pin_openmp()
                        with _quiet_native_stderr():
                            mapped = f.map(CHUNK, "openmp")
                        g = ca.Function(name, [x], [mapped(x)], opts)
                        _KEEP_LOADED.append(g)
                    except RuntimeError as exc:  # no working C compiler here
                        log.warning("could not compile %s, batches use CasADi's VM: %s", name, exc)
                if g is None:
                    g = ca.Function(name, [x], [f.map(CHUNK, "serial")(x)])
                self._many = FastFunction(g)
            return self._many

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x: (B, nnz_in).  Returns (B, nnz_out), the column-major nonzeros of each output."""
        x = np.asarray(x, dtype=float)
        b, nin = x.shape
        out = np.empty((b, self.function.nnz_out(0)))
        if b <= SMALL_BATCH:
            if self._one is None:
                self._one = FastFunction(self.function)
            for k in range(b):
                out[k] = self._one(x[k])[0]
            return out
        fast = self._compiled()
        arg = fast._args[0].reshape(CHUNK, nin)  # column k of the map's input = row k
        res = fast._res[0].reshape(CHUNK, -1)
        for start in range(0, b, CHUNK):
            stop = min(start + CHUNK, b)
            arg[: stop - start] = x[start:stop]
            fast._trigger()
            out[start:stop] = res[: stop - start]
        return out
