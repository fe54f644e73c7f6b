"""The body's clearance in one compiled call (:file:`clearance.c`).

:class:`eqplan.constraints.clearance.BodyClearance` computes the clearance of a configuration through
numpy: a broad phase of about 15 array operations per obstacle kind, one compiled call per kernel, and the
chain rule to the angles, about 0.2 ms per configuration from Python.  Here the same computation is one C
call: the broad phase and the chain rule in C (:file:`clearance.c`), calling the arm's body model and the
pair kernels in their own compiled libraries (the same builds as the Python path's), and the scene packed
once into two arrays.  The
answers are the Python path's pair for pair, in the same order (tested).  The call releases the GIL.

The same library gives ``nlp``'s clearance rows (:mod:`.clearance_rows`) two loops in C that Python
drove one call at a time: the body model at every node with rows (:meth:`ClearanceLibrary.bodies`) and the
chunks of a compiled kernel map (:class:`MapRows`, for :class:`~.distance.ColumnMap`), each calling the
same build as the Python loop did, so with the same values to the bit.

Without a compiler, with ``EQPLAN_NO_JIT`` set, or when the build fails (logged), :func:`library_of`
returns None and :class:`BodyClearance` keeps its numpy path (and the rows their Python loops).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import threading
from pathlib import Path

import numpy as np

from ..kinematics.arm import Arm, shared_compiled
from ..kinematics.body import body_model
from ..kinematics.evaluate import checked_address, compile_library, compiled_library, work_folder
from .distance import KERNELS

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("clearance.c")
#: The driver's compiler flags.
FLAGS = ["-O2"]
#: Values per obstacle in the packed scene: the kernel's parameters (padded to 15), the radius, the
#: bounding centre and the extent (clearance.c's STRIDE).
PARAMS = 15
STRIDE = PARAMS + 7
#: clearance.c's modes.
ROWS, LEAST, MINIMUM = 0, 1, 2
_KERNEL_IDS = {name: i for i, name in enumerate(KERNELS)}

_P = ctypes.c_void_p


class ClearanceLibrary:
    """The compiled clearance of one arm (thread-safe: the C code keeps no state between calls).

    :file:`clearance.c` is compiled once for all arms; it calls the arm's body model and the kernels
    through their addresses, in the very libraries that :class:`~eqplan.kinematics.body.BodyModel` and
    the kernels' :func:`~eqplan.kinematics.evaluate.compiled` functions load (the same builds, from the
    disk cache), so that a new arm compiles nothing here.
    """

    def __init__(self, arm: Arm):
        self.dof = arm.dof
        self._lib = _driver()
        libraries = [compiled_library(body_model(arm).function)]
        names = ["body"]
        for name, (build, _, _) in KERNELS.items():
            libraries.append(_kernel_library(name, build))
            names.append(name)
        addresses = []
        for lib, name in zip(libraries, names, strict=True):
            addresses += [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value]
            addresses += [ctypes.cast(getattr(lib, f"{name}_work"), ctypes.c_void_p).value]
        self._libraries = libraries  # kept loaded
        self.functions = (ctypes.c_void_p * len(addresses))(*addresses)
        i, d = ctypes.c_int, ctypes.c_double
        f = self._lib.eq_clearance
        f.restype, f.argtypes = ctypes.c_int, [_P, i, _P, _P, _P, d, i, _P, _P, _P, _P]
        g = self._lib.eq_clearance_along
        g.restype, g.argtypes = ctypes.c_int, [_P, i, _P, _P, _P, d, _P]
        h = self._lib.eq_bodies
        h.restype, h.argtypes = ctypes.c_int, [_P, i, i, _P, i, _P]
        self._one, self._along, self._bodies = f, g, h
        self._size = body_model(arm).function.nnz_out(0)
        self.address = ctypes.cast(self._lib.eq_clearance, ctypes.c_void_p).value
        """:c:func:`eq_clearance`'s address, for C code that calls it (the compiled node loop in a scene)."""

    def bodies(self, q) -> np.ndarray:
        """(S, size) the body model's outputs at each flat configuration ``q`` (S, 2N) in one call: the
        joint centres then their Jacobian, column-major, as :class:`~eqplan.kinematics.body.BodyModel`'s
        calls one by one give them (the same library: the same values to the bit)."""
        q = np.ascontiguousarray(q, dtype=float).reshape(-1, self.dof)
        out = np.empty((len(q), self._size))
        at = checked_address(q, np.float64)
        if self._bodies(self.functions, len(q), self.dof, at, self._size, out.ctypes.data):
            raise MemoryError("the compiled clearance could not allocate its work space")
        return out


_kernel_libraries: dict[str, ctypes.CDLL] = {}
_lock = threading.Lock()


def _kernel_library(name: str, build) -> ctypes.CDLL:
    """The compiled library of one pair kernel (built once per process, for every arm)."""
    with _lock:
        if name not in _kernel_libraries:
            _kernel_libraries[name] = compiled_library(build())
        return _kernel_libraries[name]


@functools.cache
def _driver() -> ctypes.CDLL:
    """:file:`clearance.c` compiled (once per process; kept in the disk cache)."""
    work = work_folder()
    return compile_library("clearance", [str(SOURCE)], FLAGS, ["-lm"], ctypes.CDLL, work)


class PackedScene:
    """One scene's obstacles and self pairs packed for :class:`ClearanceLibrary` (see clearance.c)."""

    def __init__(self, library: ClearanceLibrary, body):
        """body: the :class:`eqplan.constraints.clearance.BodyClearance` whose pairs these are."""
        self.lib = library
        self.dof = library.dof
        self.links = body.links
        kernels, starts, index, rows = [], [], [], []
        for kernel, idx, par, radius, centre, extent in body.groups:
            kernels.append(_KERNEL_IDS[kernel])
            starts.append(len(index))
            for j in range(len(idx)):
                row = np.zeros(STRIDE)
                row[: par.shape[1]] = par[j]
                row[PARAMS] = radius[j]
                row[PARAMS + 1 : PARAMS + 4] = centre[j]
                row[PARAMS + 4 : PARAMS + 4 + np.size(extent[j])] = extent[j]
                rows.append(row)
                index.append(int(idx[j]))
        starts.append(len(index))
        pairs = np.zeros((0, 2), dtype=int) if body.self_pairs is None else body.self_pairs
        head = [self.links, len(kernels), len(index), len(pairs)]
        self.ints = np.ascontiguousarray(np.concatenate([head, kernels, starts, index, pairs.reshape(-1)]), np.intc)
        self.doubles = np.ascontiguousarray(np.concatenate([[body.r], *rows]) if rows else [body.r], dtype=float)
        self.most = self.links * len(index) + len(pairs)
        """Rows at most of one configuration."""
        self._scene = (checked_address(self.ints, np.intc), checked_address(self.doubles, np.float64))
        self.c_arguments = (library.address, ctypes.addressof(library.functions), *self._scene, self.most)
        """What C code that calls :c:func:`eq_clearance` itself needs (the compiled node loop in a scene):
        its address, the functions' array, the packed scene's two arrays and the rows at most."""

    def _call(self, q, within: float, mode: int, *outputs) -> int:
        """One :c:func:`eq_clearance` call at the flat configuration ``q``; ``outputs``: values, grads, ids
        and least (arrays or None)."""
        q = np.ascontiguousarray(q, dtype=float)
        pointers = [None if a is None else a.ctypes.data for a in outputs]
        at = checked_address(q, np.float64)
        found = self.lib._one(self.lib.functions, self.dof, at, *self._scene, within, mode, *pointers)
        if found < 0:
            raise MemoryError("the compiled clearance could not allocate its work space")
        return found

    def rows(self, q, within: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`BodyClearance.linearise`: the clearances (P,) below ``within`` at the flat configuration
        ``q`` and their gradients (P, 2N)."""
        values, grads = np.empty(self.most), np.empty((self.most, self.dof))
        count = self._call(q, within, ROWS, values, grads, None, None)
        return values[:count], grads[:count]

    def least(self, q, within: float) -> float:
        """The least clearance of ``q`` if it is at most ``within``, else ``inf``."""
        out = np.empty(1)
        self._call(q, within, LEAST, None, None, None, out)
        return float(out[0])

    def minimum(self, q) -> tuple[float, bool, int, int] | None:
        """The exact least clearance of ``q`` and its pair ``(clearance, self pair, link, other)`` (the other
        link, or the obstacle's index in the scene), or None when there is nothing to measure."""
        out, ids = np.empty(1), np.zeros(3, dtype=np.intc)
        found = self._call(q, 0.0, MINIMUM, None, None, ids, out)
        return (float(out[0]), bool(ids[0]), int(ids[1]), int(ids[2])) if found else None

    def along(self, centres: np.ndarray, within: float) -> np.ndarray:
        """:meth:`BodyClearance.along`: (S,) the least clearance of each body of joint centres (S, K, 3) where
        it is at most ``within`` (``inf`` elsewhere)."""
        centres = np.ascontiguousarray(centres, dtype=float).reshape(-1, self.links + 1, 3)
        out = np.empty(len(centres))
        at = checked_address(centres, np.float64)
        if self.lib._along(self.lib.functions, len(centres), at, *self._scene, within, out.ctypes.data):
            raise MemoryError("the compiled clearance could not allocate its work space")
        return out


class MapRows:
    """:c:func:`eq_map_rows`: rows through a compiled map of a :class:`~.distance.ColumnMap`, its chunks in
    one C call (thread-safe: the C code keeps no state between calls)."""

    def __init__(self, mapped):
        """mapped: the ColumnMap's map, a Function of one (width, columns) input."""
        self.columns, self.width = mapped.size2_in(0), mapped.size1_in(0)
        self._library = compiled_library(mapped)  # the build ColumnMap's compiled map loads (disk cache)
        name = mapped.name()
        self._f = [ctypes.cast(getattr(self._library, n), ctypes.c_void_p).value for n in (name, f"{name}_work")]
        self._call = _driver().eq_map_rows
        self._call.restype = ctypes.c_int
        self._call.argtypes = [_P, _P] + [ctypes.c_int] * 4 + [_P, _P]

    def __call__(self, x: np.ndarray, out: int) -> np.ndarray:
        """(B, out) the map's outputs of the rows ``x`` (B, width), C-contiguous."""
        y = np.empty((len(x), out))
        at = checked_address(x, np.float64)
        if self._call(*self._f, self.columns, self.width, out, len(x), at, y.ctypes.data):
            raise MemoryError("the compiled map could not allocate its work space")
        return y


def map_rows(mapped) -> MapRows | None:
    """The :class:`MapRows` of a ColumnMap's map, or None without a compiler (or with ``EQPLAN_NO_JIT``):
    the ColumnMap then loops over its chunks in Python."""
    if os.environ.get("EQPLAN_NO_JIT"):
        return None
    try:
        return MapRows(mapped)
    except RuntimeError as exc:
        log.warning("could not compile the rows of %s, mapping them from Python: %s", mapped.name(), exc)
        return None


def library_of(arm: Arm) -> ClearanceLibrary | None:
    """The compiled clearance of ``arm`` (built once per arm and process), or None without it."""
    failure = "could not compile the body's clearance, measuring it through numpy"
    return shared_compiled(arm, "compiled_clearance", ClearanceLibrary, failure, log)
