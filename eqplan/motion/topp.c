/* TOPP-RA's two passes in C: the controllable sets backwards, then the greedy forward pass.
 *
 * This is toppra's own algorithm (toppra/algorithm/reachabilitybased/reachability_algorithm.py,
 * time_optimal_algorithm.py) with its Seidel LP solver (toppra/solverwrapper/cy_seidel_solverwrapper.pyx),
 * step for step: the same LPs in the same order, the same warm starts, the same constants and the same
 * numerical safeguards.  Only the per-stage Python around the Cython LP is gone.  The constraint rows
 * come from toppra's own constraint objects (eqplan/motion/topp.py), so the answer is toppra's (tested
 * against it on the same grid).
 *
 * The constraints are toppra's JointVelocityConstraint and JointAccelerationConstraint (its default
 * Interpolation discretisation), their stage rows built here from the path's derivatives at the grid
 * points, as toppra builds them (toppra/_CythonUtils.pyx, constraint/linear_joint_acceleration.py,
 * constraint/linear_constraint.py: canlinear_colloc_to_interpolate, and seidelWrapper.__init__): stage i
 * has nc = 2 + 4 dof rows a u + b x + c <= 0 (rows 0 and 1: x_{i+1} = x + 2 delta u in K_{i+1}; then
 * the acceleration at s_i, +q' u + q'' x <= amax and -(...) <= -amin, and the same at s_{i+1} written
 * with x_{i+1}), and the bounds low <= (u, x) <= high from the velocity limits.
 */
#include <math.h>

/* cy_seidel_solverwrapper.pyx */
static const double TINY = 1e-10;
static const double SMALL = 1e-8;
static const double INF = 10000000000.0;
static const double VAR = 100000000.0; /* VAR_MAX, -VAR_MIN */
/* _CythonUtils.pyx: MAXSD (a float) and its float64_min / float64_max */
static const float MAXSD = 100000000.0f;
static double fmin_(double a, double b) { return a <= b ? a : b; }
static double fmax_(double a, double b) { return a >= b ? a : b; }
/* toppra/constants.py */
static const double C_TINY = 1e-8;
static const double C_SMALL = 1e-5;
static const int MAX_TRIES = 10;

typedef struct {
    int result;
    double optval;
    double optvar[2];
    int active_c[2];
} LpSol;

/* maximise v[0] x + v[1] subject to a x + b <= 0, low <= x <= high */
static LpSol lp1d(const double *v, int nrows, const double *a, const double *b, double low, double high) {
    double cur_min = low, cur_max = high, cur_x;
    int active_c_min = -1, active_c_max = -2;
    LpSol sol;
    for (unsigned int i = 0; i < (unsigned int)nrows; i++) {
        if (a[i] > TINY) {
            cur_x = -b[i] / a[i];
            if (cur_x < cur_max) {
                cur_max = cur_x;
                active_c_max = (int)i;
            }
        } else if (a[i] < -TINY) {
            cur_x = -b[i] / a[i];
            if (cur_x > cur_min) {
                cur_min = cur_x;
                active_c_min = (int)i;
            }
        }
    }
    if (cur_min > cur_max) {
        sol.result = 0;
        return sol;
    }
    sol.result = 1;
    if (fabs(v[0]) < TINY || v[0] < 0) {
        sol.optvar[0] = cur_min;
        sol.optval = v[0] * cur_min + v[1];
        sol.active_c[0] = active_c_min;
    } else {
        sol.optvar[0] = cur_max;
        sol.optval = v[0] * cur_max + v[1];
        sol.active_c[0] = active_c_max;
    }
    return sol;
}

/* maximise v . (x0, x1) subject to a x0 + b x1 + c <= 0, low <= x <= high; active_c: the warm start.
 * index_map (nrows), a_1d and b_1d (nrows + 4): work space. */
static LpSol lp2d(const double *v, int nrows_in, const double *a, const double *b, const double *c,
                  const double *low, const double *high, const int *active_c, int *index_map, double *a_1d,
                  double *b_1d) {
    unsigned int nrows = (unsigned int)nrows_in, nrows_1d, k, i, j;
    double cur_optvar[2], zero_prj[2], d_tan[2], v_1d[2] = {0, 0}, aj, bj, cj, denom, t_limit;
    LpSol sol, sol_1d;
    for (i = 0; i < 2; i++) {
        if (low[i] > high[i]) {
            sol.result = 0;
            return sol;
        }
        if (v[i] > TINY) {
            cur_optvar[i] = high[i];
            sol.active_c[i] = i == 0 ? -2 : -4;
        } else {
            cur_optvar[i] = low[i];
            sol.active_c[i] = i == 0 ? -1 : -3;
        }
    }
    unsigned int cur_row = 2;
    if (active_c[0] >= 0 && active_c[0] < (int)nrows && active_c[1] >= 0 && active_c[1] < (int)nrows &&
        active_c[0] != active_c[1]) {
        index_map[0] = active_c[1];
        index_map[1] = active_c[0];
        for (i = 0; i < nrows; i++)
            if ((int)i != active_c[0] && (int)i != active_c[1]) index_map[cur_row++] = (int)i;
    } else {
        for (i = 0; i < nrows; i++) index_map[i] = (int)i;
    }
    for (k = 0; k < nrows; k++) {
        i = (unsigned int)index_map[k];
        if (a[i] * cur_optvar[0] + b[i] * cur_optvar[1] + c[i] < TINY) continue;
        sol.active_c[0] = (int)i;
        zero_prj[0] = -a[i] * c[i] / (pow(a[i], 2) + pow(b[i], 2));
        zero_prj[1] = -b[i] * c[i] / (pow(a[i], 2) + pow(b[i], 2));
        d_tan[0] = -b[i];
        d_tan[1] = a[i];
        v_1d[0] = d_tan[0] * v[0] + d_tan[1] * v[1];
        v_1d[1] = 0;
        nrows_1d = 4 + k;
        for (j = 0; j < nrows_1d; j++) {
            if (j == k) {
                aj = -1, bj = 0, cj = low[0];
            } else if (j == k + 1) {
                aj = 1, bj = 0, cj = -high[0];
            } else if (j == k + 2) {
                aj = 0, bj = -1, cj = low[1];
            } else if (j == k + 3) {
                aj = 0, bj = 1, cj = -high[1];
            } else {
                aj = a[index_map[j]], bj = b[index_map[j]], cj = c[index_map[j]];
            }
            denom = d_tan[0] * aj + d_tan[1] * bj;
            if (denom > TINY) {
                t_limit = -(cj + zero_prj[1] * bj + zero_prj[0] * aj) / denom;
                a_1d[j] = 1.0;
                b_1d[j] = -t_limit;
            } else if (denom < -TINY) {
                t_limit = -(cj + zero_prj[1] * bj + zero_prj[0] * aj) / denom;
                a_1d[j] = -1.0;
                b_1d[j] = t_limit;
            } else {
                if (cj + zero_prj[1] * bj + zero_prj[0] * aj > SMALL) {
                    sol.result = 0;
                    return sol;
                }
                a_1d[j] = 0;
                b_1d[j] = -1.0;
            }
        }
        sol_1d = lp1d(v_1d, (int)nrows_1d, a_1d, b_1d, -INF, INF);
        if (sol_1d.result == 0) {
            sol.result = 0;
            return sol;
        }
        cur_optvar[0] = zero_prj[0] + sol_1d.optvar[0] * d_tan[0];
        cur_optvar[1] = zero_prj[1] + sol_1d.optvar[0] * d_tan[1];
        /* as in the Cython source: the int index compared with the unsigned k (so a bound of the 1D LP's
         * own interval, -1 or -2, matches none of these and the LP is reported infeasible) */
        unsigned int act = (unsigned int)sol_1d.active_c[0];
        if (act < k)
            sol.active_c[1] = index_map[act];
        else if (act == k)
            sol.active_c[1] = -1;
        else if (act == k + 1)
            sol.active_c[1] = -2;
        else if (act == k + 2)
            sol.active_c[1] = -3;
        else if (act == k + 3)
            sol.active_c[1] = -4;
        else {
            sol.result = 0;
            return sol;
        }
    }
    sol.result = 1;
    sol.optvar[0] = cur_optvar[0];
    sol.optvar[1] = cur_optvar[1];
    sol.optval = sol.optvar[0] * v[0] + sol.optvar[1] * v[1];
    return sol;
}

/* seidelWrapper.solve_stagewise_optim for the two kinds of calls TOPP-RA makes: g = (g0, g1), x_min and
 * x_max NaN (backward) or both x (forward), the reach rows from K_{i+1}.  Returns (u, x) or NaNs. */
typedef struct {
    int n, dof, nc, built; /* built: the stage whose rows a, b, c hold (-1: none) */
    const double *d1, *d2;     /* (N+1, dof) row-major: q'(s_i), q''(s_i) */
    const double *alim;        /* (dof, 2): lower, upper */
    const double *xlow, *xhigh; /* (N+1,): the velocity constraint's bounds on x */
    const double *deltas;      /* (N,) */
    double *a, *b, *c;         /* (nc): the current stage's rows */
    int up[2], down[2];        /* the wrapper's warm starts */
    int *index_map;
    double *a_1d, *b_1d, *bx_c;
} Stages;

/* The acceleration rows of stage i (rows 2.. of a, b, c), in toppra's order and arithmetic. */
static void stage_rows(Stages *s, int i) {
    if (s->built == i) return;
    s->built = i;
    int d = s->dof, last = i == s->n;
    const double *p1 = s->d1 + (long)i * d, *p2 = s->d2 + (long)i * d;
    const double *n1 = last ? p1 : p1 + d, *n2 = last ? p2 : p2 + d;
    double two_delta = last ? 0.0 : 2 * s->deltas[i];
    double *a = s->a + 2, *b = s->b + 2, *c = s->c + 2;
    for (int k = 0; k < d; k++) {
        double ai = last ? p1[k] : n1[k] + two_delta * n2[k];
        a[k] = p1[k], b[k] = p2[k], c[k] = -s->alim[2 * k + 1];
        a[d + k] = -p1[k], b[d + k] = -p2[k], c[d + k] = s->alim[2 * k];
        a[2 * d + k] = ai, b[2 * d + k] = n2[k], c[2 * d + k] = -s->alim[2 * k + 1];
        a[3 * d + k] = -ai, b[3 * d + k] = -n2[k], c[3 * d + k] = s->alim[2 * k];
    }
}

static void stagewise(Stages *s, int i, double g0, double g1, double x_min, double x_max, double next_min,
                      double next_max, double *var) {
    double low[2] = {-VAR, s->xlow[i]}, high[2] = {VAR, s->xhigh[i]};
    double *a = s->a, *b = s->b, *c = s->c;
    stage_rows(s, i);
    double v[2];
    LpSol sol;
    if (!isnan(x_min)) low[1] = low[1] > x_min ? low[1] : x_min;
    if (!isnan(x_max)) high[1] = high[1] < x_max ? high[1] : x_max;
    a[0] = -2 * s->deltas[i], b[0] = -1.0, c[0] = next_min;
    a[1] = 2 * s->deltas[i], b[1] = 1.0, c[1] = -next_max;
    v[0] = -g0, v[1] = -g1;
    if (x_min == x_max) { /* solve_lp1d: x fixed, u the variable */
        for (int k = 0; k < s->nc; k++) s->bx_c[k] = b[k] * x_min + c[k];
        v[1] = -g1 * x_min;
        sol = lp1d(v, s->nc, a, s->bx_c, low[0], high[0]);
        if (sol.result == 0) {
            var[0] = var[1] = NAN;
            return;
        }
        var[0] = sol.optvar[0], var[1] = x_min;
        if (g1 > 0)
            s->up[0] = sol.active_c[0];
        else
            s->down[0] = sol.active_c[0];
        return;
    }
    int *warm = g1 > 0 ? s->up : s->down;
    sol = lp2d(v, s->nc, a, b, c, low, high, warm, s->index_map, s->a_1d, s->b_1d);
    if (sol.result == 0) {
        var[0] = var[1] = NAN;
        return;
    }
    var[0] = sol.optvar[0], var[1] = sol.optvar[1];
    warm[0] = sol.active_c[0], warm[1] = sol.active_c[1];
}

/* The velocity constraint's bounds on x at each grid point: toppra's _create_velocity_constraint (its
 * single-precision sdmin and sdmax included, and MAXSD = JVEL_MAXSD), then the Seidel wrapper's clamp. */
static void velocity_bounds(int n1, int d, const double *d1, const double *vlim, double *xlow, double *xhigh) {
    for (int i = 0; i < n1; i++) {
        float sdmin = -MAXSD, sdmax = MAXSD;
        for (int k = 0; k < d; k++) {
            double q = d1[(long)i * d + k], lo = vlim[2 * k], hi = vlim[2 * k + 1];
            if (q > 0) {
                sdmax = (float)fmin_(hi / q, sdmax);
                sdmin = (float)fmax_(lo / q, sdmin);
            } else if (q < 0) {
                sdmax = (float)fmin_(lo / q, sdmax);
                sdmin = (float)fmax_(hi / q, sdmin);
            }
        }
        double below = fmax_(sdmin, 0.);
        float top = sdmax * sdmax; /* toppra squares the float sdmax in single precision */
        double x_lo = below * below, x_hi = (double)top;
        xlow[i] = -VAR > x_lo ? -VAR : x_lo;  /* dbl_max */
        xhigh[i] = VAR < x_hi ? VAR : x_hi;   /* dbl_min */
    }
}

/* TOPPRA(constraints, path, gridpoints).compute_parameterization(sqrt(x_start), sd_end): fills K (N+1, 2),
 * xs (N+1) and us (N).  Returns 0: done; 1: the controllable sets failed; 2: the start is not controllable
 * (both toppra's FailUncontrollable); 3: the forward pass failed (xs NaN from the failing stage,
 * ErrUnknown).  d1, d2: (N+1, dof) the path's first and second derivatives at the grid points; vlim,
 * alim: (dof, 2); work: 6 nc + 8 + 2 (N+1) doubles; iwork: nc ints. */
int eq_topp(int n, int dof, const double *d1, const double *d2, const double *vlim, const double *alim,
            const double *deltas, double x_start, double sd_end, double *K, double *xs, double *us, double *work,
            int *iwork) {
    int nc = 2 + 4 * dof;
    double *xlow = work + 6 * nc + 8, *xhigh = xlow + n + 1;
    velocity_bounds(n + 1, dof, d1, vlim, xlow, xhigh);
    Stages s = {n,        dof,     nc,    -1,    d1,   d2,    alim,      xlow,     xhigh, deltas, work,
                work + nc, work + 2 * nc, {0, 0}, {0, 0}, iwork, work + 3 * nc, work + 4 * nc + 4, work + 5 * nc + 8};
    double var[2];
    K[2 * n] = sd_end * sd_end, K[2 * n + 1] = sd_end * sd_end;
    for (int i = n - 1; i >= 0; i--) {
        stagewise(&s, i, 1e-9, -1.0, NAN, NAN, K[2 * i + 2], K[2 * i + 3], var);
        double x_upper = var[1];
        stagewise(&s, i, -1e-9, 1.0, NAN, NAN, K[2 * i + 2], K[2 * i + 3], var);
        double x_lower = var[1];
        K[2 * i] = x_lower, K[2 * i + 1] = x_upper;
        if (K[2 * i] < 0) K[2 * i] = 0;
        if (isnan(K[2 * i]) || isnan(K[2 * i + 1])) return 1;
    }
    if (x_start + C_SMALL < K[0] || K[1] + C_SMALL < x_start) return 2;
    xs[0] = x_start;
    int tries = 0, i = 0;
    while (i < n) {
        stagewise(&s, i, -2 * deltas[i], -1.0, xs[i], xs[i], K[2 * i + 2], K[2 * i + 3], var);
        if (isnan(var[0])) {
            if (tries < MAX_TRIES) {
                double smaller = xs[i] - C_TINY, scaled = 0.999 * xs[i];
                xs[i] = smaller > scaled ? smaller : scaled;
                tries++;
            } else {
                for (int k = i + 1; k <= n; k++) xs[k] = NAN;
                return 3;
            }
        } else {
            tries = 0;
            us[i] = var[0];
            double x_next = xs[i] + 2 * deltas[i] * us[i];
            double smaller = x_next - C_TINY, scaled = 0.9999 * x_next;
            x_next = smaller > scaled ? smaller : scaled;
            double lo = K[2 * i + 2] > x_next ? K[2 * i + 2] : x_next;
            xs[i + 1] = K[2 * i + 3] < lo ? K[2 * i + 3] : lo;
            i++;
        }
    }
    return 0;
}

/* spline.c: the interval of an increasing array that holds t */
int eq_interval(const double *v, int len, double t, int guess);

/* The largest |q'| and |q''| over the coordinates at each of the times t (count) of the motion that TOPP-RA's
 * profile gives: on grid interval i (times ts, n + 1 of them), s = grid_i + sd_i tau + us_i tau^2 / 2
 * (at most the path's end), s' = sd_i + us_i tau, and q' = c'(s) s', q'' = c''(s) s'^2 + c'(s) us_i, for the
 * piecewise cubic c (m pieces at knots x (m + 1); coef (4, m, dof), the highest power first, in
 * ds = s - x_j: scipy's PPoly layout).  per (count, 2) or NULL: those maxima at each time; q, dq, ddq
 * (count, dof) or NULL: the samples themselves (q = c(s)). */
void eq_rates(int count, const double *t, double duration, int n, const double *ts, const double *grid,
              const double *sd, const double *us, int m, int dof, const double *x, const double *coef,
              double *per, double *q_out, double *dq_out, double *ddq_out) {
    double end = grid[n];
    long stride = (long)m * dof;
    int i = 0, j = 0;
    for (int k = 0; k < count; k++) {
        double tk = t[k] < 0.0 ? 0.0 : (t[k] > duration ? duration : t[k]);
        i = eq_interval(ts, n + 1, tk, i);
        double tau = tk - ts[i];
        double s = grid[i] + sd[i] * tau + 0.5 * us[i] * tau * tau;
        s = s < end ? s : end;
        double v = sd[i] + us[i] * tau, u = us[i];
        j = eq_interval(x, m + 1, s, j);
        double ds = s - x[j];
        const double *c3 = coef + (long)j * dof, *c2 = c3 + stride, *c1 = c2 + stride, *c0 = c1 + stride;
        double here_v = 0.0, here_a = 0.0;
        for (int q = 0; q < dof; q++) {
            double d1 = (3.0 * c3[q] * ds + 2.0 * c2[q]) * ds + c1[q];
            double d2 = 6.0 * c3[q] * ds + 2.0 * c2[q];
            double dq = d1 * v, ddq = d2 * v * v + d1 * u;
            if (fabs(dq) > here_v) here_v = fabs(dq);
            if (fabs(ddq) > here_a) here_a = fabs(ddq);
            if (q_out) {
                long at = (long)k * dof + q;
                q_out[at] = ((c3[q] * ds + c2[q]) * ds + c1[q]) * ds + c0[q];
                dq_out[at] = dq, ddq_out[at] = ddq;
            }
        }
        if (per) per[2 * k] = here_v, per[2 * k + 1] = here_a;
    }
}
