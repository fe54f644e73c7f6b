"""qp's node loop in compiled code (:file:`nodeloop.c`), for the free arc.

Where a node has no rows besides its bounds (the hardware box; no scene, no tension cap, no rate limit,
no posture pull, the DAQP back-end), :func:`eqplan.planners.qp.plan_qp` hands whole runs of nodes to
one C call: the predictor, the Gauss-Newton iteration, the box QP (DAQP's C library, shipped with
CasADi) and the tip task's model (CasADi-generated C, the same code as :class:`.base.TipModel`) with no
Python in between.  The call releases the GIL (``ctypes``), so threads that plan other problems run at
the same time.  It stops at the first node it cannot finish, and the Python loop goes on from there
(refused nodes; a node the direct iteration misses, whose whole search, the homotopy and the restarts,
is one more C call: :meth:`CompiledLoop.search`); then it takes over again.

The loop's library does not depend on the arm: it is compiled once (and kept in the disk cache), and it
calls the tip task through the address of the arm's compiled model, the library that
:class:`.base.TipModel` loads (compiled once per arm anyway).  Without a compiler, with
``EQPLAN_NO_JIT`` set, or when the build fails (logged), :func:`loop_of` returns None and the Python
loop does every node: the same algorithm, with answers equal to round-off (the tests compare both).
"""

from __future__ import annotations

import ctypes
import functools
import logging
from pathlib import Path

import casadi as ca
import numpy as np

from ..kinematics.arm import Arm, shared_compiled
from ..kinematics.evaluate import HOT_FLAGS, checked_address, compile_library, compiled_library, work_folder
from .base import tip_model

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("nodeloop.c")
#: Compiler flags of the loop (the model is the arm's tip-model library, the one :class:`.base.TipModel`
#: loads, built with :data:`eqplan.kinematics.evaluate.HOT_FLAGS`): the hot path of the free arc.
FLAGS = ["-O2"]
# Arrays go to C as addresses (``ctypes.c_void_p``), each checked by :func:`_ptr`: numpy's ``ndpointer``
# argument types cost about 30 us per array per call (its ``data_as``), more than a node's C work.
_P_DOUBLE = _P_INT = _P_CHAR = ctypes.c_void_p
_KINDS = {"d": np.float64, "i": np.intc, "c": np.uint8}


def _ptr(a: np.ndarray, kind: str) -> int:
    """The address of the C-contiguous array ``a`` of the C type ``kind`` (``d`` double, ``i`` int,
    ``c`` unsigned char), checked: the C code reads it as such."""
    return checked_address(a, _KINDS[kind])


def _casadi_folder() -> Path:
    return Path(ca.__file__).parent


# a scene's arguments of eq_converge and eq_search: eq_clearance's address, the functions, the packed
# scene (ints, doubles), margin, within, damper, rows at most, the clearances' count
_SCENE = [ctypes.c_void_p] * 4 + [ctypes.c_double] * 3 + [ctypes.c_int, _P_INT]
_NO_SCENE = (None, None, None, None, 0.0, 0.0, 0.0, 0, None)
#: The tip task's generated functions that the loop calls (CasADi's names for the Function ``tip_task``).
_MODEL = ("tip_task", "tip_task_work")


class SceneRows:
    """The clearance of a :class:`~eqplan.constraints.clearance.ClearanceLimit` for the compiled loop: its
    rows in each step's QP (the pairs below ``margin + INFLUENCE``, damped by ``DAMPER``) and the exact
    check of each step's end, as the constraint gives them to the Python loop."""

    def __init__(self, clear):
        from ..constraints.clearance import DAMPER, INFLUENCE

        self.clear = clear
        packed = clear.body.compiled
        fn, functions, ints, doubles, most = packed.c_arguments
        margin = clear.margin
        self._head = (fn, functions, ints, doubles, margin, margin + INFLUENCE, DAMPER, most)
        self._packed = packed  # keeps the scene's arrays alive

    def arguments(self, checks: int) -> tuple:
        """The scene's arguments of :c:func:`eq_converge` and :c:func:`eq_search`, counting into ``checks``."""
        return (*self._head, checks)

    def counted(self, checks: int) -> None:
        """Add the clearances the C code computed to the constraint's count (as the Python loop's would)."""
        self.clear.body.checks += checks


@functools.cache
def _library() -> ctypes.CDLL:
    """The loop's library (one per process; raises as :func:`~eqplan.kinematics.evaluate.compile_library`)."""
    casadi = _casadi_folder()
    flags = [*FLAGS, f"-I{casadi / 'include'}"]
    link = [f"-L{casadi}", "-ldaqp", f"-Wl,-rpath,{casadi}", "-lm"]
    return compile_library("nodeloop", [str(SOURCE)], flags, link, ctypes.CDLL, work_folder())


class CompiledLoop:
    """The compiled node loop of one arm (thread-safe: the C code keeps no state between calls)."""

    def __init__(self, arm: Arm):
        self.dof = arm.dof
        self._lib = lib = _library()
        self._model = model = compiled_library(tip_model(arm).function, HOT_FLAGS)  # kept: C calls into it
        # every entry point begins with the model's two functions and the arm's 2N
        self._task = tuple(ctypes.cast(getattr(model, name), ctypes.c_void_p).value for name in _MODEL)
        v = ctypes.c_void_p
        f = lib.eq_plan_nodes
        f.restype = ctypes.c_int
        i, d = ctypes.c_int, ctypes.c_double
        f.argtypes = [v, v, i, i, i, _P_DOUBLE, _P_DOUBLE, _P_CHAR, _P_DOUBLE, _P_DOUBLE]
        f.argtypes += [d, d, i, d, d, d, d, i, _P_DOUBLE, _P_INT, _P_DOUBLE, _P_INT]
        f.argtypes += [_P_DOUBLE, _P_INT, _P_DOUBLE, _P_INT]
        self._run = f
        g = lib.eq_converge
        g.restype = ctypes.c_int
        g.argtypes = [v, v, i, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, d, d, i, d, d, d, d]
        g.argtypes += [_P_INT, _P_DOUBLE, _P_INT, *_SCENE]
        self._converge = g
        h = lib.eq_search
        h.restype = ctypes.c_int
        h.argtypes = [v, v, i, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, _P_DOUBLE, d, d, i, d, d, d, d]
        h.argtypes += [i, i, _P_DOUBLE, d, i, _P_DOUBLE, d, d, _P_DOUBLE, _P_INT, _P_DOUBLE, _P_INT, _P_INT, *_SCENE, i]
        self._search = h

    def converge(
        self, q, p_t, a_t, lb, ub, *, pos_tol, dir_tol, max_iter, opts, limits, solves: np.ndarray, scene=None
    ):
        """:meth:`eqplan.planners.node_solver.NodeSolver.converge` of one node in C (no posture or tension, no
        rows but the clearance of ``scene``, a :class:`SceneRows` or None): ``(q, converged, iterations,
        pos_err, dir_err)``; the box QPs solved are added to ``solves``, the clearances computed to the
        scene's count."""
        q = np.array(q, dtype=float)
        iters, errors = np.zeros(1, dtype=np.intc), np.zeros(2)
        head, _keep = self._node(q, p_t, a_t, lb, ub, pos_tol, dir_tol, max_iter, opts, limits)
        checks = np.zeros(1, dtype=np.intc)
        tail = _NO_SCENE if scene is None else scene.arguments(_ptr(checks, "i"))
        ok = self._converge(*head, _ptr(iters, "i"), _ptr(errors, "d"), _ptr(solves, "i"), *tail)
        if scene is not None:
            scene.counted(int(checks[0]))
        if ok < 0:
            raise MemoryError("the compiled node loop could not allocate its work space")
        return q, bool(ok), int(iters[0]), float(errors[0]), float(errors[1])

    def _node(self, q, p_t, a_t, lb, ub, pos_tol, dir_tol, max_iter, opts, limits) -> tuple[list, list]:
        """The arguments that :c:func:`eq_converge` and :c:func:`eq_search` begin with (one node's start,
        target, bounds, tolerances and damping), and the arrays they point into (kept alive by the caller
        during the call)."""
        arrays = [np.ascontiguousarray(v, dtype=float) for v in (q, p_t, a_t, lb, ub)]
        head = [*self._task, self.dof, *(_ptr(a, "d") for a in arrays), pos_tol, dir_tol, max_iter]
        return head + [opts.damping, opts.max_step, limits["max_damping"], limits["slow_damping"]], arrays

    def search(
        self,
        q,
        p_t,
        a_t,
        lb,
        ub,
        rng,
        direct,
        *,
        pos_tol,
        dir_tol,
        max_iter,
        budget,
        restarts,
        length,
        opts,
        limits,
        solves: np.ndarray,
        scene=None,
        restart_draws: int = 0,
    ):
        """:meth:`eqplan.planners.node_solver.NodeSolver.search` of one node in C (no rows but the clearance
        of ``scene``, as :meth:`converge`): the direct iteration (unless ``direct``, its ``(q, pos_err,
        dir_err)``), the homotopy and the restarts, within ``budget`` Gauss-Newton steps.  ``(q, reached,
        steps, pos_err, dir_err)``.

        The restarts start from ``rng.uniform(lb, ub)``, drawn here for all of them (with a scene, each
        restart draws until a configuration keeps the margin, ``1 + restart_draws`` at most); afterwards
        ``rng`` is left where the Python search leaves it, having drawn the configurations it would have.
        """
        lb, ub = np.ascontiguousarray(lb, dtype=float), np.ascontiguousarray(ub, dtype=float)
        before = rng.bit_generator.state
        per_restart = 1 if scene is None else 1 + restart_draws
        draws = np.ascontiguousarray(rng.uniform(lb, ub, (restarts * per_restart, self.dof)))
        q = np.ascontiguousarray(q, dtype=float)
        q_direct, ep, ed = (q, 0.0, 0.0) if direct is None else direct
        q_direct = np.ascontiguousarray(q_direct, dtype=float)
        out, total, errors, drawn = np.empty(self.dof), np.zeros(1, dtype=np.intc), np.zeros(2), np.zeros(1, np.intc)
        head, _keep = self._node(q, p_t, a_t, lb, ub, pos_tol, dir_tol, max_iter, opts, limits)
        checks = np.zeros(1, dtype=np.intc)
        tail = _NO_SCENE if scene is None else scene.arguments(_ptr(checks, "i"))
        ok = self._search(
            *head,
            budget,
            restarts,
            _ptr(draws, "d"),
            length,
            direct is not None,
            _ptr(q_direct, "d"),
            float(ep),
            float(ed),
            _ptr(out, "d"),
            _ptr(total, "i"),
            _ptr(errors, "d"),
            _ptr(solves, "i"),
            _ptr(drawn, "i"),
            *tail,
            restart_draws,
        )
        if scene is not None:
            scene.counted(int(checks[0]))
        if ok < 0:
            raise MemoryError("the compiled node loop could not allocate its work space")
        rng.bit_generator.state = before
        rng.uniform(lb, ub, (int(drawn[0]), self.dof))
        return out, bool(ok), int(total[0]), float(errors[0]), float(errors[1])

    def run(self, k0: int, state: LoopState, lb: np.ndarray, ub: np.ndarray, tol: dict, opts, limits: dict) -> int:
        """Plan nodes from ``k0`` on in C; returns the node the Python loop goes on with (``nodes`` when
        all are done).  ``state`` holds the targets, the outputs and the last node and history."""
        s = state
        lb, ub = np.ascontiguousarray(lb, dtype=float), np.ascontiguousarray(ub, dtype=float)
        a = s.address
        k = self._run(
            *self._task,
            self.dof,
            s.nodes,
            k0,
            a["positions"],
            a["directions"],
            a["refused"],
            _ptr(lb, "d"),
            _ptr(ub, "d"),
            tol["pos_tol"],
            tol["dir_tol"],
            opts.max_iter,
            opts.damping,
            opts.max_step,
            limits["max_damping"],
            limits["slow_damping"],
            s.degree,
            a["q"],
            a["hist_k"],
            a["hist_q"],
            a["hist_len"],
            a["out"],
            a["iters"],
            a["errors"],
            a["solves"],
        )
        if k < 0:
            raise MemoryError("the compiled node loop could not allocate its work space")
        return k


class LoopState:
    """Buffers shared by the compiled loop and the Python loop of one plan (C-contiguous)."""

    def __init__(self, positions, directions, refused, out, q, degree: int, solves: np.ndarray):
        """solves: the (1,) count of box QPs solved in compiled code, added to by every call."""
        self.nodes = n = len(out)
        q = np.asarray(q, dtype=float)
        dof, keep = len(q), degree + 1
        # the doubles and the ints each in one block, cut into views: a plan takes 5 addresses, not 11
        d = np.zeros(8 * n + dof + keep * dof)
        self.positions, self.directions = d[: 3 * n].reshape(n, 3), d[3 * n : 6 * n].reshape(n, 3)
        self.errors, self.q = d[6 * n : 8 * n].reshape(n, 2), d[8 * n : 8 * n + dof]
        self.hist_q = d[8 * n + dof :].reshape(keep, dof)
        i = np.zeros(n + keep + 1, dtype=np.intc)
        self.iters, self.hist_k, self.hist_len = i[:n], i[n : n + keep], i[n + keep :]
        self.positions[:] = positions
        self.directions[:] = directions
        self.q[:] = q
        self.refused = np.zeros(n, dtype=np.uint8)
        if refused:
            self.refused[list(refused)] = 1
        self.out = out
        self.degree = degree
        self.solves = solves
        pd, pi = _ptr(d, "d"), _ptr(i, "i")
        self.address = {
            "positions": pd,
            "directions": pd + 8 * 3 * n,
            "errors": pd + 8 * 6 * n,
            "q": pd + 8 * 8 * n,
            "hist_q": pd + 8 * (8 * n + dof),
            "iters": pi,
            "hist_k": pi + 4 * n,
            "hist_len": pi + 4 * (n + keep),
            "refused": _ptr(self.refused, "c"),
            "out": _ptr(out, "d"),
            "solves": _ptr(solves, "i"),
        }
        """Each buffer's checked address (the buffers are updated in place, never replaced)."""

    def put_history(self, history: list) -> None:
        """The Python loop's history ``[(node, q), ...]`` into the buffers."""
        self.hist_len[0] = len(history)
        for i, (k, q) in enumerate(history):
            self.hist_k[i], self.hist_q[i] = k, q

    def history(self) -> list:
        """The buffers' history as the Python loop keeps it."""
        return [(int(self.hist_k[i]), self.hist_q[i].copy()) for i in range(int(self.hist_len[0]))]


def loop_of(arm: Arm) -> CompiledLoop | None:
    """The compiled node loop of ``arm`` (built once per arm and process), or None without it."""
    failure = "could not compile qp's node loop, planning node by node in Python"
    return shared_compiled(arm, "compiled_node_loop", CompiledLoop, failure, log)
