/* qp's node loop in C: the Gauss-Newton iteration of eqplan.planners.node_solver.NodeSolver.converge, and the
 * loop over nodes of eqplan.planners.qp._plan_qp with its polynomial predictor, for the case with no
 * rows besides the bounds (the hardware box, no scene, no tension cap, no rate limit, no posture).
 *
 * With a scene (the clearance the only rows besides the bounds: no tension cap, rate limit or posture),
 * eq_converge and eq_search take the scene too: each step's QP gets the clearance's damped rows (DAQP with
 * general rows), and a step whose end breaks the margin is halved, as NodeSolver.converge does; the
 * clearance comes from eq_clearance (eqplan/constraints/clearance.c) through its address.
 *
 * It is the same algorithm as the Python code, step for step: the same model (the tip task's
 * CasADi-generated C, the very library eqplan.planners.base.TipModel calls, passed in through its
 * address: this file does not depend on the arm and is compiled once), the same box QP (DAQP, the library
 * shipped with CasADi), the same damping rules and tolerances, the same predictor.  The loop stops at
 * the first node it cannot finish (a node the direct iteration does not reach, or one the caller
 * refuses), and the caller goes on from there in Python; the search of such a node (NodeSolver.search:
 * direct try, homotopy, restarts from configurations the caller draws) is eq_search, one call too.  It
 * holds no global state: any number of threads may run it at once (Python releases the GIL around the
 * call).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "daqp/api.h"

#ifndef casadi_int
#define casadi_int long long int
#endif

/* the tip task (eqplan.planners.base.TipModel), CasADi's generated tip_task and tip_task_work of the
 * arm's library: q, p_t, a_t -> [p, a, r, J, J'J, J'r, errors] */
typedef int (*TaskFn)(const double **arg, double **res, casadi_int *iw, double *w, int mem);
typedef int (*TaskWorkFn)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

/* what one evaluation of the model leaves (views into its output vector) */
typedef struct {
    double *v;
    double pos_err, dir_err, cost;
    const double *jtj, *jtr;
} State;

typedef struct {
    TaskFn task;
    int n;
    const double *p_t, *a_t;
    casadi_int *iw;
    double *w;
    int size; /* length of the model's output vector */
    int solves; /* box QPs solved (as QPBackend.solves counts them) */
    int sz_arg, sz_res; /* the generated function's argument and result slots (it may use more than 3 and 1) */
} Model;

static void evaluate(Model *m, const double *q, State *s) {
    const double *arg[m->sz_arg > 3 ? m->sz_arg : 3];
    double *res[m->sz_res > 1 ? m->sz_res : 1];
    arg[0] = q;
    arg[1] = m->p_t;
    arg[2] = m->a_t;
    res[0] = s->v;
    m->task(arg, res, m->iw, m->w, 0);
    int n = m->n;
    s->jtj = s->v + 12 + 6 * n;
    s->jtr = s->jtj + n * n;
    s->pos_err = s->v[m->size - 3];
    s->dir_err = s->v[m->size - 2];
    s->cost = s->v[m->size - 1];
}

/* a x = b for a dense m x m matrix a (row-major, overwritten) and b in x (overwritten with the answer),
 * by Gaussian elimination with partial pivoting, as LAPACK's dgesv (numpy.linalg.solve); 0 when a pivot
 * is exactly zero or the answer is not finite. */
static int solve_dense(int m, double *a, double *x) {
    for (int j = 0; j < m; j++) {
        int p = j;
        for (int i = j + 1; i < m; i++)
            if (fabs(a[i * m + j]) > fabs(a[p * m + j])) p = i;
        if (a[p * m + j] == 0.0) return 0;
        if (p != j) {
            for (int k = 0; k < m; k++) {
                double t = a[j * m + k];
                a[j * m + k] = a[p * m + k];
                a[p * m + k] = t;
            }
            double t = x[j];
            x[j] = x[p];
            x[p] = t;
        }
        double inv = 1.0 / a[j * m + j];
        for (int i = j + 1; i < m; i++) {
            double l = a[i * m + j] * inv;
            for (int k = j + 1; k < m; k++) a[i * m + k] -= l * a[j * m + k];
            x[i] -= l * x[j];
        }
    }
    for (int i = m - 1; i >= 0; i--) {
        double t = x[i];
        for (int k = i + 1; k < m; k++) t -= a[i * m + k] * x[k];
        x[i] = t / a[i * m + i];
    }
    for (int i = 0; i < m; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* (jtj + lam I) x = -jtr: the exact unconstrained step (a: n x n work space) */
static int exact_step(int n, const double *jtj, const double *jtr, double lam, double *a, double *x) {
    for (int i = 0; i < n * n; i++) a[i] = jtj[i];
    for (int i = 0; i < n; i++) {
        a[i * n + i] += lam;
        x[i] = -jtr[i];
    }
    return solve_dense(n, a, x);
}

/* DAQP's answer made exact on its own active set: the variables it holds at a bound stay there, the
 * others solve H_FF x_F = -(f_F + H_FA x_A), kept when they stay inside their bounds.  (CasADi's DAQP,
 * an older version than the Python package's, meets its bounds and optimality only to its tolerances on
 * these QPs, whose H = J'J + 1e-9 I has a condition number near 1e9; the Python package's answers are
 * exact to round-off, and so must these be for the two loops to agree.) */
static void polish(int n, const double *h, const double *f, const double *dlb, const double *dub,
                   const double *lam, double *x, double *work) {
    int free_[n > 0 ? n : 1], m = 0;
    for (int i = 0; i < n; i++) {
        if (lam[i] == 0.0) {
            free_[m++] = i;
        } else {
            x[i] = fabs(x[i] - dlb[i]) < fabs(x[i] - dub[i]) ? dlb[i] : dub[i];
        }
    }
    if (m == 0) return;
    double *a = work, *y = work + (size_t)m * m;
    for (int r = 0; r < m; r++) {
        int i = free_[r];
        double t = -f[i];
        for (int k = 0; k < n; k++)
            if (lam[k] != 0.0) t -= h[i * n + k] * x[k];
        y[r] = t;
        for (int c = 0; c < m; c++) a[r * m + c] = h[i * n + free_[c]];
    }
    if (!solve_dense(m, a, y)) return;
    for (int r = 0; r < m; r++)
        if (!(y[r] >= dlb[free_[r]] && y[r] <= dub[free_[r]])) return;
    for (int r = 0; r < m; r++) x[free_[r]] = y[r];
}

/* DAQP's tolerance on a bound's violation.  Its default, 1e-6 rad, lets the unconstrained step through
 * a bound it crosses by less than that, and the clip that follows makes the Gauss-Newton step inexact:
 * convergence turned linear, 1e-6 m short after 4 steps where the exact step needs 2 (measured). */
#define PRIMAL_TOL 1e-12

/* h = hq = jtj + lam I and f = fq = jtr, the QP's data twice: DAQP scales its copies (hq, fq) in place, the
 * polish reads the originals */
static void damped(int n, const double *jtj, const double *jtr, double lam, double *h, double *hq, double *f,
                   double *fq) {
    size_t nn = (size_t)n * n;
    for (size_t i = 0; i < nn; i++) h[i] = hq[i] = jtj[i];
    for (int i = 0; i < n; i++) {
        h[i * n + i] += lam;
        hq[i * n + i] = h[i * n + i];
        f[i] = fq[i] = jtr[i];
    }
}

/* DAQP on qp with the tolerances of the loop: the answer in x, the multipliers in lam; 1 when it has one */
static int loop_daqp(DAQPProblem *qp, double *x, double *lam) {
    DAQPSettings settings;
    daqp_default_settings(&settings);
    settings.primal_tol = PRIMAL_TOL;
    DAQPResult result;
    memset(&result, 0, sizeof result);
    result.x = x;
    result.lam = lam;
    daqp_quadprog(&result, qp, &settings);
    return result.exitflag > 0;
}

/* min 1/2 x'(jtj + lam I)x + jtr'x  s.t.  dlb <= x <= dub, by DAQP; 0 when it gives no answer */
static int box_qp(int n, const double *jtj, const double *jtr, double lam, const double *dlb, const double *dub,
                  double *h, double *f, int *sense, double *x) {
    /* On the heap: an arm of 200 segments would put megabytes on a thread's stack. */
    size_t nn = (size_t)n * n;
    double *block = malloc((2 * nn + 5 * (size_t)n + 1) * sizeof(double));
    if (!block) return 0;
    double *hq = block, *fq = hq + nn, *up = fq + n, *lo = up + n, *lam_out = lo + n, *work = lam_out + n;
    damped(n, jtj, jtr, lam, h, hq, f, fq);
    for (int i = 0; i < n; i++) {
        up[i] = dub[i];
        lo[i] = dlb[i];
        sense[i] = 0;
    }
    double no_rows[1] = {0.0}; /* the box only: A has no rows */
    DAQPProblem qp = {n, n, n, hq, fq, no_rows, up, lo, sense};
    int ok = loop_daqp(&qp, x, lam_out);
    if (ok) polish(n, h, f, dlb, dub, lam_out, x, work);
    free(block);
    return ok;
}

/* eq_clearance of eqplan/constraints/clearance.c (its ROWS mode) */
typedef int (*ClearanceFn)(void *const *functions, int n, const double *q, const int *si, const double *sd,
                           double within, int mode, double *values, double *grads, int *ids, double *least);
#define CLEARANCE_ROWS 0
/* NodeSolver's halvings of a step whose end breaks the margin (node_solver.HALVINGS) */
#define HALVINGS 12

/* The scene of a converge: ClearanceLimit's rows and its check, with ClearanceLimit._near's one-entry
 * cache (the rows at the last configuration asked), so that the clearances computed, and counted, are
 * the Python code's. */
typedef struct {
    ClearanceFn fn;
    void *const *functions;
    const int *si;
    const double *sd;
    double margin, within, damper; /* within: margin + INFLUENCE */
    int most;                      /* rows at most */
    double *last, *values, *grads; /* the cache: the configuration, its rows' clearances and gradients */
    double *g, *h;                 /* a step's rows g dq <= h */
    int count, valid;              /* rows in the cache; whether it holds anything */
    int checks;                    /* clearances computed */
    int failed;                    /* eq_clearance ran out of memory */
} Clear;

/* the rows at q (ClearanceLimit._near): the count, the cache filled */
static int clear_rows(Clear *cl, int n, const double *q) {
    if (cl->valid && memcmp(cl->last, q, (size_t)n * sizeof(double)) == 0) return cl->count;
    cl->checks++;
    int count = cl->fn(cl->functions, n, q, cl->si, cl->sd, cl->within, CLEARANCE_ROWS, cl->values, cl->grads, NULL,
                       NULL);
    if (count < 0) {
        cl->failed = 1;
        count = 0;
    }
    memcpy(cl->last, q, (size_t)n * sizeof(double));
    cl->count = count, cl->valid = 1;
    return count;
}

/* The scene of eq_converge and eq_search (fn NULL: none) with its work space; 0 when memory runs out. */
typedef struct {
    void *fn;
    void *const *functions;
    const int *si;
    const double *sd;
    double margin, within, damper;
    int most;
} SceneArgs;

static int clear_open(Clear *cl, const SceneArgs *a, int n) {
    size_t most = a->most > 0 ? (size_t)a->most : 1;
    double *mem = malloc(((size_t)n + 2 * most + 2 * most * n) * sizeof(double));
    if (!mem) return 0;
    *cl = (Clear){(ClearanceFn)a->fn, a->functions, a->si, a->sd, a->margin, a->within, a->damper, a->most, mem,
                  mem + n, mem + n + most, mem + n + most + most * n, mem + n + most + 2 * most * n, 0, 0, 0, 0};
    return 1;
}

/* ClearanceLimit.free: no row's clearance below the margin */
static int clear_free(Clear *cl, int n, const double *q) {
    int count = clear_rows(cl, n, q);
    for (int i = 0; i < count; i++)
        if (!(cl->values[i] >= cl->margin)) return 0;
    return 1;
}

/* DAQP's answer with general rows made exact on its active set, as polish does for the box: the bounds
 * it holds and the rows it holds as equalities, the KKT system of the others solved; kept when the
 * answer keeps every bound and row (to 1e-12 of the row's scale). */
static void polish_rows(int n, int rows, const double *h, const double *f, const double *dlb, const double *dub,
                        const double *g, const double *hin, const double *lam, double *x, double *work) {
    int free_[n > 0 ? n : 1], act[rows > 0 ? rows : 1], nf = 0, na = 0;
    for (int i = 0; i < n; i++) {
        if (lam[i] == 0.0)
            free_[nf++] = i;
    }
    for (int j = 0; j < rows; j++)
        if (lam[n + j] != 0.0) act[na++] = j;
    int m = nf + na;
    if (m == 0) return;
    double *y = work + (size_t)m * m, *a = work, *fixed = y + m;
    for (int i = 0; i < n; i++)
        fixed[i] = lam[i] == 0.0 ? 0.0 : (fabs(x[i] - dlb[i]) < fabs(x[i] - dub[i]) ? dlb[i] : dub[i]);
    memset(a, 0, (size_t)m * m * sizeof(double));
    for (int r = 0; r < nf; r++) {
        int i = free_[r];
        double t = -f[i];
        for (int k = 0; k < n; k++)
            if (lam[k] != 0.0) t -= h[i * n + k] * fixed[k];
        y[r] = t;
        for (int c = 0; c < nf; c++) a[r * m + c] = h[i * n + free_[c]];
        for (int c = 0; c < na; c++) a[r * m + nf + c] = g[(size_t)act[c] * n + i];
    }
    for (int r = 0; r < na; r++) {
        const double *gr = g + (size_t)act[r] * n;
        double t = hin[act[r]];
        for (int k = 0; k < n; k++)
            if (lam[k] != 0.0) t -= gr[k] * fixed[k];
        y[nf + r] = t;
        for (int c = 0; c < nf; c++) a[(nf + r) * m + c] = gr[free_[c]];
    }
    if (!solve_dense(m, a, y)) return;
    double *trial = y + m + n; /* after fixed */
    for (int i = 0; i < n; i++) trial[i] = fixed[i];
    for (int r = 0; r < nf; r++) {
        int i = free_[r];
        if (!(y[r] >= dlb[i] && y[r] <= dub[i])) return;
        trial[i] = y[r];
    }
    for (int j = 0; j < rows; j++) {
        const double *gr = g + (size_t)j * n;
        double v = 0.0, scale = fabs(hin[j]);
        for (int k = 0; k < n; k++) v += gr[k] * trial[k], scale += fabs(gr[k] * trial[k]);
        if (!(v <= hin[j] + 1e-12 * (scale > 1e-300 ? scale : 1.0))) return;
    }
    memcpy(x, trial, (size_t)n * sizeof(double));
}

/* min 1/2 x'(jtj + lam I)x + jtr'x  s.t.  dlb <= x <= dub, g x <= hin (rows x n), by DAQP (as
 * QPBackend._solve_daqp: the rows' lower bounds -1e30); 0 when it gives no answer */
static int row_qp(int n, int rows, const double *jtj, const double *jtr, double lam, const double *dlb,
                  const double *dub, const double *g, const double *hin, double *x) {
    size_t nn = (size_t)n * n, m = (size_t)n + rows, km = (size_t)n + 2 * rows; /* KKT at most n + rows */
    size_t doubles = 2 * nn + 2 * (size_t)n + (size_t)rows * n + 3 * m + km * km + 3 * km + 2 * (size_t)n;
    double *block = malloc(doubles * sizeof(double) + m * sizeof(int));
    if (!block) return 0;
    double *h = block, *hq = h + nn, *f = hq + nn, *fq = f + n, *a = fq + n, *up = a + (size_t)rows * n;
    double *lo = up + m, *lam_out = lo + m, *work = lam_out + m;
    int *sense = (int *)(block + doubles);
    damped(n, jtj, jtr, lam, h, hq, f, fq);
    for (int i = 0; i < n; i++) up[i] = dub[i], lo[i] = dlb[i];
    memcpy(a, g, (size_t)rows * n * sizeof(double));
    for (int j = 0; j < rows; j++) up[n + j] = hin[j], lo[n + j] = -1e30;
    for (size_t i = 0; i < m; i++) sense[i] = 0;
    DAQPProblem qp = {n, (int)m, n, hq, fq, a, up, lo, sense};
    int ok = loop_daqp(&qp, x, lam_out);
    if (ok) polish_rows(n, rows, h, f, dlb, dub, g, hin, lam_out, x, work);
    free(block);
    return ok;
}

typedef struct {
    double pos_tol, dir_tol, damping, max_step, max_damping, slow_damping;
    int max_iter;
} Options;

/* NodeSolver.converge with no posture and no tension, and no rows but the scene's clearance (cl; NULL:
 * none): q is updated in place.  Returns 1 when converged; *iters, *pos_err, *dir_err as Python's. */
static int converge(Model *m, const Options *o, double *q, const double *lb, const double *ub, double *scratch,
                    State *s, State *s_new, Clear *cl, int *iters, double *pos_err, double *dir_err) {
    int n = m->n;
    double *dlb = scratch, *dub = dlb + n, *dq = dub + n, *q_new = dq + n, *f = q_new + n;
    double *h = f + n;
    int *sense = (int *)(h + n * n);
    double floor_ = o->damping, lam = floor_;
    int it = 0, slow = 0, ok = 0;
    evaluate(m, q, s);
    while (it < o->max_iter) {
        if (s->pos_err <= o->pos_tol && s->dir_err <= o->dir_tol) {
            ok = 1;
            goto done;
        }
        it++;
        for (int i = 0; i < n; i++) {
            dlb[i] = fmax(lb[i] - q[i], -o->max_step);
            dub[i] = fmin(ub[i] - q[i], o->max_step);
        }
        int have = 0, rows = 0;
        if (cl) { /* the clearance's damped rows at q: -g dq <= damper (c - margin) */
            rows = clear_rows(cl, n, q);
            for (int j = 0; j < rows; j++) {
                const double *gj = cl->grads + (size_t)j * n;
                for (int i = 0; i < n; i++) cl->g[(size_t)j * n + i] = -gj[i];
                cl->h[j] = cl->damper * (cl->values[j] - cl->margin);
            }
        }
        if (slow && rows == 0) { /* near a singular answer: the exact unconstrained step, where it keeps the bounds */
            have = exact_step(n, s->jtj, s->jtr, lam, h, dq);
            for (int i = 0; have && i < n; i++)
                if (!(dq[i] >= dlb[i] && dq[i] <= dub[i])) have = 0;
        }
        while (!have && lam <= o->max_damping) {
            m->solves++;
            have = rows ? row_qp(n, rows, s->jtj, s->jtr, lam, dlb, dub, cl->g, cl->h, dq)
                        : box_qp(n, s->jtj, s->jtr, lam, dlb, dub, h, f, sense, dq);
            if (!have) lam *= 10;
        }
        if (!have) goto done;
        for (int i = 0; i < n; i++) q_new[i] = fmin(fmax(q[i] + dq[i], lb[i]), ub[i]);
        if (cl && !clear_free(cl, n, q_new)) {
            /* the rows are first order: shorten a step whose exact clearance falls below the margin */
            int kept = 0;
            for (int k = 0; k < HALVINGS && !kept; k++) {
                for (int i = 0; i < n; i++) {
                    dq[i] *= 0.5;
                    q_new[i] = fmin(fmax(q[i] + dq[i], lb[i]), ub[i]);
                }
                kept = clear_free(cl, n, q_new);
            }
            if (!kept) {
                lam = fmax(lam, floor_) * 10; /* refused: a smaller, better-damped step next */
                if (lam > o->max_damping) goto done;
                continue;
            }
        }
        evaluate(m, q_new, s_new);

        if (s_new->cost <= s->cost) {
            double step = 0.0;
            for (int i = 0; i < n; i++) step = fmax(step, fabs(q_new[i] - q[i]));
            slow = s_new->cost > 0.25 * s->cost;
            memcpy(q, q_new, n * sizeof(double));
            State t = *s;
            *s = *s_new;
            *s_new = t;
            lam = fmax(lam / 10, slow ? floor_ * o->slow_damping : floor_);
            if (step < 1e-15 && !(s->pos_err <= o->pos_tol && s->dir_err <= o->dir_tol)) goto done;
        } else {
            lam = fmax(lam, floor_) * 10;
            if (lam > o->max_damping) goto done;
        }
    }
    ok = s->pos_err <= o->pos_tol && s->dir_err <= o->dir_tol;
done:
    *iters = it;
    *pos_err = s->pos_err;
    *dir_err = s->dir_err;
    return ok;
}

/* the work space of one call: the model's, two states, the iteration's scratch and a guess */
typedef struct {
    double *mem;
    Model m;
    State s, s_new;
    double *scratch, *guess;
} Work;

static int allocate(void *task, void *task_work, int n, Work *wk) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    ((TaskWorkFn)task_work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
    int size = 12 + 6 * n + n * n + n + 3;
    /* the model's w, two states, then dlb, dub, dq, q_new, f, h (n x n), sense (n ints), the guess */
    size_t doubles = (size_t)sz_w + 2 * (size_t)size + 5 * (size_t)n + (size_t)n * n + (size_t)n + 2 * (size_t)n;
    double *mem = malloc(doubles * sizeof(double) + (size_t)(sz_iw + 1) * sizeof(casadi_int));
    if (!mem) return 0;
    wk->mem = mem;
    wk->m = (Model){(TaskFn)task, n, NULL, NULL, (casadi_int *)(mem + doubles), mem, size, 0, (int)sz_arg, (int)sz_res};
    wk->s = (State){mem + sz_w};
    wk->s_new = (State){mem + sz_w + size};
    wk->scratch = mem + sz_w + 2 * size;
    wk->guess = wk->scratch + 5 * n + n * n + n;
    return 1;
}

static double comb(int n, int k) {
    double c = 1.0;
    for (int i = 1; i <= k; i++) c = c * (n - k + i) / i;
    return c;
}

/* qp._extrapolate: the predictor from the last consecutive nodes in the history; 0 when none */
static int extrapolate(int n, const int *hist_k, const double *hist_q, int hist_len, int k, int degree, double *out) {
    int run = 0;
    int most = degree + 1 < hist_len ? degree + 1 : hist_len;
    for (int j = 1; j <= most; j++) {
        if (hist_k[hist_len - j] != k - j) break;
        run = j;
    }
    int d = degree < run - 1 ? degree : run - 1;
    if (d < 1) return 0;
    for (int i = 0; i < n; i++) out[i] = 0.0;
    for (int j = 1; j <= d + 1; j++) {
        double c = ((j + 1) % 2 == 0 ? 1.0 : -1.0) * comb(d + 1, j);
        const double *h = hist_q + (size_t)(hist_len - j) * n;
        for (int i = 0; i < n; i++) out[i] += c * h[i];
    }
    return 1;
}

/* qp.PREDICTOR_DAMPING */
#define PREDICTOR_DAMPING 1e-9

/* qp.in_task_space: guess = q + J' (J J' + eps I)^-1 J (guess - q), J the (6 x n) tip Jacobian at q
 * (column-major: J[i, j] = jac[6 j + i]); guess unchanged when the 6 x 6 solve fails */
static void in_task_space(int n, const double *jac, const double *q, double *guess) {
    double m[36], y[6];
    for (int i = 0; i < 6; i++) {
        double v = 0.0;
        for (int j = 0; j < n; j++) v += jac[6 * j + i] * (guess[j] - q[j]);
        y[i] = v;
        for (int k = 0; k < 6; k++) {
            double w = 0.0;
            for (int j = 0; j < n; j++) w += jac[6 * j + i] * jac[6 * j + k];
            m[6 * i + k] = w;
        }
        m[7 * i] += PREDICTOR_DAMPING;
    }
    if (!solve_dense(6, m, y)) return;
    for (int j = 0; j < n; j++) {
        double v = 0.0;
        for (int i = 0; i < 6; i++) v += jac[6 * j + i] * y[i];
        guess[j] = q[j] + v;
    }
}

/* Every entry point begins with the arm's tip_task and tip_task_work (their addresses) and its 2N.
 *
 * Plan nodes k0 .. nodes-1 from q (the last node reached, updated), stopping at the first one that is
 * refused or that the direct iteration cannot reach.  The history (node index and angles of the last
 * degree + 1 nodes reached, oldest first) is read and updated.  Fills out (nodes x n), iters and
 * errors (nodes x 2) for the nodes planned and for the node the direct iteration missed (what it
 * reached), and adds the box QPs solved to *solves.  Returns the index of the node to go on with (nodes
 * when every node is done), or -1 when memory runs out. */
int eq_plan_nodes(void *task, void *task_work, int n, int nodes, int k0, const double *positions,
                  const double *directions, const char *refused, const double *lb, const double *ub, double pos_tol,
                  double dir_tol, int max_iter, double damping, double max_step, double max_damping,
                  double slow_damping, int degree, double *q, int *hist_k, double *hist_q, int *hist_len, double *out,
                  int *iters, double *errors, int *solves) {
    Work wk;
    if (!allocate(task, task_work, n, &wk)) return -1;
    Model m = wk.m;
    State s = wk.s, s_new = wk.s_new;
    double *scratch = wk.scratch, *guess = wk.guess;
    Options o = {pos_tol, dir_tol, damping, max_step, max_damping, slow_damping, max_iter};
    int keep = degree + 1;
    int k = k0, at_q = 0; /* at_q: s holds the model at q (the node just reached) */
    for (; k < nodes; k++) {
        if (refused[k]) break;
        m.p_t = positions + 3 * k;
        m.a_t = directions + 3 * k;
        if (extrapolate(n, hist_k, hist_q, *hist_len, k, degree, guess)) {
            if (!at_q) evaluate(&m, q, &s); /* the Jacobian does not depend on the target */
            in_task_space(n, s.v + 12, q, guess);
            for (int i = 0; i < n; i++) guess[i] = fmin(fmax(guess[i], lb[i]), ub[i]);
        } else {
            memcpy(guess, q, n * sizeof(double));
        }
        int it;
        double ep, ed;
        int ok = converge(&m, &o, guess, lb, ub, scratch, &s, &s_new, NULL, &it, &ep, &ed);
        /* also for the node it stops at: what the direct iteration reached, which the Python loop's search
         * starts from (it does not repeat the iteration) */
        iters[k] = it;
        errors[2 * k] = ep;
        errors[2 * k + 1] = ed;
        memcpy(out + (size_t)k * n, guess, n * sizeof(double));
        if (!ok) break;
        memcpy(q, guess, n * sizeof(double));
        at_q = 1; /* converge ends with s at its answer */
        if (*hist_len == keep) { /* drop the oldest */
            memmove(hist_k, hist_k + 1, (keep - 1) * sizeof(int));
            memmove(hist_q, hist_q + n, (size_t)(keep - 1) * n * sizeof(double));
            (*hist_len)--;
        }
        hist_k[*hist_len] = k;
        memcpy(hist_q + (size_t)(*hist_len) * n, q, n * sizeof(double));
        (*hist_len)++;
    }
    free(wk.mem);
    *solves += m.solves;
    return k;
}

/* NodeSolver.converge of one node from q (updated in place), for the Python loop's direct try at a node
 * the loop handed over, the search driven from Python (which the tests compare with eq_search), and every
 * converge of a plan in a scene (clearance_fn and the scene's arguments; NULL: no scene).
 * Returns 1 when converged, 0 when not, -1 when memory runs out; iters, errors (pos_err, dir_err), the
 * box QPs solved (added to *solves) and the clearances computed (added to *checks) as in Python. */
int eq_converge(void *task, void *task_work, int n, double *q, const double *p_t, const double *a_t, const double *lb,
                const double *ub, double pos_tol, double dir_tol, int max_iter, double damping, double max_step,
                double max_damping, double slow_damping, int *iters, double *errors, int *solves, void *clearance_fn,
                void *const *functions, const int *si, const double *sd, double margin, double within,
                double damper, int most, int *checks) {
    Work wk;
    if (!allocate(task, task_work, n, &wk)) return -1;
    SceneArgs sa = {clearance_fn, functions, si, sd, margin, within, damper, most};
    Clear cl;
    if (clearance_fn && !clear_open(&cl, &sa, n)) {
        free(wk.mem);
        return -1;
    }
    wk.m.p_t = p_t;
    wk.m.a_t = a_t;
    Options o = {pos_tol, dir_tol, damping, max_step, max_damping, slow_damping, max_iter};
    Clear *c = clearance_fn ? &cl : NULL;
    int ok = converge(&wk.m, &o, q, lb, ub, wk.scratch, &wk.s, &wk.s_new, c, iters, errors, errors + 1);
    free(wk.mem);
    *solves += wk.m.solves;
    if (c) {
        *checks += cl.checks;
        free(cl.last);
        if (cl.failed) return -1;
    }
    return ok;
}

/* eqplan.kinematics.directions.tangent_basis(a)[0]: a unit vector perpendicular to a */
static void perpendicular(const double *a, double *b1) {
    double x = a[0], y = a[1], z = a[2];
    if (fabs(x) <= fabs(y) && fabs(x) <= fabs(z)) {
        b1[0] = 0.0, b1[1] = z, b1[2] = -y;
    } else if (fabs(y) <= fabs(z)) {
        b1[0] = -z, b1[1] = 0.0, b1[2] = x;
    } else {
        b1[0] = y, b1[1] = -x, b1[2] = 0.0;
    }
    double nb = sqrt(b1[0] * b1[0] + b1[1] * b1[1] + b1[2] * b1[2]);
    for (int i = 0; i < 3; i++) b1[i] /= nb;
}

/* eqplan.kinematics.directions.slerp: the unit vector a fraction s of the way from a to b on a great circle */
static void slerp(const double *a, const double *b, double s, double *out) {
    double c[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    double ang = atan2(sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]), a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
    if (ang < 1e-12) {
        memcpy(out, b, 3 * sizeof(double));
        return;
    }
    if (ang > M_PI - 1e-9) { /* antipodal: through the perpendicular that tangent_basis picks */
        double mid[3];
        perpendicular(a, mid);
        if (s < 0.5)
            slerp(a, mid, 2 * s, out);
        else
            slerp(mid, b, 2 * s - 1, out);
        return;
    }
    double wa = sin((1 - s) * ang), wb = sin(s * ang), sa = sin(ang);
    double v[3];
    for (int i = 0; i < 3; i++) v[i] = (wa * a[i] + wb * b[i]) / sa;
    double nv = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    for (int i = 0; i < 3; i++) out[i] = v[i] / nv;
}

/* the search's bookkeeping: the budget of Gauss-Newton steps, the steps spent, the best miss */
typedef struct {
    Work *wk;
    Options o;
    int budget, total;
    double best, best_ep, best_ed;
    double *best_q;
    const double *lb, *ub;
    Clear *cl;
} Search;

/* one converge of the search (NodeSolver.search's run): from q0 (copied into q) towards (p_t, a_t), at
 * most min(iters, budget - total) steps; returns 1 when converged */
static int search_run(Search *sr, const double *q0, double *q, const double *p_t, const double *a_t, int iters,
                      double pos_tol, double dir_tol, double *ep, double *ed) {
    int n = sr->wk->m.n;
    Options o = sr->o;
    o.max_iter = iters < sr->budget - sr->total ? iters : sr->budget - sr->total;
    if (o.max_iter < 0) o.max_iter = 0;
    o.pos_tol = pos_tol;
    o.dir_tol = dir_tol;
    sr->wk->m.p_t = p_t;
    sr->wk->m.a_t = a_t;
    if (q != q0) memcpy(q, q0, n * sizeof(double));
    int it;
    int ok = converge(&sr->wk->m, &o, q, sr->lb, sr->ub, sr->wk->scratch, &sr->wk->s, &sr->wk->s_new, sr->cl, &it, ep,
                      ed);
    sr->total += it;
    return ok;
}

/* keep q as the best miss when it is strictly nearer (Python's min of (cost, ...) keeps the first) */
static void search_keep(Search *sr, const double *q, double ep, double ed, double length) {
    double cost = ep + ed * length;
    if (cost < sr->best) {
        sr->best = cost, sr->best_ep = ep, sr->best_ed = ed;
        memcpy(sr->best_q, q, sr->wk->m.n * sizeof(double));
    }
}

/* NodeSolver.search with no rows but the scene's clearance (as eq_converge; NULL: none): the direct
 * iteration from q (unless `direct`: its result, in q_direct with its errors), a homotopy from the tip
 * pose at q, then restarts from the configurations `draws` (inside the box), within `budget` Gauss-Newton
 * steps.  Without a scene restart r starts from draws[r]; with one, each restart takes draws in turn until
 * one keeps the margin, at most 1 + restart_draws of them (and is skipped when none does), as Python's
 * restarts draw: draws holds restarts x (1 + restart_draws) configurations.  The answer (or the best miss)
 * goes to out; *total gets the steps spent, errors its (pos_err, dir_err), *drawn the configurations
 * taken from draws (those Python's loop would have drawn), the box QPs are added to *solves and the
 * clearances computed to *checks.  Returns 1 when reached, 0 when not, -1 when memory runs out. */
int eq_search(void *task, void *task_work, int n, const double *q, const double *p_t, const double *a_t,
              const double *lb, const double *ub, double pos_tol, double dir_tol, int max_iter, double damping,
              double max_step, double max_damping, double slow_damping, int budget, int restarts,
              const double *draws, double length, int direct, const double *q_direct, double direct_ep,
              double direct_ed, double *out, int *total, double *errors, int *solves, int *drawn, void *clearance_fn,
              void *const *functions, const int *si, const double *sd, double margin, double within, double damper,
              int most, int *checks, int restart_draws) {
    Work wk;
    if (!allocate(task, task_work, n, &wk)) return -1;
    double *mem = malloc((size_t)4 * n * sizeof(double));
    SceneArgs sa = {clearance_fn, functions, si, sd, margin, within, damper, most};
    Clear cl;
    if (!mem || (clearance_fn && !clear_open(&cl, &sa, n))) {
        free(mem);
        free(wk.mem);
        return -1;
    }
    Clear *c = clearance_fn ? &cl : NULL;
    double *q1 = mem, *qh = mem + n, *q2 = mem + 2 * n, *best_q = mem + 3 * n;
    *drawn = 0;
    Search sr = {&wk, {pos_tol, dir_tol, damping, max_step, max_damping, slow_damping, max_iter}, budget, 0,
                 INFINITY, 0.0, 0.0, best_q, lb, ub, c};
    double ep, ed;
    int ok = 0;
    if (!direct) {
        ok = search_run(&sr, q, q1, p_t, a_t, max_iter, pos_tol, dir_tol, &ep, &ed);
        if (ok) goto found;
    } else {
        memcpy(q1, q_direct, n * sizeof(double));
        ep = direct_ep, ed = direct_ed;
    }
    search_keep(&sr, q1, ep, ed, length);
    /* homotopy from the current tip pose */
    wk.m.p_t = p_t;
    wk.m.a_t = a_t;
    evaluate(&wk.m, q, &wk.s);
    double p0[3], a0[3], pt[3], at[3];
    memcpy(p0, wk.s.v, 3 * sizeof(double));
    memcpy(a0, wk.s.v + 3, 3 * sizeof(double));
    double s = 0.0, ds = 0.25;
    memcpy(qh, q, n * sizeof(double));
    while (s < 1.0 && ds > 1e-3 && sr.total < budget) {
        double s_try = fmin(1.0, s + ds);
        for (int i = 0; i < 3; i++) pt[i] = p0[i] + s_try * (p_t[i] - p0[i]);
        slerp(a0, a_t, s_try, at);
        double e1, e2;
        if (search_run(&sr, qh, q2, pt, at, max_iter, 1e-6, 1e-6, &e1, &e2)) {
            s = s_try;
            memcpy(qh, q2, n * sizeof(double));
            ds = fmin(ds * 2, 0.5);
        } else {
            ds /= 2;
        }
    }
    if (s >= 1.0) {
        ok = search_run(&sr, qh, q1, p_t, a_t, max_iter, pos_tol, dir_tol, &ep, &ed);
        if (ok) goto found;
        search_keep(&sr, q1, ep, ed, length);
    }
    /* seeded restarts (with a scene, from configurations that keep the margin only) */
    int used = 0;
    for (int r = 0; r < restarts; r++) {
        if (sr.total >= budget) break;
        const double *q0 = draws + (size_t)(used++) * n;
        if (c) {
            int found_free = 0;
            for (int t = 0; t < restart_draws; t++) {
                if (clear_free(c, n, q0)) {
                    found_free = 1;
                    break;
                }
                q0 = draws + (size_t)(used++) * n;
            }
            *drawn = used;
            if (!found_free) continue;
        }
        *drawn = used;
        ok = search_run(&sr, q0, q1, p_t, a_t, 3 * max_iter, pos_tol, dir_tol, &ep, &ed);
        if (ok) goto found;
        search_keep(&sr, q1, ep, ed, length);
    }
    memcpy(out, best_q, n * sizeof(double));
    errors[0] = sr.best_ep, errors[1] = sr.best_ed;
    goto end;
found:
    memcpy(out, q1, n * sizeof(double));
    errors[0] = ep, errors[1] = ed;
end:
    *total = sr.total;
    *solves += wk.m.solves;
    free(mem);
    free(wk.mem);
    if (c) {
        *checks += cl.checks;
        free(cl.last);
        if (cl.failed) return -1;
    }
    return ok;
}
