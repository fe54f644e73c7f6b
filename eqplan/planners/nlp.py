"""``nlp``: the whole trajectory as one nonlinear program (CasADi + IPOPT).

Sections, in the order of the code:

* decision variables: the active angles of every node, ``Q`` (2N x nodes) [rad];
* objective: joint motion, ``|q_0 - q_start|^2 + sum_k |q_k - q_{k-1}|^2``
  (smoothness; the first term keeps the first node near the start);
* constraints, at every node ``k`` (when the arm has at least 5 angles): the tip position equals the target,
  ``p(q_k) = p_t`` (3), and the tip direction equals the target's, written as
  ``B_k^T a(q_k) / (1 + a(q_k) . a_t) = 0`` with ``B_k`` an orthonormal basis
  of the plane perpendicular to ``a_t``: 2 independent equations, the error
  direction scaled by ``tan(phi/2)``, zero only at ``a = a_t`` and unbounded
  towards ``-a_t`` (plain ``B_k^T a = 0`` also holds at the opposite
  direction, where IPOPT was seen to end); ``a(q_k) . a_t >= 0`` as well;
* an arm of fewer than 5 angles (N <= 2) cannot meet 5 equations per node in
  general: there the objective is the task's least squares instead,
  ``sum_k |p(q_k) - p_t|^2 + |a(q_k) - a_t|^2``, and each node's answer is
  polished by Gauss-Newton to the tolerance;
* limits: the hardware box as bounds on ``Q`` (``limits="box"``, default), or
  the paper's relaxed limit ``cos(p_i) cos(y_i) >= cos(alpha_max)``
  (``limits="relaxed"``);
* clearance (with a scene, ``scene=true``): ``clearance(pair) >= margin +
  CLEAR_SLACK`` (1 mm, so that the motion next to a node can be certified) at
  each node for each pair (link and obstacle, or two links) whose clearance
  at the guess is below ``margin + INFLUENCE``, the same CasADi distances as
  ``qp``'s rows (:mod:`eqplan.constraints.distance`).  Every node of the
  answer is then checked exactly; where one is below the margin (a pair
  that was far at the guess came near), its near pairs join and IPOPT runs
  again (at most ``CLEAR_ROUNDS`` solves).  The rows join the scene-free
  program of the arm and node count (built once) as numeric functions with
  their exact derivatives (:mod:`eqplan.constraints.clearance_rows`): no
  program is derived symbolically per solve.  The approach to the first node
  and the lines between nodes are checked as ``qp``'s (:mod:`.approach`);
* initial guess: the ``qp`` planner's result (``init="qp"``, default), the
  same with a posture pull towards the straight arm (``init="qp-posture"``),
  or the start configuration at every node (``init="start"``, from scratch);
  when IPOPT fails from it (IPOPT is a local method: from a poor guess it can
  end in the restoration phase), the other guesses are tried in turn
  (``retry``), and the summary lists every attempt (a guess whose start is an
  earlier guess's, to the bit, is not solved again: the same program gives
  the same answer; with one node the ``qp-posture`` seed is the ``qp`` seed,
  :func:`_one_qp_seed`).  Nodes that the
  reachability bounds refuse, that the first ``qp`` seed refuses as closed in
  (:mod:`eqplan.enclosure`; no other seed is tried for them), or that no ``qp``
  seed's search reaches (the seeds ``qp`` and ``qp-posture`` in turn), make the
  plan ``unreachable`` without IPOPT: it returns the seed's nodes at once;
* solve: IPOPT with exact Hessians from CasADi; its status and iteration
  count go into the summary.

Without a scene the solver is built once per arm, node count and limit
mode, and reused with the targets as parameters.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np

from ..constraints import Kind, by_kind, cache_key, intersect_bounds, named, node_constraints
from ..constraints import clearance as clearance_limit
from ..constraints import tension as tension_limit
from ..constraints.clearance import BodyClearance, merge_pairs
from ..constraints.clearance_rows import PairRows
from ..constraints.clearance_rows import prepare as prepare_rows
from ..constraints.tension import TensionLimit, plan_within_margins
from ..interrupt import interruptible
from ..kinematics.directions import tangent_basis
from ..kinematics.evaluate import compiled
from ..kinematics.reach import ReachBounds
from ..problem import Problem
from .approach import Approach, check_path, failing_lines, plan_approach
from .base import Plan, Status, tip_model
from .insertion import shortcut
from .nlp_rows import joined
from .node_solver import NodeSolver
from .options import at_least, check_types, one_of, positive
from .qp import QPOptions, plan_qp, prepare_qp, repair_crossings

log = logging.getLogger(__name__)

LIMIT_MODES = ("box", "relaxed")
#: Task equations per node: 3 for the position, 2 for the direction.
TASK_ROWS = 5
#: Initial guesses: the qp planner's result, the same with its posture pull
#: towards the straight arm (closer to the NLP's optimum when the start is
#: straight and the nodes are few), and the start configuration at every node.
GUESSES = ("qp", "qp-posture", "start")


@dataclass(frozen=True)
class NLPOptions:
    """Options of the ``nlp`` planner."""

    init: str = "qp"
    """Initial guess: ``qp`` (the qp planner's result), ``qp-posture`` or ``start`` (from scratch)."""
    retry: bool = True
    """When IPOPT fails from ``init``, try the other guesses of :data:`GUESSES` in turn."""
    limits: str = "box"
    """``box`` (hardware, default) or ``relaxed`` (paper eq. 29)."""
    pos_tol: float = 1e-12
    """Position tolerance per node in [m]."""
    dir_tol_deg: float = 1e-10
    """Direction tolerance per node in [deg]."""
    max_iter: int = 500
    """IPOPT iterations at most."""
    ipopt_tol: float = 1e-10
    """IPOPT's overall (scaled) optimality tolerance."""
    scene: bool = True
    """Keep the body's clearance from the problem's obstacles and from itself (``false``: blind to the scene)."""
    max_rate: float | None = None
    """Optional joint-rate limit in [rad/s] between consecutive nodes (as ``qp``'s).  Nodes left out
    of the NLP (unreachable) are skipped: the limit then binds the nodes on either side of them."""
    tensions: bool = True
    """Keep every node holdable within ``[cables] max_tension`` when the arm has masses: the tensions
    are decision variables, held in equilibrium at every node (``false``: blind to the tensions)."""

    def __post_init__(self):
        check_types(self)
        one_of(self, "init", GUESSES)
        one_of(self, "limits", LIMIT_MODES)
        positive(self, "pos_tol", "dir_tol_deg", "ipopt_tol", "max_rate")
        at_least(self, "max_iter", 1)


#: Pairs whose clearance at the guess (or at the last answer) is below margin + this [m]
#: get a constraint at their node.
INFLUENCE = 0.05
#: With at most this many nodes, when the rounds of :data:`CLEAR_ROUNDS` still leave a node below the
#: margin, one more round gives every pair closer than margin + WIDE_INFLUENCE [m] at the guess a
#: constraint: IPOPT's steps are not bounded, and a link that a step carries into a thin plate (a wall,
#: the face of a box) has a zero clearance gradient there, so a constraint added at that answer cannot
#: push it out again; a few nodes can afford the wider set.
FEW_NODES = 5
WIDE_INFLUENCE = 0.3
#: Clearance constraints ask for this much more than the margin [m]: a standoff.  IPOPT meets its
#: constraints only to its tolerance, and the motion next to a node exactly at the margin cannot be
#: certified by the Lipschitz bound of :mod:`.approach` (the clearance would have to grow as fast as
#: the fastest joint centre moves); 1 mm leaves the certificate room at a few halvings.
CLEAR_SLACK = 1e-3
#: Solves with more pairs, when an answer leaves a node below the margin, before giving up.
CLEAR_ROUNDS = 3
#: Weight of the tensions' sum of squares (relative to the cap) in the objective: tiny, it only makes
#: each node's distribution unique.
TENSION_REGULARISATION = 1e-9
#: IPOPT's successive iterations in its restoration phase at most (``max_resto_iter``; IPOPT's default
#: is 3e6).  A restoration that stalls takes steps of 1e-12 after 40 backtracks each, every one an
#: evaluation of the clearance rows, until ``max_iter``: on an unseen box of the threading benchmark
#: (``box_opening`` seed 5007) both ``qp`` guesses spent 500 iterations so (15 s each) before the start
#: guess solved in 13; with this bound each ends after 83 and the plan, the same, takes 1.3-3.4 s.
RESTORATION_ITERATIONS = 50

#: One node's derivatives (:func:`_mapped_derivatives`) are compiled (and kept in the disk cache) when
#: evaluating them for all nodes takes at least this many of CasADi's VM instructions, about 1 ms (5 ns
#: each, measured): the 5 x 6 arm's take 18,400 a node, so its 101-node arc evaluates them in 10 ms per
#: IPOPT iteration in the VM and 1.0 ms compiled (its plan 0.19 s against 0.06 s, the same nodes to the
#: bit), for 2.2 s of compilation once per arm.  A few nodes' evaluations cost microseconds: a one-node
#: plan would only pay the compilation.
COMPILED_WORK = 200_000

_solvers: dict[tuple, tuple[ca.Function, dict, dict]] = {}
#: Builds of NLPs are serialised (re-entrant: a program is built on another, :func:`_with_tensions`); each
#: built solver has its own lock (see :func:`_build`).
_build_lock = threading.RLock()


def _build(problem: Problem, opts: NLPOptions, spent: list | None = None, constraints: list | None = None):
    """``(solver, bounds, form)`` for the problem's arm and node count, built once per process; the
    seconds spent building it (on the first call) appended to ``spent``.  ``constraints``: the program's
    (default: the planner's, :func:`~eqplan.constraints.node_constraints`).

    ``form["lock"]`` serialises the calls of one solver: IPOPT's statistics
    are read from the solver's memory after the call, which another thread's
    call would overwrite.  (Threads that plan problems of other sizes use
    other solvers and do not wait for each other.)
    """
    arm = problem.arm
    nodes = problem.targets.nodes
    constraints = node_constraints(problem, opts) if constraints is None else constraints
    key = (arm, nodes, opts.max_iter, opts.ipopt_tol, opts.pos_tol, cache_key(constraints))
    with _build_lock:
        if key not in _solvers:
            t0 = time.perf_counter()
            _solvers[key] = _make(problem, opts, constraints=constraints)
            if spent is not None:
                spent.append(time.perf_counter() - t0)
        return _solvers[key]


def _by_kind(constraints) -> tuple[list, list, list]:
    """The constraints as the NLP takes them: bounds on every node's variables, rows of one node (mapped
    over the nodes), and rows between consecutive nodes (a coupled bound ``q_k - q_{k-1}`` or a coupled
    row, from the second node on).  The clearance (a local constraint: the rows of the pairs near each
    node's guess) and the tension limit (its tensions are unknowns of the program) have their own
    parts of :func:`_make`."""
    kinds = by_kind([c for c in constraints if not (c.local or c.auxiliary)])
    return kinds[Kind.BOUND], kinds[Kind.ROW], kinds[Kind.COUPLED_BOUND] + kinds[Kind.COUPLED_ROW]


def _ipopt_options(opts: NLPOptions) -> dict:
    """IPOPT's options (CasADi's ``nlpsol``) of every program."""
    return {
        "calc_lam_p": False,  # multipliers are not used: skip their extra derivative pass
        "calc_lam_x": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.tol": opts.ipopt_tol,
        "ipopt.constr_viol_tol": opts.pos_tol * 0.1,
        "ipopt.max_iter": opts.max_iter,
        "ipopt.max_resto_iter": RESTORATION_ITERATIONS,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.bound_relax_factor": 0.0,  # bounds are hard: IPOPT must not relax them
        "ipopt.honor_original_bounds": "yes",
    }


def _make(problem: Problem, opts: NLPOptions, clearance=None, spent: list | None = None, constraints=None):
    """The NLP of ``problem`` with ``constraints`` (default: the planner's); ``clearance``: ``(body, pairs
    per node)`` adds ``clearance >= margin`` for each pair (:class:`eqplan.constraints.clearance.BodyClearance`)
    to the scene-free program of the arm and node count (:func:`_with_rows`; ``spent``: as :func:`_build`'s).
    A tension limit joins the program of the other constraints (:func:`_with_tensions`)."""
    if clearance is not None:
        return _with_rows(problem, opts, *clearance, spent)
    constraints = node_constraints(problem, opts) if constraints is None else constraints
    limit = named(constraints, "tension")
    if limit is not None:
        free = _build(problem, opts, constraints=[c for c in constraints if c is not limit])
        return _with_tensions(free, limit, problem.targets.nodes, opts)
    arm = problem.arm
    nodes, dof = problem.targets.nodes, arm.dof

    # --- one node's constraints, mapped over all nodes
    least_squares = dof < TASK_ROWS
    q = arm.q_sym
    t = arm.tip_sym(q)
    p_t, a_t, basis = ca.SX.sym("p_t", 3), ca.SX.sym("a_t", 3), ca.SX.sym("B", 2, 3)
    # direction: tan(phi/2) times the error direction (2 rows); 0 only at a = a_t, unbounded near -a_t
    rows = [] if least_squares else [t[:3, 3] - p_t, (basis @ t[:3, 2]) / (1 + ca.dot(t[:3, 2], a_t))]
    rows.append(ca.dot(t[:3, 2], a_t))
    bounds_of, node_rows, coupled = _by_kind(constraints)
    rows += [c.symbolic(q) for c in node_rows]
    residual = ca.sumsqr(ca.vertcat(t[:3, 3] - p_t, t[:3, 2] - a_t))
    node = ca.Function("node", [q, p_t, a_t, ca.vec(basis)], [ca.vertcat(*rows), residual])
    all_nodes = node.map(nodes, "serial")

    # --- decision variables and parameters
    x = ca.MX.sym("Q", dof, nodes)
    par = ca.MX.sym("par", 3 + 3 + 6 + dof, nodes)  # p_t, a_t, vec(B), q_start (col 0)
    # --- objective: joint motion from the start and between nodes
    q_start = par[12:, 0]
    diffs = ca.horzcat(x[:, 0] - q_start, x[:, 1:] - x[:, :-1])
    g_all, res_all = all_nodes(x, par[0:3, :], par[3:6, :], par[6:12, :])
    # fewer angles than task rows: the task is the objective (least squares), not a constraint
    f = ca.sum2(res_all) if least_squares else ca.sumsqr(diffs)
    # --- constraints: the task's, the rate limit between nodes, the clearance of each node's near pairs
    between = [ca.vertcat(*(c.symbolic(x[:, k], x[:, k - 1]) for k in range(1, nodes))) for c in coupled]
    g = ca.vertcat(ca.vec(g_all), *between)
    nlp = {"x": ca.vec(x), "p": ca.vec(par), "f": f, "g": g}
    derivatives = _mapped_derivatives(node, coupled, between, x, par, f, least_squares)
    if derivatives is None:  # a nonlinear row between nodes: the whole program expanded (SX: 1-2 s, 5 x 6, 101)
        solver = ca.nlpsol("trajectory", "ipopt", nlp, dict(_ipopt_options(opts), expand=True))
    else:
        solver = ca.nlpsol("trajectory", "ipopt", nlp, dict(_ipopt_options(opts), expand=False, **derivatives))
    # --- constraint bounds per node: 5 equalities, a . a_t >= 0, relaxed limits
    eq = 0 if least_squares else TASK_ROWS
    lo = [0.0] * eq + [0.0]
    hi = [0.0] * eq + [ca.inf]
    for c in node_rows:
        lo += list(c.lower)
        hi += list(c.upper)
    bounds = {"lbg": np.tile(lo, nodes), "ubg": np.tile(hi, nodes)}
    for c in coupled:
        bounds["lbg"] = np.concatenate([bounds["lbg"], np.tile(c.lower, nodes - 1)])
        bounds["ubg"] = np.concatenate([bounds["ubg"], np.tile(c.upper, nodes - 1)])
    lb, ub = intersect_bounds(bounds_of, dof)
    bounds["lbx"], bounds["ubx"] = np.tile(lb, nodes), np.tile(ub, nodes)
    form = {"least_squares": least_squares, "lock": threading.Lock(), "clearance_rows": 0, "tensions": None}
    return solver, bounds, form


def _blocks(mapped, width: int):
    """The blocks that a map's output holds side by side (each ``width`` wide), on a diagonal."""
    return ca.diagcat(*ca.horzsplit(mapped, width))


def _mapped_derivatives(node: ca.Function, coupled: list, between: list, x, par, f, least_squares: bool):
    """IPOPT's gradient, Jacobian and Hessian of :func:`_make`'s program (angles ``x`` (2N, nodes), parameters
    ``par``, objective ``f``; its rows: each node's, then ``between``, each of ``coupled`` for every pair
    of nodes in turn) from one node's derivatives, derived once in SX and mapped over the nodes, placed in their blocks
    (``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag``); None when a row between nodes is not linear
    (its Hessian would span two nodes: the caller expands the whole program instead).

    :func:`_with_rows` and :func:`_with_tensions` build on these functions.  Deriving the expanded
    program took 1.9 s for the 5 x 6 arm's 101 nodes (its serialised solver: 178 MB, as slow
    to load), one node's derivatives take milliseconds; IPOPT evaluates the same operations either way
    (compiled for a long program, :data:`COMPILED_WORK`).
    """
    dof, nodes = x.shape
    q = ca.SX.sym("q", dof)
    p_t, a_t, basis = ca.SX.sym("p_t", 3), ca.SX.sym("a_t", 3), ca.SX.sym("B", 6)
    rows, residual = node(q, p_t, a_t, basis)
    lam, sigma = ca.SX.sym("lam", rows.numel()), ca.SX.sym("sigma")
    lagrangian = ca.dot(lam, rows) + (sigma * residual if least_squares else 0)
    jac_one = [rows, ca.jacobian(rows, q), ca.gradient(residual, q)]  # the rows too: nlp_jac_g returns them
    jac_one = ca.Function("node_jac", [q, p_t, a_t, basis], jac_one)
    hess_one = ca.Function("node_hess", [q, p_t, a_t, basis, lam, sigma], [ca.triu(ca.hessian(lagrangian, q)[0])])
    if nodes * (jac_one.n_instructions() + hess_one.n_instructions()) >= COMPILED_WORK:
        jac_one, hess_one = compiled(jac_one), compiled(hess_one)
    pairs = []  # each row between nodes: its Jacobians in the node and in the one before it (constant)
    for c in coupled if nodes > 1 else []:
        q_prev = ca.SX.sym("q_prev", dof)
        r = c.symbolic(q, q_prev)
        mu = ca.SX.sym("mu", r.numel())
        if ca.hessian(ca.dot(mu, r), ca.vertcat(q_prev, q))[0].nnz():
            return None
        pairs.append((r.numel(), ca.Function("pair_jac", [q, q_prev], [ca.jacobian(r, q), ca.jacobian(r, q_prev)])))

    xv, pv = ca.vec(x), ca.vec(par)
    targets = (par[0:3, :], par[3:6, :], par[6:12, :])
    g_rows, jac_rows, res_grad = jac_one.map(nodes, "serial")(x, *targets)
    # --- the objective's gradient: the task's least squares, or the joint motion from the start
    if least_squares:
        grad = ca.vec(res_grad)
    else:
        diffs = ca.horzcat(x[:, 0] - par[12:, 0], x[:, 1:] - x[:, :-1])
        grad = ca.vec(2 * (diffs - ca.horzcat(diffs[:, 1:], ca.MX(dof, 1))))
    gradient = ca.Function("nlp_grad_f", [xv, pv], [f, grad])
    # --- the rows' Jacobian: each node's, then each row between nodes for every pair in turn
    jac = [_blocks(jac_rows, dof)]
    for height, pair in pairs:
        j_now, j_prev = pair.map(nodes - 1, "serial")(x[:, 1:], x[:, :-1])
        zeros = ca.MX(height * (nodes - 1), dof)
        jac.append(ca.horzcat(zeros, _blocks(j_now, dof)) + ca.horzcat(_blocks(j_prev, dof), zeros))
    g = ca.vertcat(ca.vec(g_rows), *between)
    jacobian = ca.Function("nlp_jac_g", [xv, pv], [g, ca.vertcat(*jac)])
    # --- the Lagrangian's Hessian (upper triangle): each node's rows (and residual), the joint motion's
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    per_node = ca.reshape(lam_g[: rows.numel() * nodes], rows.numel(), nodes)
    hess = _blocks(hess_one.map(nodes, "serial")(x, *targets, per_node, ca.repmat(lam_f, 1, nodes)), dof)
    if not least_squares:  # 2 (T kron I): T tridiagonal, 2 on its diagonal (1 at the last node), -1 beside it
        n = dof * nodes
        diag = np.full(n, 2.0)
        diag[n - dof :] = 1.0
        i = np.concatenate([np.arange(n), np.arange(n - dof)])  # each entry's row, then its column
        j = np.concatenate([np.arange(n), np.arange(dof, n)])
        v = np.concatenate([2.0 * diag, np.full(n - dof, -2.0)])
        hess = hess + lam_f * ca.DM(ca.Sparsity.triplet(n, n, i.tolist(), j.tolist()), v[np.lexsort((i, j))])
    hessian = ca.Function("nlp_hess_l", [xv, pv, lam_f, lam_g], [hess])
    return {"grad_f": gradient, "jac_g": jacobian, "hess_lag": hessian}


def _with_tensions(free: tuple, limit: TensionLimit, nodes: int, opts: NLPOptions):
    """The program ``free`` (``(solver, bounds, form)`` of :func:`_build`, without the tension limit) with
    each node's tensions as unknowns after all the angles, held in equilibrium (2N rows a node, after the
    program's own) within their bounds, and ``TENSION_REGULARISATION |t / cap|^2`` added to the objective
    (a unique distribution per node).

    Nothing of the whole program is expanded or derived symbolically: IPOPT's derivatives are the free
    program's own functions with one node's equilibrium derivatives (its Jacobian, and the upper triangle
    of its multipliers' Hessian, derived once in SX) mapped over the nodes and placed in their blocks.
    Expanding the whole program instead took 45 s and several GB for the 5 x 6 arm's 101 nodes (its
    serialised solver: 3 GB), the derivatives of one node 0.25 s.
    """
    program, free_bounds, free_form = free
    f_fun, g_fun = program.get_function("nlp_f"), program.get_function("nlp_g")
    grad_f, jac_g, hess_l = (program.get_function(n) for n in ("nlp_grad_f", "nlp_jac_g", "nlp_hess_l"))
    nq, npar, ng = f_fun.size1_in(0), f_fun.size1_in(1), g_fun.size1_out(0)
    dof, m = nq // nodes, limit.count
    nt = m * nodes
    # --- one node's equilibrium and its derivatives, mapped over the nodes
    q, t, lam = ca.SX.sym("q", dof), ca.SX.sym("t", m), ca.SX.sym("lam", dof)
    e = limit.equilibrium(q, t)
    h = ca.triu(ca.hessian(ca.dot(lam, e), ca.vertcat(q, t))[0])
    held = ca.Function("equilibrium", [q, t], [e]).map(nodes, "serial")
    jacs = ca.Function("equilibrium_jac", [q, t], [e, ca.jacobian(e, q), ca.jacobian(e, t)]).map(nodes, "serial")
    hessians = ca.Function("equilibrium_hess", [q, t, lam], [h[:dof, :dof], h[:dof, dof:], h[dof:, dof:]])
    hessians = hessians.map(nodes, "serial")

    # --- the program: x = (the angles, node by node; the tensions, node by node)
    x, p = ca.MX.sym("x", nq + nt), ca.MX.sym("p", npar)
    xq, xt = x[:nq], x[nq:]
    angles, tensions = ca.reshape(xq, dof, nodes), ca.reshape(xt, m, nodes)
    weight = TENSION_REGULARISATION / float(limit.cap) ** 2
    f = f_fun(xq, p) + weight * ca.sumsqr(xt)
    g = ca.vertcat(g_fun(xq, p), ca.vec(held(angles, tensions)))
    f0, df0 = grad_f(xq, p)
    gradient = ca.Function("tension_grad_f", [x, p], [f0 + weight * ca.sumsqr(xt), ca.vertcat(df0, 2 * weight * xt)])
    g0, jac0 = jac_g(xq, p)
    e_all, jq, jt = jacs(angles, tensions)
    jac = ca.vertcat(ca.horzcat(jac0, ca.MX(ng, nt)), ca.horzcat(_blocks(jq, dof), _blocks(jt, m)))
    jacobian = ca.Function("tension_jac_g", [x, p], [ca.vertcat(g0, ca.vec(e_all)), jac])
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng + dof * nodes)
    hqq, hqt, htt = hessians(angles, tensions, ca.reshape(lam_g[ng:], dof, nodes))
    top = ca.horzcat(hess_l(xq, p, lam_f, lam_g[:ng]) + _blocks(hqq, dof), _blocks(hqt, m))
    bottom = ca.horzcat(ca.MX(nt, nq), _blocks(htt, m) + 2 * weight * lam_f * ca.MX.eye(nt))
    hessian = ca.Function("tension_hess_lag", [x, p, lam_f, lam_g], [ca.vertcat(top, bottom)])
    derivatives = {"grad_f": gradient, "jac_g": jacobian, "hess_lag": hessian}
    nlp = {"x": x, "p": p, "f": f, "g": g}
    solver = ca.nlpsol("trajectory", "ipopt", nlp, dict(_ipopt_options(opts), expand=False, **derivatives))
    t_lo, t_hi = limit.tension_bounds()
    bounds = {
        "lbg": np.concatenate([free_bounds["lbg"], np.zeros(dof * nodes)]),
        "ubg": np.concatenate([free_bounds["ubg"], np.zeros(dof * nodes)]),
        "lbx": np.concatenate([free_bounds["lbx"], np.tile(t_lo, nodes)]),
        "ubx": np.concatenate([free_bounds["ubx"], np.tile(t_hi, nodes)]),
    }
    return solver, bounds, dict(free_form, lock=threading.Lock(), tensions=limit)


def _with_rows(problem: Problem, opts: NLPOptions, body: BodyClearance, near: list, spent: list | None = None):
    """The scene-free program of the arm and node count (:func:`_build`, built once) with ``clearance >=
    margin + CLEAR_SLACK`` for the pairs ``near`` each node after its rows: their values and exact
    derivatives computed numerically (:mod:`eqplan.constraints.clearance_rows`), the program's own
    through its functions; nothing is derived symbolically per solve."""
    free, free_bounds, free_form = _build(problem, opts, spent)
    rows = PairRows(body, near)
    solver, callbacks = joined(free, rows, _ipopt_options(opts))
    bounds = dict(free_bounds)
    bounds["lbg"] = np.concatenate([free_bounds["lbg"], np.full(rows.count, problem.scene.margin + CLEAR_SLACK)])
    bounds["ubg"] = np.concatenate([free_bounds["ubg"], np.full(rows.count, np.inf)])
    form = dict(free_form, lock=threading.Lock(), clearance_rows=rows.count, callbacks=callbacks)
    return solver, bounds, form


def _polish(problem: Problem, opts: NLPOptions, x: np.ndarray, bounds) -> np.ndarray:
    """Gauss-Newton steps per node from IPOPT's least-squares answer down to the tolerance.

    IPOPT stops on the gradient of ``sum |r|^2``, which is ``~|J| |r|``: it
    cannot tell 1e-8 m from 1e-12 m.  The answer is unique for 2N < 5, so
    polishing it does not change the plan, only its last digits.
    """
    solver = NodeSolver(problem, QPOptions(limits=opts.limits))
    lb = bounds["lbx"][: problem.arm.dof]
    ub = bounds["ubx"][: problem.arm.dof]
    tg = problem.targets
    out = x.copy()
    for k in range(len(x)):
        out[k] = solver.converge(
            x[k],
            tg.positions[k],
            tg.directions[k],
            (lb, ub),
            pos_tol=opts.pos_tol * 0.5,
            dir_tol=math.radians(opts.dir_tol_deg) * 0.5,
            posture=False,
            max_iter=10,
        )[0]
    return out


def plan_nlp(problem: Problem, opts: NLPOptions | None = None) -> Plan:
    """Plan all nodes of ``problem`` at once with IPOPT.

    Nodes are independent of each other's reachability: a node that breaks a
    reachability bound (:mod:`eqplan.kinematics.reach`), or that the ``qp``
    seed could not reach, is left out of the NLP (it would make the whole
    program infeasible), reported as unreachable, and given the seed's best
    configuration; the NLP plans the other nodes.  Under a tension cap, the
    nodes are planned within :data:`~eqplan.constraints.tension.MARGINS` below
    it in turn, until the lines between them can be held too.
    """
    opts = opts or NLPOptions()
    if _tension_limit(problem, opts) is None:
        return _plan_nlp(problem, opts, None)
    return plan_within_margins(problem, lambda limit: _plan_nlp(problem, opts, limit), "nlp")


def _plan_nlp(problem: Problem, opts: NLPOptions, limit: TensionLimit | None) -> Plan:
    """:func:`plan_nlp` with one tension limit (or none)."""
    tg = problem.targets
    nodes = tg.nodes
    refused = _refused(problem, opts)
    seeds = [opts.init] + ([g for g in GUESSES if g != opts.init] if opts.retry else [])
    guesses: dict[str, np.ndarray] = {}
    out_of_reach = set(refused)
    seed = None
    retries: list[dict] = []  # the other qp seeds tried when the first missed nodes
    if seeds[0] != "start":  # the first seed also tells which nodes no local search reached
        seed = _qp_seed(problem, opts, seeds[0])
        guesses[seeds[0]] = seed.active.reshape(nodes, -1)
        # the seed refuses what the reach bounds refuse, and the targets no clear body reaches
        # (:mod:`eqplan.enclosure`): refused here too, with the seed's reason, and not searched again
        refused.update({int(k): why for k, why in seed.info.get("refused_nodes", {}).items()})
        out_of_reach = set(refused)
        missed = set(seed.unreachable_nodes) - set(refused)
        # a seed that misses nodes the reach bounds allow: the other qp seeds in turn (another search,
        # with the posture pull), IPOPT then from the one that reaches the most
        others = [g for g in seeds[1:] if g != "start"]
        if _one_qp_seed(problem):  # the other qp seed is this one: not planned again
            guesses.update({g: guesses[seeds[0]] for g in others})
            others = []
        for other in others if missed else []:
            again = _qp_seed(problem, opts, other)
            guesses[other] = again.active.reshape(nodes, -1)
            still = set(again.unreachable_nodes) - set(refused)
            retries.append({"seed": other, "missed_before": sorted(missed), "missed": sorted(still)})
            log.info(
                "nlp: the %s seed missed nodes %s, the %s seed misses %s",
                seeds[0],
                sorted(missed),
                other,
                sorted(still),
            )
            if len(still) < len(missed):
                seeds = [other] + [g for g in seeds if g != other]
                seed, missed = again, still
            if not missed:
                break
        out_of_reach |= set(seed.unreachable_nodes)
    keep = [k for k in range(nodes) if k not in out_of_reach]
    base = guesses[seeds[0]] if guesses else np.tile(problem.start.reshape(1, -1), (nodes, 1))
    info: dict = {"refused_nodes": {str(k): v for k, v in sorted(refused.items())}}
    if retries:
        info["seed_retries"] = retries
    if out_of_reach:
        # nodes out of reach (refused by the reach bounds, or reached by no qp seed's search) make the plan
        # unreachable whatever IPOPT does with the others: the seed's nodes, at once (IPOPT over the rest
        # of an unreachable arc took up to 150 s to end in its iteration limit, and changed nothing)
        plan = Plan(base.reshape(nodes, -1, 2).copy(), Status.UNREACHABLE, "", info={"options": asdict(opts)})
    else:
        # the qp seed, which keeps the tension limit too, found no held configuration at some node:
        # IPOPT's finding the program infeasible from it then ends the search (a quick refusal)
        unheld_seed = seed is not None and bool(seed.info.get("unholdable_nodes"))
        plan = _plan_nodes(problem, opts, seeds, guesses, limit, unheld_seed)
    info.update(plan.info)
    plan.info = info
    if out_of_reach:
        missed = sorted(out_of_reach | set(plan.unreachable_nodes))
        first = missed[0]
        tried = " and ".join([opts.init] + [r["seed"] for r in retries])
        why = refused.get(first, f"the {tried} seed{'s' if retries else ''} found no configuration within the limits")
        body = _scene_body(problem, opts)
        if first not in refused and body is not None and seed is not None:
            ended = seed.misses.get(first, seed.active[first])  # where the seed's search ended
            near = body.minimum(np.asarray(ended).reshape(-1))
            why += f"; closest pair there: link {near.link} and {near.other}, {near.clearance:.4g} m"
        plan.unreachable_nodes = missed
        prefix = f"{len(missed)} node(s) unreachable: {missed[:10]}; node {first}: {why}"
        rest = f" (the other {len(keep)} node(s): the {seeds[0]!r} guess)" if keep else ""
        plan.message = f"{prefix}; IPOPT not run{rest}"
    unheld = [] if seed is None else seed.info.get("unholdable_nodes", [])
    if unheld and plan.status in (Status.UNREACHABLE, Status.FAILED) and not out_of_reach:
        # every node reachable, but neither the qp seed nor IPOPT held all of them: the seed's answer
        # (each node on target), reported as such
        first = unheld[0]
        need = TensionLimit.of(problem).model.distribute(seed.active[first].reshape(1, -1), upper=np.inf)
        plan.message = (
            f"no configuration found that the cables hold within max_tension {problem.cables.max_tension:g} N "
            f"at {len(unheld)} node(s) (neither by the qp seed nor by IPOPT): {unheld[:10]}; node {first} needs "
            f"{need.tensions.max():.4g} N; {plan.message}"
        )
        plan.status, plan.active, plan.unreachable_nodes = Status.TENSION_INFEASIBLE, seed.active.copy(), []
        plan.info["unholdable_nodes"] = unheld
    body = _scene_body(problem, opts)
    if not out_of_reach and plan.status in (Status.UNREACHABLE, Status.FAILED) and seed is not None:
        # IPOPT found no answer (it can call the program infeasible from the qp seed, a feasible point of
        # it: its first iterate is pushed off the seed into the bounds' interior), but the seed reached every
        # node within every constraint: the seed's plan, where its motion is certified too
        if seed.status is Status.OK and _seed_plan(problem, opts, body, plan, seed):
            return plan
    if body is not None and plan.status in (Status.OK, Status.UNREACHABLE):
        answered = plan.status is Status.OK
        # an ok plan that crosses falls back to the seed's (below) before any connection; an unreachable
        # plan's motion gets them (as qp's, where nothing but the box and the clearance binds it)
        connect = not answered and _connects(problem, opts)
        _check_path(problem, opts, body, plan, None if seed is None else seed.approach, connect)
        # IPOPT's nodes, each on target and clear, whose motion breaks the margin or whose first node has
        # no approach (IPOPT's least motion can end pressed against an obstacle, where no approach is
        # found): the qp seed's plan where it is whole
        if answered and plan.status is not Status.OK and seed is not None and seed.status is Status.OK:
            _seed_path(problem, opts, body, plan, seed)
    return plan


def _seed_plan(problem: Problem, opts: NLPOptions, body, plan: Plan, seed: Plan) -> bool:
    """``plan``, which IPOPT did not answer, replaced by the qp seed's (``ok``: every node on target within
    every constraint), with a scene only where the seed's motion is certified (:func:`_seed_path`);
    whether it was."""
    why = plan.message.split(";")[0]
    if body is not None:
        _seed_path(problem, opts, body, plan, seed)
        return plan.status is Status.OK
    plan.active, plan.status, plan.unreachable_nodes = seed.active.copy(), Status.OK, []
    plan.message = f"IPOPT's answer: {why}; the qp seed's nodes, each on target within the limits"
    plan.info["seed_plan"] = why
    return True


def _connects(problem: Problem, opts: NLPOptions) -> bool:
    """Whether a crossing may get a certified connection (:mod:`.connection`): as qp's, only where nothing
    but the box and the clearance binds the motion between nodes (no tension limit, no ``max_rate``)."""
    return TensionLimit.of(problem) is None and opts.max_rate is None


def _seed_path(problem: Problem, opts: NLPOptions, body, plan: Plan, seed: Plan) -> None:
    """``plan``, whose motion between two nodes breaks the margin (IPOPT's clearance rows hold at the nodes
    only) or whose first node has no approach, replaced by the qp seed's nodes where their motion is
    certified and their first node approached (:func:`_check_path`)."""
    other = Plan(seed.active.copy(), Status.OK, "", info={})
    _check_path(problem, opts, body, other, seed.approach, _connects(problem, opts))
    if other.status is not Status.OK:
        return
    why = plan.message.split(";")[0]
    plan.active, plan.approach, plan.status = other.active, other.approach, Status.OK
    plan.connections = other.connections
    plan.unreachable_nodes = list(other.unreachable_nodes)
    plan.message = f"IPOPT's answer: {why}; the qp seed's nodes, whose motion (approach included) keeps the margin"
    plan.info.update(other.info)
    plan.info["seed_path"] = why


def _check_path(problem: Problem, opts: NLPOptions, body, plan: Plan, seed_approach=None, connect=False) -> None:
    """The nodes smoothed (timing, clearance between nodes), the approach to the first node and the
    certificate of the executed curve between nodes, into ``plan``; ``connect``: with certified
    connections where the curve between two nodes crosses (:mod:`.connection`).

    The first node's approach: the straight line or a retraction from it; else the qp seed's approach
    (``seed_approach``, to the seed's first node) continued by the straight line to the NLP's first
    node, where that line is certified; else the sampling planner (:func:`.approach.plan_approach`)."""
    qp_opts = QPOptions(limits=opts.limits, pos_tol=opts.pos_tol, dir_tol_deg=opts.dir_tol_deg, tensions=False)
    solver = NodeSolver(problem, qp_opts)
    given = None
    if plan.status is Status.OK and TensionLimit.of(problem) is None and opts.max_rate is None:
        # IPOPT's least joint motion ignores the timing: where the task's node times cannot be kept, the
        # path smoothed as qp's is (its timing's own objective), the first node too unless that loses
        # the quick approach it had; then nodes whose executed curve cuts into an obstacle moved off it
        # in the null space (as qp's)
        flat = plan.active.reshape(len(plan.active), -1)

        def quick(q0):
            return _quick_approach(problem, body, solver, q0, seed_approach)

        from .smoothing import smooth_with_first  # qpsolvers and scipy.sparse: only here

        smooth, plan.info["smoothing"], given = smooth_with_first(
            problem, solver, flat, qp_opts, quick, lambda: quick(flat[0]) is not None
        )
        flat, repair = repair_crossings(problem, solver, smooth)  # never the first node: ``given`` holds
        plan.active = flat.reshape(plan.active.shape)
        if repair:
            plan.info["repair"] = repair
    if given is None and 0 not in plan.unreachable_nodes:
        given = _quick_approach(problem, body, solver, plan.active[0].reshape(-1), seed_approach)
    checked = check_path(problem, body, plan.active, plan.unreachable_nodes, solver.limits, solver, given, connect)
    plan.approach = checked.approach
    plan.connections = checked.connections
    plan.info.update(checked.info)
    plan.active, plan.unreachable_nodes, plan.misses, held = checked.hold(
        plan.active, plan.unreachable_nodes, plan.misses
    )  # the nodes the motion holds
    if checked.no_approach:
        plan.status = Status.UNREACHABLE
        plan.message = f"node 0: {checked.no_approach}, so every node is held at the start; " + plan.message
    elif held:  # in a plan that missed nodes already (check_path holds only there)
        plan.message += "; " + checked.held_words(held)
    elif checked.crossing and plan.status is Status.OK:
        plan.status = Status.COLLISION
        plan.message = f"the line from node {checked.crossing[0]} to the next breaks the margin; " + plan.message


def _quick_approach(problem: Problem, body, solver, first: np.ndarray, seed_approach) -> Approach | None:
    """The first node's approach without sampling: the straight line or a retraction from it; else the
    qp seed's approach (``seed_approach``, to the seed's first node) continued by the straight line to
    ``first``, where that line is certified; else None."""
    target = (problem.targets.positions[0], problem.targets.directions[0])
    found = plan_approach(problem, body, first, solver.limits, solver, target, sampling=False)
    if found.ok:
        return found
    if seed_approach is not None:
        way = np.vstack([np.asarray(seed_approach, dtype=float).reshape(len(seed_approach), -1), first[None]])
        if not failing_lines(body, way[-2:]):
            return Approach(shortcut(body, way).reshape(-1, problem.arm.segments, 2), "qp seed's approach")
    return None


def _plan_nodes(
    problem: Problem, opts: NLPOptions, seeds: list[str], guesses: dict, limit=None, unheld_seed: bool = False
) -> Plan:
    """IPOPT on every node of ``problem``, from each guess of ``seeds`` in turn until one succeeds;
    ``limit``: the tension limit whose bounds the tensions keep (the program's own, built once, has
    the structure); ``unheld_seed``: the qp seed could not hold some node, so an infeasible program
    ends the search."""
    arm, tg = problem.arm, problem.targets
    nodes, dof = tg.nodes, arm.dof
    body = _scene_body(problem, opts)
    # the NLP of this arm and node count, built once; with a scene, each round's rows join it (below)
    # the seconds spent building this arm's and node count's program (kept for the process): set-up
    spent: list[float] = []
    solver, bounds, form = _build(problem, opts, spent) if body is None else (None, None, None)
    least_squares = dof < TASK_ROWS
    lbx, ubx = (np.tile(v, (nodes, 1)) for v in intersect_bounds(_by_kind(node_constraints(problem, opts))[0], dof))

    # --- parameters: the targets and the start
    par = np.zeros((12 + dof, nodes))
    par[0:3] = tg.positions.T
    par[3:6] = tg.directions.T
    for k in range(nodes):
        par[6:12, k] = tangent_basis(tg.directions[k]).reshape(-1, order="F")
    par[12:, 0] = problem.start.reshape(-1)

    # --- initial guess, then solve; on failure, the other guesses in turn
    info: dict = {
        "options": asdict(opts),
        "formulation": "least squares (2N < 5)" if least_squares else "task as constraints",
        "attempts": [],
        "program_build_s": spent,
    }
    model = tip_model(arm)
    total_iters, last, fallback = 0, None, None
    tried: dict[str, tuple[np.ndarray, dict]] = {}  # each guess solved: its start and its attempt
    for guess in seeds:
        x0 = guesses.get(guess)
        if x0 is None:
            x0 = _initial_guess(problem, opts, guess)
        x0 = np.clip(x0, lbx, ubx)
        same = next((g for g, (x, _) in tried.items() if np.array_equal(x, x0)), None)
        if same is not None:  # the program is the same, and so is IPOPT's answer from the same start
            info["attempts"].append({**tried[same][1], "init": guess, "same_start_as": same, "iterations": 0})
            continue
        near = None if body is None else [body.near(x0[k], problem.scene.margin + INFLUENCE) for k in range(nodes)]
        wide = body is not None and nodes <= FEW_NODES  # a last round with the wider pairs is allowed
        rounds = CLEAR_ROUNDS + (1 if wide else 0) if body is not None else 1
        for round_ in range(rounds):
            if body is not None:  # the pairs near contact at the guess and at the answers so far
                # the scene-free program of this arm and node count (built once), with the rows of those pairs
                solver, bounds, form = (
                    _make(problem, opts, (body, near), spent) if any(near) else _build(problem, opts, spent)
                )
            start = x0.reshape(-1)
            if limit is not None:  # the tensions' bounds, and their guess: the distributions of the guess
                t_lo, t_hi = limit.tension_bounds()
                bounds = dict(bounds)
                bounds["lbx"] = np.concatenate([bounds["lbx"][: nodes * dof], np.tile(t_lo, nodes)])
                bounds["ubx"] = np.concatenate([bounds["ubx"][: nodes * dof], np.tile(t_hi, nodes)])
                start = np.concatenate([start, limit.distributions(x0).reshape(-1)])
            with form["lock"], interruptible():
                log.debug("IPOPT: %d nodes from the %r guess", nodes, guess)
                try:
                    sol = solver(x0=start, p=par.reshape(-1, order="F"), **bounds)
                    stats = dict(solver.stats())
                except RuntimeError as exc:
                    sol, stats = None, {"return_status": f"error: {exc}"}
            if sol is None:
                break
            # IPOPT returns bounds to the last bit (bound_relax_factor = 0); clip guards round-off.
            x = np.clip(np.asarray(sol["x"])[: nodes * dof].reshape(nodes, dof), lbx, ubx)
            below = [] if body is None else [k for k in range(nodes) if not body.free(x[k])]
            if not below or round_ == rounds - 1:
                break
            log.debug("IPOPT's answer leaves %d node(s) below the margin: more pairs", len(below))
            if wide and round_ == rounds - 2:  # the last round: every pair near the guess, widely
                for k in range(nodes):
                    near[k] = merge_pairs(near[k], body.near(x0[k], problem.scene.margin + WIDE_INFLUENCE))
            for k in below:
                near[k] = merge_pairs(near[k], body.near(x[k], problem.scene.margin + INFLUENCE))
        if sol is None:
            info["attempts"].append({"init": guess, "ipopt_status": stats["return_status"], "iterations": 0})
            tried[guess] = (x0, info["attempts"][-1])
            continue
        if least_squares:
            x = _polish(problem, opts, x, bounds)
        bad = np.array(_off_target(model, x, tg, opts, range(nodes)), dtype=int)
        status_text, iters = stats.get("return_status", "unknown"), int(stats.get("iter_count", 0))
        total_iters += iters
        attempt = {"init": guess, "ipopt_status": status_text, "iterations": iters}
        if body is not None:
            attempt.update(clearance_constraints=form["clearance_rows"], rounds=round_ + 1)
            bad = np.union1d(bad, below).astype(int)
        if limit is not None:  # every node checked exactly: IPOPT meets its rows to its tolerance
            unheld = [k for k in range(nodes) if not limit.holdable(x[k])]
            attempt["unholdable_nodes"] = unheld
            bad = np.union1d(bad, unheld).astype(int)
        info["attempts"].append(attempt)
        tried[guess] = (x0, attempt)
        last = (guess, x, bool(stats.get("success")), bad, status_text, iters, float(sol["f"]), [])
        if last[2] and len(bad) == 0:
            break
        if fallback is None and last[2] and below and guess != "start" and limit is None and opts.max_rate is None:
            # IPOPT's answer is on target but leaves nodes below the margin (a step carried a link past an
            # obstacle whose pair had no row): where its qp seed keeps the margin at each of them, that
            # answer with the seed's nodes there, should no other guess give a clean one (the nodes are
            # independent without a rate or tension coupling; the path stage after it smooths and
            # certifies them as they are, and the verification measures them)
            kept = not _off_target(model, x0, tg, opts, below) and all(body.free(x0[k]) for k in below)
            if set(bad.tolist()) <= set(below) and kept:
                mixed = x.copy()
                mixed[below] = x0[below]
                fallback = (guess, mixed, True, np.zeros(0, dtype=int), status_text, iters, float(sol["f"]), below)
        if unheld_seed and status_text == "Infeasible_Problem_Detected":
            break
    if last is None:
        why = "; ".join(f"{a['init']}: {a['ipopt_status']}" for a in info["attempts"])  # CasADi's own words
        return Plan(
            np.tile(problem.start, (nodes, 1, 1)), Status.FAILED, f"IPOPT failed on every guess ({why})", info=info
        )
    if not (last[2] and len(last[3]) == 0) and fallback is not None:
        last = fallback
    guess, x, success, bad, status_text, iters, objective, seed_nodes = last
    info.update({"ipopt_status": status_text, "ipopt_iterations": total_iters, "objective": objective})
    if seed_nodes:
        info["seed_nodes"] = seed_nodes
    if success and len(bad) == 0:
        status, msg = Status.OK, f"IPOPT: {status_text} in {iters} iterations from the {guess!r} guess"
        if seed_nodes:
            msg += f"; {len(seed_nodes)} node(s) at the seed's, IPOPT's below the margin (info: seed_nodes)"
    elif success:
        status, msg = Status.UNREACHABLE, f"IPOPT: {status_text}, but {len(bad)} node(s) off target"
    elif status_text in ("Infeasible_Problem_Detected", "Restoration_Failed", "Local_Infeasibility"):
        tried = "every guess" if len(info["attempts"]) == len(seeds) else f"the {guess!r} guess"
        status, msg = Status.UNREACHABLE, f"IPOPT: {status_text} from {tried}; {len(bad)} node(s) off target"
    else:
        status, msg = Status.FAILED, f"IPOPT: {status_text} after {iters} iterations"
    return Plan(
        active=x.reshape(nodes, -1, 2),
        status=status,
        message=msg,
        iterations=total_iters,
        unreachable_nodes=bad.tolist() if status is not Status.OK else [],
        info=info,
    )


def _off_target(model, x: np.ndarray, targets, opts: NLPOptions, nodes) -> list[int]:
    """The nodes among ``nodes`` whose configuration in ``x`` (nodes, 2N) misses its target by more than
    the tolerances (``model``: the arm's tip model)."""
    dir_tol = math.radians(opts.dir_tol_deg)
    out = []
    for k in nodes:
        e = model(x[k], targets.positions[k], targets.directions[k])
        if e.pos_err > opts.pos_tol or e.dir_err > dir_tol:
            out.append(int(k))
    return out


def _tension_limit(problem: Problem, opts: NLPOptions) -> TensionLimit | None:
    """The problem's tension limit when the NLP keeps it (:mod:`eqplan.constraints.tension`), else None."""
    return tension_limit.of(problem, opts)


def _scene_body(problem: Problem, opts: NLPOptions) -> BodyClearance | None:
    """The body of the problem's clearance constraint when the NLP keeps it (:mod:`eqplan.constraints.clearance`),
    else None."""
    limit = clearance_limit.of(problem, opts)
    return None if limit is None else limit.body


def _one_qp_seed(problem: Problem) -> bool:
    """Whether the ``qp`` and ``qp-posture`` seeds are one plan: qp's posture pull acts on the nodes after
    the first only (:func:`eqplan.planners.qp.plan_qp`), so with one node it never acts.  (Without a scene
    the ``qp`` seed is planned in the compiled loop, which the pull turns off: there the two are equal to
    round-off, not to the bit.)"""
    return problem.targets.nodes == 1


def _qp_seed(problem: Problem, opts: NLPOptions, guess: str) -> Plan:
    """The ``qp`` plan behind the guesses ``qp`` and ``qp-posture``."""
    posture = 0.5 if guess == "qp-posture" else 0.0
    return plan_qp(
        problem,
        QPOptions(
            limits=opts.limits,
            pos_tol=opts.pos_tol,
            dir_tol_deg=opts.dir_tol_deg,
            posture_weight=posture,
            scene=opts.scene,
            max_rate=opts.max_rate,
            tensions=opts.tensions,
        ),
        with_path=False,  # the NLP's own first node gets the approach
    )


def _initial_guess(problem: Problem, opts: NLPOptions, guess: str) -> np.ndarray:
    """(nodes, 2N) starting point of IPOPT for the guess named ``guess`` (see :data:`GUESSES`)."""
    if guess == "start":
        return np.tile(problem.start.reshape(1, -1), (problem.targets.nodes, 1))
    return _qp_seed(problem, opts, guess).active.reshape(problem.targets.nodes, -1)


def _refused(problem: Problem, opts: NLPOptions) -> dict[int, str]:
    """The nodes refused by the reachability bounds: ``{node: reason}``."""
    tg = problem.targets
    return ReachBounds.of(problem.arm).refusals(
        tg.positions, tg.directions, opts.pos_tol, math.radians(opts.dir_tol_deg)
    )


def prepare_nlp(problem: Problem, opts: NLPOptions) -> None:
    """Build the NLP (once per arm, node count and options; none when the reachability bounds refuse a
    node: the plan is then unreachable without it), with a scene the compiled derivatives of its
    clearance rows (:func:`eqplan.constraints.clearance_rows.prepare`), and the qp seed's models."""
    refused = _refused(problem, opts)
    if not refused:
        _build(problem, opts)
    body = _scene_body(problem, opts)
    if body is not None:
        prepare_rows(body)
    tip_model(problem.arm)
    prepare_qp(problem, QPOptions(limits=opts.limits, scene=opts.scene, tensions=opts.tensions))
