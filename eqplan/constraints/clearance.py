"""The body's clearance (ARM.md section 7) as a constraint: ``clearance_i(q) >= margin`` for every pair.

A pair is a link and an obstacle, or two links at least 3 apart (with
``self_collision``).  Its clearance is the distance of :mod:`.distance`
less the radii (``link_radius``, and a sphere's or capsule's radius).  A
broad phase keeps only the pairs that can matter: from each link's
midpoint and half length and each obstacle's bounding sphere, a lower and
an upper bound of the pair's clearance; pairs whose lower bound is above
the threshold asked for (or above the least upper bound, for the exact
minimum) are skipped.

The constraint of the planners is :class:`ClearanceLimit`, a
:attr:`~eqplan.constraints.Constraint.local` row constraint: its rows are the
pairs near contact at the configuration they are linearised at.

* ``qp`` asks its rows at each Gauss-Newton step (:meth:`ClearanceLimit.rows`):
  every pair whose clearance is below ``margin + INFLUENCE`` gives the hard row
  ``-g_i . dq <= damper * (c_i(q) - margin)``, the clearance linearised by the
  envelope theorem (:meth:`BodyClearance.linearise`).  That is the velocity
  damper of the collision-avoidance literature: a step may close at most the
  fraction ``damper`` of the gap to the margin, so the body slows as it nears
  an obstacle and the redundancy moves it aside over several steps and nodes,
  instead of running into the obstacle and stalling there.  First-order rows
  do not bound a large step (a link may cross a thin obstacle between two
  configurations), so the *exact* clearance of the step's end is checked
  (:meth:`ClearanceLimit.admits`) and a step that ends below the margin is
  halved; the closed-form joint centres used here equal the chain's to
  1e-13 m.
* ``nlp`` constrains the pairs it selects near its guess
  (:meth:`BodyClearance.near`), their rows and exact derivatives evaluated
  numerically (:mod:`.clearance_rows`; :meth:`BodyClearance.symbolic` is the
  same rows for CasADi).

Its violation (for :func:`eqplan.solve` and the summary) is each node's
shortfall below the margin [m], measured with the 2Nn-axis chain's joint
centres (:func:`eqplan.verify.body_clearances`); a plan that breaks it is
``collision``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import InputError
from ..kinematics.body import body_model
from ..kinematics.evaluate import SMALL_BATCH
from ..obstacles import kind_of
from ..scene import SELF_GAP, Nearest, checks_anything, self_pairs
from . import Constraint, Kind, builder
from .compiled_clearance import PackedScene, library_of
from .distance import KERNELS, pair_kernel

#: A batch large enough to build the compiled map of the body's joint centres.
MANY = 65
#: Pairs closer than margin + this [m] get a row in each step's QP.
INFLUENCE = 0.1
#: Fraction of the gap to the margin that one step may close.
DAMPER = 0.3
#: How far above its threshold [m] a body's least clearance in a batch still has its rows computed
#: (:meth:`BodyClearance.linearise_many`): far more than the last bits (about 1e-15 m) by which the
#: joint centres of a large batch (a compiled map) may differ from those of one configuration.
PREFILTER_SLACK = 1e-9


@dataclass
class Pairs:
    """Pairs of one kernel: the link, the other link or obstacle, their rows and clearance offsets."""

    kernel: str
    link: np.ndarray
    """(P,) link index k (the link is joint centres k, k + 1)."""
    other: np.ndarray
    """(P,) the other link l, or the obstacle's index."""
    rows: np.ndarray
    """(P, width) kernel inputs."""
    offset: np.ndarray
    """(P,) subtracted from the distance: the radii."""
    self: bool = False
    """Pairs of links (``other`` is a link), else link and obstacle."""
    sample: np.ndarray | None = None
    """(P,) the body (configuration) each pair belongs to."""

    def subset(self, keep) -> Pairs:
        """The pairs ``keep`` (a mask or indices)."""
        sample = None if self.sample is None else self.sample[keep]
        parts = (self.link, self.other, self.rows, self.offset)
        return Pairs(self.kernel, *(v[keep] for v in parts), self.self, sample)


class BodyClearance:
    """The clearance pairs of one problem's scene; all lengths in [m], angles in [rad].

    Thread-safe: it holds no state between calls but a check counter.
    """

    def __init__(self, problem):
        self.arm = problem.arm
        self.scene = problem.scene
        self.margin = self.scene.margin
        self.r = self.scene.link_radius
        self.body = body_model(problem.arm)
        self.links = self.arm.segments * self.arm.joints_per_segment
        self.checks = 0
        groups: dict[str, list] = {name: [] for name in KERNELS}
        self.names = []
        # per obstacle (its kind's, :mod:`eqplan.obstacles`): the kernel, the kernel's parameters after the
        # link's points, the radius to subtract, and a bounding sphere (centre, extent) of its core; an
        # unbounded kind (a halfspace): point and normal
        for j, ob in enumerate(self.scene.obstacles):
            self.names.append(ob.name or ob.kind)
            kind = kind_of(ob)
            par, radius = kind.kernel_params(ob)
            centre, extent = kind.bound(ob)
            groups[kind.kernel].append((j, par, radius, centre, extent))
        self.groups = []
        for kernel, obs in groups.items():
            if obs:
                index, par, radius, centre, extent = (np.array(v, dtype=float) for v in zip(*obs, strict=True))
                self.groups.append((kernel, index.astype(int), par, radius, centre, extent))
        self.self_pairs = self_pairs(self.links) if self.scene.self_collision and self.links > SELF_GAP else None
        library = library_of(self.arm)
        self.compiled = None if library is None else PackedScene(library, self)
        """The same clearance in one C call per configuration (:mod:`.compiled_clearance`), or None (no
        compiler): then through numpy."""

    def with_margin(self, margin: float) -> BodyClearance:
        """This body's clearance with another margin [m] (the same pairs and kernels)."""
        import copy

        out = copy.copy(self)
        out.margin = margin
        return out

    @property
    def kernels(self) -> list[str]:
        """The names of the kernels this scene's pairs use (:data:`.distance.KERNELS`)."""
        names = [kernel for kernel, *_ in self.groups]
        if self.self_pairs is not None and "segment_segment" not in names:
            names.append("segment_segment")
        return names

    def prepare(self) -> None:
        """Build (and compile) the body model and the kernels this scene needs, once per process."""
        for kernel in self.kernels:
            pair_kernel(kernel)
        self.body.centres(np.zeros((MANY, self.arm.dof)))  # compiles the map of the dense checks
        library_of(self.arm)

    def centres(self, q) -> np.ndarray:
        """(S, K, 3) joint centres [m] of the flat configurations ``q`` (S, 2N): the body model's
        :meth:`~eqplan.kinematics.body.BodyModel.centres`, except that a small batch (at most
        :data:`~eqplan.kinematics.evaluate.SMALL_BATCH`, which the body model evaluates row by row in
        CasADi's virtual machine, about 23 us a row) is one call of the compiled body model that the
        clearance already loads (:meth:`.compiled_clearance.ClearanceLibrary.bodies`, about 11 us a row
        with the Jacobian it also computes), when the clearance is compiled.  Both evaluate the same
        expressions without fused multiply-adds: the same values to the bit (tested)."""
        q = np.asarray(q, dtype=float).reshape(-1, self.arm.dof)
        if self.compiled is None or len(q) > SMALL_BATCH:
            return self.body.centres(q)
        count = self.body.count
        return self.compiled.lib.bodies(q)[:, : 3 * count].reshape(len(q), count, 3)

    # ---------------------------------------------------------------- pairs
    def pairs(self, centres: np.ndarray, within: float | None) -> list[Pairs]:
        """The pairs of bodies with joint centres (..., K, 3) whose clearance may be below ``within``.

        ``within=None``: the pairs that may set each body's least clearance.
        Every pair's :attr:`Pairs.sample` is the index of its body in the
        flattened leading axes (0 for one body).
        """
        c = centres.reshape(-1, *centres.shape[-2:])
        a, b = c[:, :-1], c[:, 1:]  # (S, L, 3)
        mid = 0.5 * (a + b)
        d = b - a
        half = 0.5 * np.sqrt(np.einsum("sli,sli->sl", d, d))
        ha = None  # against a halfspace, the links' ends as moving_ends says (only when there is one)
        bounds = []  # per group: lower and upper bounds (S, L, O) of the clearances
        for kernel, _, _, radius, centre, extent in self.groups:
            if kernel == "segment_halfspace":  # the midpoint's signed distance, less the half length
                ka, _ = moving_ends(kernel, np.arange(a.shape[1]))
                ha = c[:, ka]
                hd = b - ha
                h_half = 0.5 * np.sqrt(np.einsum("sli,sli->sl", hd, hd))
                upper = (0.5 * (ha + b)) @ extent.T - np.einsum("oi,oi->o", centre, extent) - self.r
                lower = upper - h_half[..., None]
            else:
                g = mid[:, :, None, :] - centre
                upper = np.sqrt(np.einsum("sloi,sloi->slo", g, g)) - (radius + self.r)
                lower = upper - half[..., None] - extent
            bounds.append((lower, upper))
        sp = self.self_pairs
        if sp is not None:
            g = mid[:, sp[:, 0]] - mid[:, sp[:, 1]]
            gap = np.sqrt(np.einsum("spi,spi->sp", g, g)) - 2 * self.r  # (S, P)
            s_lower = gap - half[:, sp[:, 0]] - half[:, sp[:, 1]]
        if within is None:
            ups = [u.min(axis=(1, 2)) for _, u in bounds] + ([gap.min(axis=1)] if sp is not None else [])
            if not ups:  # nothing to measure: no obstacles, and too few links to meet themselves
                return []
            limit = np.min(ups, axis=0)
        else:
            limit = np.full(len(c), float(within))
        out = []
        for (kernel, index, par, radius, _, _), (lower, _) in zip(self.groups, bounds, strict=True):
            s_, k, o = np.nonzero(lower <= limit[:, None, None])
            if len(k):
                start = ha if kernel == "segment_halfspace" else a
                rows = np.hstack([start[s_, k], b[s_, k], par[o]])
                out.append(Pairs(kernel, k, index[o], rows, radius[o] + self.r, sample=s_))
        if sp is not None:
            s_, i = np.nonzero(s_lower <= limit[:, None])
            if len(i):
                k, l_ = sp[i, 0], sp[i, 1]
                rows = np.hstack([a[s_, k], b[s_, k], a[s_, l_], b[s_, l_]])
                out.append(Pairs("segment_segment", k, l_, rows, np.full(len(k), 2 * self.r), True, s_))
        return out

    def evaluate(self, centres, within):
        """``[(pairs, clearances, gradients w.r.t. the points)]`` for the pairs of :meth:`pairs`.

        A clearance is the distance between the sets less the link radius
        (ARM.md section 7): where a link's axis enters a sphere or a capsule
        the sets meet, and the clearance is ``-link_radius`` with a zero
        gradient (no planner lets a configuration get there); a halfspace's
        is signed.
        """
        out = []
        for p in self.pairs(centres, within):
            res = pair_kernel(p.kernel)(p.rows)
            core = res[:, 0] - (p.offset - self._own(p))  # distance between the link's axis and the set
            meet = core < 0 if p.kernel == "segment_segment" else np.zeros(len(core), dtype=bool)
            grads = res[:, 1:]
            if meet.any():
                core = np.maximum(core, 0.0)
                grads = np.where(meet[:, None], 0.0, grads)
            out.append((p, core - self._own(p), grads))
        return out

    def _own(self, p: Pairs) -> float:
        """The radius of the link's (or the links') own capsule in ``p.offset``."""
        return 2 * self.r if p.self else self.r

    # ------------------------------------------------------------ checks
    def minimum(self, q) -> Nearest:
        """The exact least clearance of the flat configuration ``q`` and its pair."""
        self.checks += 1
        if self.compiled is not None:
            found = self.compiled.minimum(q)
            if found is None:
                return None
            clearance, is_self, link, other = found
            return Nearest(clearance, link, f"link {other}" if is_self else self.names[other])
        centres, _ = self.body(q)
        best = None
        for p, c, _ in self.evaluate(centres, None):
            i = int(np.argmin(c))
            if best is None or c[i] < best.clearance:
                other = f"link {int(p.other[i])}" if p.self else self.names[int(p.other[i])]
                best = Nearest(float(c[i]), int(p.link[i]), other)
        return best

    def free(self, q) -> bool:
        """Whether ``q`` keeps the margin (only the pairs that could break it are computed)."""
        self.checks += 1
        if self.compiled is not None:
            return bool(self.compiled.least(q, self.margin) >= self.margin)
        centres, _ = self.body(q)
        return bool(self.along(centres[None], self.margin)[0] >= self.margin)

    def along(self, centres: np.ndarray, within: float) -> np.ndarray:
        """(S,) the least clearance of each body of joint centres (S, K, 3), ``inf`` where it is above ``within``."""
        if self.compiled is not None:
            return self.compiled.along(centres, within)
        out = np.full(len(centres), np.inf)
        for p, c, _ in self.evaluate(centres, within):
            np.minimum.at(out, p.sample, c)
        out[out > within] = np.inf  # the broad phase keeps some pairs above it: not an answer
        return out

    @property
    def lipschitz(self) -> float:
        """How much the clearance can fall per metre that any point of the body moves: 1 against
        obstacles, 2 between two links (both may move towards each other)."""
        return 2.0 if self.self_pairs is not None else 1.0

    # ------------------------------------------------------------ for qp
    def linearise(self, q, within: float):
        """``(c, G)``: clearances (P,) below ``within`` and their gradients (P, 2N) at ``q``."""
        if self.compiled is not None:
            return self.compiled.rows(q, within)
        centres, jac = self.body(q)
        values, grads = [], []
        for p, c, g in self.evaluate(centres, within):
            near = c < within
            if not near.any():
                continue
            k, g = p.link[near], g[near]
            ka, kb = moving_ends(p.kernel, k)
            gq = np.einsum("pi,pij->pj", g[:, 0:3], jac[ka]) + np.einsum("pi,pij->pj", g[:, 3:6], jac[kb])
            if p.self:
                l_ = p.other[near]
                gq += np.einsum("pi,pij->pj", g[:, 6:9], jac[l_]) + np.einsum("pi,pij->pj", g[:, 9:12], jac[l_ + 1])
            values.append(c[near])
            grads.append(gq)
        if not values:
            return np.zeros(0), np.zeros((0, self.arm.dof))
        return np.concatenate(values), np.vstack(grads)

    def linearise_many(self, qs, within: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`linearise` of each flat configuration of ``qs`` (S, 2N), bit for bit the single
        configuration's answers.  Compiled: one C call per configuration that has a pair near ``within``
        (found by one :meth:`along` of the batch's joint centres), none for the others; else one broad phase
        and one call of each kernel for all of them (the same joint centres, kernels and order of rows)."""
        qs = np.asarray(qs, dtype=float).reshape(-1, self.arm.dof)
        if self.compiled is not None:
            self.checks += len(qs)
            # the rows (and the Jacobian they need) only of the bodies with a pair near ``within``: one
            # batch of joint centres and least clearances finds them (the slack covers the last bits by
            # which the batch's centres may differ from the rows' own: the same rows)
            near = np.isfinite(self.compiled.along(self.centres(qs), within + PREFILTER_SLACK))
            empty = (np.zeros(0), np.zeros((0, self.arm.dof)))
            return [self.compiled.rows(q, within) if n else empty for q, n in zip(qs, near, strict=True)]
        bodies = [self.body(q) for q in qs]
        centres = np.stack([c for c, _ in bodies])
        jac = np.stack([j for _, j in bodies])  # (S, K, 3, 2N)
        values: list[list] = [[] for _ in qs]
        grads: list[list] = [[] for _ in qs]
        for p, c, g in self.evaluate(centres, within):
            near = c < within
            if not near.any():
                continue
            s_, k, g = p.sample[near], p.link[near], g[near]
            ka, kb = moving_ends(p.kernel, k)
            gq = np.einsum("pi,pij->pj", g[:, 0:3], jac[s_, ka]) + np.einsum("pi,pij->pj", g[:, 3:6], jac[s_, kb])
            if p.self:
                l_ = p.other[near]
                gq += np.einsum("pi,pij->pj", g[:, 6:9], jac[s_, l_]) + np.einsum(
                    "pi,pij->pj", g[:, 9:12], jac[s_, l_ + 1]
                )
            cuts = np.flatnonzero(np.diff(s_)) + 1  # np.nonzero's order: by body, then as for one body
            parts = zip(np.split(c[near], cuts), np.split(gq, cuts), np.split(s_, cuts), strict=True)
            for part_c, part_g, part_s in parts:
                values[part_s[0]].append(part_c)
                grads[part_s[0]].append(part_g)
        self.checks += len(qs)
        empty = (np.zeros(0), np.zeros((0, self.arm.dof)))
        return [(np.concatenate(v), np.vstack(g)) if v else empty for v, g in zip(values, grads, strict=True)]

    # ------------------------------------------------------------ for nlp
    def near(self, q, within: float) -> list[Pairs]:
        """The pairs of ``q`` whose clearance is below ``within`` (for the NLP's constraints)."""
        centres, _ = self.body(q)
        out = []
        for p, c, _ in self.evaluate(centres, within):
            keep = c < within
            if keep.any():
                out.append(p.subset(keep))
        return out

    def symbolic(self, q: ca.MX, pairs: list[Pairs]) -> ca.MX:
        """The clearances of ``pairs`` as an expression of one node's flat angles ``q`` (the same
        kernels as :meth:`linearise`, with the joint centres of the equivalent arm): the rows that
        ``nlp`` evaluates numerically (:class:`~eqplan.constraints.clearance_rows.PairRows`), written
        for CasADi's own derivatives."""
        centres = ca.reshape(self.body.centres_function(q), 3, -1).T  # (K, 3)
        out = []
        for p in pairs:
            dist = pair_kernel(p.kernel).value
            ka, kb = moving_ends(p.kernel, p.link)
            for i in range(len(p.link)):
                pts = [centres[int(ka[i]), :].T, centres[int(kb[i]), :].T]
                if p.self:
                    l_ = int(p.other[i])
                    pts += [centres[l_, :].T, centres[l_ + 1, :].T]
                    rest = []
                else:
                    rest = [ca.DM(p.rows[i, 6:])]
                out.append(dist(ca.vertcat(*pts, *rest)) - p.offset[i])
        return ca.vertcat(*out) if out else ca.MX(0, 1)


def moving_ends(kernel: str, link: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The joint centres that stand for the ends of links ``link`` in pairs of ``kernel``.

    Against a halfspace a link's clearance is the lesser of its two ends' (the signed distance is linear
    along it), and the first link's base end, joint centre 0, never moves: its part is a constant that
    the start's check has already held to the margin.  Left in, a floor at exactly the margin below the
    base made every row of it an equality no step could improve and every dense check of a line
    uncertifiable (the clearance stays at the margin all along).  So the first link is measured by its
    moving end alone there; every other pair by its link's two ends.
    """
    link = np.asarray(link, dtype=int)
    if kernel != "segment_halfspace":
        return link, link + 1
    return np.where(link == 0, 1, link), link + 1


def merge_pairs(first: list[Pairs], second: list[Pairs]) -> list[Pairs]:
    """The pairs of both lists, each once."""
    seen, out = set(), []
    for p in first + second:
        keep = []
        for i in range(len(p.link)):
            key = (p.kernel, p.self, int(p.link[i]), int(p.other[i]))
            if key not in seen:
                seen.add(key)
                keep.append(i)
        if keep:
            out.append(p.subset(keep))
    return out


class ClearanceLimit(Constraint):
    """``clearance(q) >= margin`` for every pair of the problem's scene (see the module's docstring): the
    rows of one step and the exact check of a configuration.  Not thread-safe (it keeps the last
    configuration's pairs): one per planner run."""

    local = True

    def __init__(self, problem, body: BodyClearance | None = None):
        self.body = BodyClearance(problem) if body is None else body
        self._problem = problem
        self._last = (None, None)  # (q, (clearances, gradients)): a step's end is checked, then linearised
        self._batch: dict[bytes, tuple] = {}  # the configurations of :meth:`batch`, by their bytes
        super().__init__(
            "clearance",
            Kind.ROW,
            self._expression,
            np.array([self.body.margin]),
            np.array([np.inf]),
            problem.arm.dof,
            self._measure,
            "m",
            status="collision",
        )

    @property
    def margin(self) -> float:
        """The clearance every configuration keeps [m] (its body's)."""
        return self.body.margin

    def _expression(self, q, q_prev):
        raise InputError("the clearance's rows are the pairs near contact: use ClearanceLimit.rows or its body")

    def _measure(self, active, _start) -> np.ndarray:
        from ..verify import body_clearances  # the chain's joint centres, independent of the planners' model

        found = body_clearances(self._problem.arm, self._problem.scene, active)
        return np.maximum(self.body.margin - np.array([n.clearance for n in found]), 0.0)

    def with_margin(self, margin: float) -> ClearanceLimit:
        """The same scene's constraint with another margin [m] (sharing the compiled kernels)."""
        return ClearanceLimit(self._problem, self.body.with_margin(margin))

    @property
    def checks(self) -> int:
        """Exact clearance evaluations so far."""
        return self.body.checks

    def _near(self, q):
        """The clearances below ``margin + INFLUENCE`` at ``q`` and their gradients (cached for the last ``q``)."""
        last, near = self._last
        if last is None or not np.array_equal(last, q):
            near = self._batch.get(np.asarray(q, dtype=float).tobytes()) if self._batch else None
            if near is None:
                self.body.checks += 1
                near = self.body.linearise(q, self.margin + INFLUENCE)
            self._last = (np.array(q, dtype=float), near)
        return near

    @contextlib.contextmanager
    def batch(self, configs: np.ndarray):
        """Within the block, :meth:`rows`, :meth:`free` and :meth:`admits` of each flat configuration of
        ``configs`` (S, 2N) come from one :meth:`BodyClearance.linearise_many` of them all."""
        configs = np.ascontiguousarray(configs, dtype=float).reshape(-1, self._problem.arm.dof)
        near = self.body.linearise_many(configs, self.margin + INFLUENCE)
        self._batch = {q.tobytes(): n for q, n in zip(configs, near, strict=True)}
        try:
            yield
        finally:
            self._batch = {}

    def free(self, q) -> bool:
        """Whether the flat configuration ``q`` keeps the margin."""
        values, _ = self._near(q)
        return not len(values) or values.min() >= self.margin

    def admits(self, q) -> bool:
        """:meth:`free`."""
        return self.free(q)

    def rows(self, q, q_prev=None, damper: float = DAMPER) -> tuple[np.ndarray, np.ndarray]:
        """``(G, h)`` with ``G dq <= h`` for the pairs near contact at ``q`` (no rows when none is);
        ``damper``: the fraction of the gap to the margin that the step may close (1: the whole
        first-order gap)."""
        values, grads = self._near(q)
        return -grads, damper * (values - self.margin)

    def nearest(self, q) -> Nearest:
        """The :class:`eqplan.scene.Nearest` pair of ``q``."""
        return self.body.minimum(q)


@builder
def of(problem, opts) -> ClearanceLimit | None:
    """The clearance when the options keep it (``scene``) and the problem's scene checks anything."""
    if getattr(opts, "scene", False) and checks_anything(problem.scene, problem.arm):
        return ClearanceLimit(problem)
    return None
