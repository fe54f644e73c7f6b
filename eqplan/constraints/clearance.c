/* The body's clearance of one configuration in one compiled call: eqplan.constraints.clearance.BodyClearance's
 * broad phase, pair distances and Jacobian rows, with no Python in between.
 *
 * It is the same computation as the Python code, pair for pair and in the same order: the joint centres
 * and their Jacobian are the arm's body model (eqplan.kinematics.body.BodyModel's compiled library), the
 * distances the kernels of eqplan.constraints.distance (each compiled once for all arms), called through
 * their addresses, and the broad phase the bounds of
 * BodyClearance.pairs: per link its midpoint and half length, per obstacle a bounding sphere (or, for a
 * halfspace, its plane), per pair of links their midpoints.  It holds no global state: any number of
 * threads may call it at once.
 *
 * The generated functions come as addresses (see Functions); the scene in two arrays that eqplan.constraints.compiled_clearance packs once per scene:
 *   ints:    links, groups, obstacles, self pairs, then per group its kernel and first obstacle (and one
 *            past the last group's last), then per obstacle its index in the scene, then the self pairs
 *            (k, l), l - k >= 3;
 *   doubles: the link radius, then per obstacle (grouped by kernel, in BodyClearance.groups' order) its
 *            STRIDE values: the kernel's parameters (PARAMS, padded), the radius, the bounding centre (3)
 *            and the extent (3: the bounding radius first, or a halfspace's unit normal).
 *
 * Two loops for nlp's clearance rows follow (eq_bodies, eq_map_rows): generated functions called on many
 * inputs, each the build that Python called one at a time before.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifndef casadi_int
#define casadi_int long long int
#endif

typedef int (*Eval)(const double **arg, double **res, casadi_int *iw, double *w, int mem);
typedef int (*Work)(casadi_int *sz_arg, casadi_int *sz_res, casadi_int *sz_iw, casadi_int *sz_w);

/* the kernels in eqplan.constraints.distance.KERNELS' order */
enum { SEGMENT_SEGMENT = 0, SEGMENT_BOX = 1, SEGMENT_HALFSPACE = 2 };
/* the kernels' parameters after the link's points */
static const int KERNEL_PARAMS[3] = {6, 15, 6};

/* The CasADi-generated functions a call uses, each the very library its Python counterpart loads (the
 * arm's body model of eqplan.kinematics.body, the kernels of eqplan.constraints.distance): the body model
 * and its work-size query, then each kernel and its work-size query. */
typedef struct {
    Eval body;
    Work body_work;
    Eval kernel[3];
    Work kernel_work[3];
} Functions;

static Functions functions_of(void *const *f) {
    Functions out;
    out.body = (Eval)f[0];
    out.body_work = (Work)f[1];
    for (int k = 0; k < 3; k++) {
        out.kernel[k] = (Eval)f[2 + 2 * k];
        out.kernel_work[k] = (Work)f[3 + 2 * k];
    }
    return out;
}

#define PARAMS 15
#define STRIDE (PARAMS + 7)

/* what a call asks for */
enum {
    ROWS = 0,    /* the pairs below `within`: their clearances and gradients (BodyClearance.linearise) */
    LEAST = 1,   /* the least clearance if it is at most `within`, else inf (BodyClearance.along) */
    MINIMUM = 2, /* the exact least clearance and its pair (BodyClearance.minimum) */
};

typedef struct {
    int links, groups, obstacles, selfs;
    const int *kernel, *start, *index, *pairs;
    const double *data;
    double r;
} Scene;

static Scene scene_of(const int *si, const double *sd) {
    Scene s;
    s.links = si[0], s.groups = si[1], s.obstacles = si[2], s.selfs = si[3];
    s.kernel = si + 4;
    s.start = s.kernel + s.groups;
    s.index = s.start + s.groups + 1;
    s.pairs = s.index + s.obstacles;
    s.r = sd[0];
    s.data = sd + 1;
    return s;
}

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* work space of one call: the kernels' and the body model's */
typedef struct {
    double *w;
    casadi_int *iw;
    void *mem;
    Functions f;
} Space;

static int space_of(Space *sp, void *const *functions, int with_body) {
    casadi_int a, r, iw = 0, w = 0, i1, w1;
    sp->f = functions_of(functions);
    for (int k = 0; k < 3; k++) {
        sp->f.kernel_work[k](&a, &r, &i1, &w1);
        if (i1 > iw) iw = i1;
        if (w1 > w) w = w1;
    }
    if (with_body) {
        sp->f.body_work(&a, &r, &i1, &w1);
        if (i1 > iw) iw = i1;
        if (w1 > w) w = w1;
    }
    sp->mem = malloc((size_t)w * sizeof(double) + (size_t)(iw + 1) * sizeof(casadi_int));
    if (!sp->mem) return 0;
    sp->w = (double *)sp->mem;
    sp->iw = (casadi_int *)(sp->w + w);
    return 1;
}

/* one kernel call: x (the pair's row) -> out (distance, then its gradient w.r.t. the points) */
static void kernel(int k, const double *x, double *out, Space *sp) {
    const double *arg[1] = {x};
    double *res[1] = {out};
    sp->f.kernel[k](arg, res, sp->iw, sp->w, 0);
}

/* the joint centre that stands for a link's start against a halfspace (eqplan.constraints.clearance.moving_ends) */
static int start_of(int kernel_id, int k) { return kernel_id == SEGMENT_HALFSPACE && k == 0 ? 1 : k; }

/* gq = g[0:3] . J[ka] + g[3:6] . J[kb] (and + (g[6:9] . J[l] + g[9:12] . J[l + 1]) for a pair of links), with
 * J the body model's Jacobian (3K x n, column-major after the 3K centres) */
static void gradient(const double *jac, int count, int n, const double *g, int ka, int kb, int l, double *gq) {
    int rows = 3 * count;
    for (int j = 0; j < n; j++) {
        const double *col = jac + (size_t)j * rows;
        double a = g[0] * col[3 * ka] + g[1] * col[3 * ka + 1] + g[2] * col[3 * ka + 2];
        double b = g[3] * col[3 * kb] + g[4] * col[3 * kb + 1] + g[5] * col[3 * kb + 2];
        gq[j] = a + b;
        if (l >= 0) {
            double c = g[6] * col[3 * l] + g[7] * col[3 * l + 1] + g[8] * col[3 * l + 2];
            double d = g[9] * col[3 * (l + 1)] + g[10] * col[3 * (l + 1) + 1] + g[11] * col[3 * (l + 1) + 2];
            gq[j] += c + d;
        }
    }
}

/* A lower bound of a link's clearance from a box (its parameters p: centre, axes column by column, half
 * sizes): the distance from the link's midpoint m to the box, less `reach` (the link's radius and half
 * length), less BOX_SLACK for round-off.  The bounding sphere of a wide thin plate keeps every link within
 * its half diagonal; this keeps only the links near the plate itself, and it drops only pairs whose
 * clearance is above the threshold (ROWS keeps the pairs below it, MINIMUM the least, LEAST the least up
 * to it: the same answers). */
#define BOX_SLACK 1e-9
static double box_lower(const double *p, const double *m, double reach) {
    double g[3] = {m[0] - p[0], m[1] - p[1], m[2] - p[2]}, out = 0.0;
    for (int i = 0; i < 3; i++) {
        double local = dot3(p + 3 + 3 * i, g);
        double over = fabs(local) - p[12 + i];
        if (over > 0) out += over * over;
    }
    return sqrt(out) - reach - BOX_SLACK;
}

/* what one call collects: the rows (ROWS) or the least pair (LEAST, MINIMUM) */
typedef struct {
    int mode, n, count;
    double within;
    const double *jac;
    double *values, *grads;
    int *ids;
    int rows;
    double best;
} Collect;

/* One pair's clearance from its kernel's output `out` (the distance, then its gradient), as
 * BodyClearance.evaluate: the distance less `inner` (what the pair's offset leaves after the link's own
 * radius) is the core; where a link's axis meets the set (`can_meet`: a sphere, a capsule or a link) the
 * core is 0 and the gradient too; the clearance is the core less `own`, the link's (or the two links')
 * radius.  The gradient's joint centres: ka, kb (and l, l + 1 for a pair of links, l >= 0). */
static void collect(Collect *cl, const double *out, double inner, double own, int can_meet, int ka, int kb, int l,
                    int is_self, int link, int other) {
    double core = out[0] - inner;
    int meet = can_meet && core < 0;
    if (meet) core = 0.0;
    double value = core - own;
    if (cl->mode == ROWS) {
        if (!(value < cl->within)) return;
        double *g = cl->grads + (size_t)cl->rows * cl->n;
        if (meet) {
            memset(g, 0, (size_t)cl->n * sizeof(double));
        } else {
            gradient(cl->jac, cl->count, cl->n, out + 1, ka, kb, l, g);
        }
        cl->values[cl->rows++] = value;
    } else if (value < cl->best) {
        cl->best = value;
        if (cl->ids) cl->ids[0] = is_self, cl->ids[1] = link, cl->ids[2] = other;
    }
}

/* The pairs of one body with joint centres c ((links + 1) x 3) and, for ROWS, their Jacobian jac.
 * ROWS: fills values, grads (rows x n) and returns the row count; LEAST: *least = the least clearance if it
 * is at most `within` (else inf), returns 0; MINIMUM: *least and ids (self, link, other) of the
 * least pair, returns 1 (0: nothing to measure). */
static int clearance(const Scene *s, const double *c, const double *jac, int n, double within, int mode,
                     double *values, double *grads, int *ids, double *least, Space *sp) {
    int L = s->links;
    double r = s->r;
    double half[L], mid[3 * L];
    for (int k = 0; k < L; k++) {
        const double *a = c + 3 * k, *b = a + 3;
        double d[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
        half[k] = 0.5 * sqrt(dot3(d, d));
        for (int i = 0; i < 3; i++) mid[3 * k + i] = 0.5 * (a[i] + b[i]);
    }
    /* the broad phase's threshold: `within`, or the least upper bound of every pair (the exact minimum) */
    double limit = within;
    if (mode == MINIMUM) {
        limit = INFINITY;
        int any = 0;
        for (int g = 0; g < s->groups; g++) {
            int kid = s->kernel[g];
            for (int o = s->start[g]; o < s->start[g + 1]; o++) {
                const double *ob = s->data + (size_t)o * STRIDE;
                const double *centre = ob + PARAMS + 1, *extent = centre + 3;
                for (int k = 0; k < L; k++) {
                    double upper;
                    if (kid == SEGMENT_HALFSPACE) {
                        const double *ha = c + 3 * start_of(kid, k), *b = c + 3 * (k + 1);
                        double m[3] = {0.5 * (ha[0] + b[0]), 0.5 * (ha[1] + b[1]), 0.5 * (ha[2] + b[2])};
                        upper = dot3(m, extent) - dot3(centre, extent) - r;
                    } else {
                        double g3[3] = {mid[3 * k] - centre[0], mid[3 * k + 1] - centre[1], mid[3 * k + 2] - centre[2]};
                        upper = sqrt(dot3(g3, g3)) - (ob[PARAMS] + r);
                    }
                    if (upper < limit) limit = upper;
                    any = 1;
                }
            }
        }
        for (int i = 0; i < s->selfs; i++) {
            int k = s->pairs[2 * i], l = s->pairs[2 * i + 1];
            double g3[3] = {mid[3 * k] - mid[3 * l], mid[3 * k + 1] - mid[3 * l + 1], mid[3 * k + 2] - mid[3 * l + 2]};
            double gap = sqrt(dot3(g3, g3)) - 2 * r;
            if (gap < limit) limit = gap;
            any = 1;
        }
        if (!any) return 0;
    }
    double x[12 + PARAMS], out[13];
    Collect cl = {mode, n, L + 1, within, jac, values, grads, ids, 0, INFINITY};
    for (int g = 0; g < s->groups; g++) {
        int kid = s->kernel[g], width = 6 + KERNEL_PARAMS[kid];
        for (int k = 0; k < L; k++) {
            for (int o = s->start[g]; o < s->start[g + 1]; o++) {
                const double *ob = s->data + (size_t)o * STRIDE;
                const double *centre = ob + PARAMS + 1, *extent = centre + 3;
                double radius = ob[PARAMS];
                int ka = start_of(kid, k);
                const double *a = c + 3 * ka, *b = c + 3 * (k + 1);
                double lower;
                if (kid == SEGMENT_HALFSPACE) {
                    double hd[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
                    double m[3] = {0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2])};
                    lower = dot3(m, extent) - dot3(centre, extent) - r - 0.5 * sqrt(dot3(hd, hd));
                } else {
                    double g3[3] = {mid[3 * k] - centre[0], mid[3 * k + 1] - centre[1], mid[3 * k + 2] - centre[2]};
                    lower = sqrt(dot3(g3, g3)) - (radius + r) - half[k] - extent[0];
                    if (kid == SEGMENT_BOX && lower <= limit) lower = box_lower(ob, mid + 3 * k, radius + r + half[k]);
                }
                if (!(lower <= limit)) continue;
                memcpy(x, a, 3 * sizeof(double));
                memcpy(x + 3, b, 3 * sizeof(double));
                memcpy(x + 6, ob, (size_t)(width - 6) * sizeof(double));
                kernel(kid, x, out, sp);
                collect(&cl, out, (radius + r) - r, r, kid == SEGMENT_SEGMENT, ka, k + 1, -1, 0, k, s->index[o]);
            }
        }
    }
    for (int i = 0; i < s->selfs; i++) {
        int k = s->pairs[2 * i], l = s->pairs[2 * i + 1];
        double g3[3] = {mid[3 * k] - mid[3 * l], mid[3 * k + 1] - mid[3 * l + 1], mid[3 * k + 2] - mid[3 * l + 2]};
        double lower = sqrt(dot3(g3, g3)) - 2 * r - half[k] - half[l];
        if (!(lower <= limit)) continue;
        memcpy(x, c + 3 * k, 6 * sizeof(double));
        memcpy(x + 6, c + 3 * l, 6 * sizeof(double));
        kernel(SEGMENT_SEGMENT, x, out, sp);
        collect(&cl, out, 2 * r - 2 * r, 2 * r, 1, k, k + 1, l, 1, k, l);
    }
    /* LEAST: only a clearance up to `within` is an answer (BodyClearance.along), whatever the broad phase */
    if (least) *least = mode == LEAST && cl.best > within ? INFINITY : cl.best;
    return mode == ROWS ? cl.rows : (mode == MINIMUM ? 1 : 0);
}

/* The clearance of the flat configuration q (n angles), its joint centres from the body model.
 * mode ROWS: values and grads (at most links x obstacles + self pairs rows) of the pairs below `within`,
 * returns their count; LEAST: the least clearance in *least if it is at most `within` (else inf); MINIMUM: the exact
 * least clearance in *least and its pair in ids.  Returns -1 when memory runs out. */
int eq_clearance(void *const *functions, int n, const double *q, const int *si, const double *sd, double within,
                 int mode, double *values, double *grads, int *ids, double *least) {
    Scene s = scene_of(si, sd);
    int count = s.links + 1;
    Space sp;
    if (!space_of(&sp, functions, 1)) return -1;
    double *v = malloc((size_t)3 * count * (1 + n) * sizeof(double));
    if (!v) {
        free(sp.mem);
        return -1;
    }
    const double *arg[1] = {q};
    double *res[1] = {v};
    sp.f.body(arg, res, sp.iw, sp.w, 0);
    int rows = clearance(&s, v, v + 3 * count, n, within, mode, values, grads, ids, least, &sp);
    free(v);
    free(sp.mem);
    return rows;
}

/* LEAST for each of `bodies` bodies of joint centres (bodies x (links + 1) x 3) into least[bodies]
 * (BodyClearance.along).  Returns 0, or -1 when memory runs out. */
int eq_clearance_along(void *const *functions, int bodies, const double *centres, const int *si, const double *sd,
                       double within, double *least) {
    Scene s = scene_of(si, sd);
    Space sp;
    if (!space_of(&sp, functions, 0)) return -1;
    size_t size = (size_t)3 * (s.links + 1);
    for (int i = 0; i < bodies; i++)
        clearance(&s, centres + i * size, NULL, 0, within, LEAST, NULL, NULL, NULL, least + i, &sp);
    free(sp.mem);
    return 0;
}

/* The body model at each of `bodies` flat configurations q (bodies x n): out (bodies x size, size the
 * model's outputs: the joint centres, then their Jacobian column by column), one call of the model per
 * configuration, the same calls as eqplan.kinematics.body.BodyModel's one by one (its library: the same
 * values to the bit).  Returns 0, or -1 when memory runs out. */
int eq_bodies(void *const *functions, int bodies, int n, const double *q, int size, double *out) {
    Space sp;
    if (!space_of(&sp, functions, 1)) return -1;
    for (int i = 0; i < bodies; i++) {
        const double *arg[1] = {q + (size_t)i * n};
        double *res[1] = {out + (size_t)i * size};
        sp.f.body(arg, res, sp.iw, sp.w, 0);
    }
    free(sp.mem);
    return 0;
}

/* Rows through a CasADi-generated map over `columns` columns (the compiled library of a
 * eqplan.constraints.distance.ColumnMap): x (rows x width) -> y (rows x out), the map called on whole
 * chunks of `columns` rows, the last one padded with zeros, as ColumnMap's calls from Python make them
 * (the same library: the same values to the bit).  Returns 0, or -1 when memory runs out. */
int eq_map_rows(void *f, void *f_work, int columns, int width, int out, int rows, const double *x, double *y) {
    Eval eval = (Eval)f;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    ((Work)f_work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
    size_t nin = (size_t)columns * width, nout = (size_t)columns * out;
    double *mem = malloc(((size_t)sz_w + nin + nout) * sizeof(double) + (size_t)(sz_iw + 1) * sizeof(casadi_int) +
                         (size_t)(sz_arg + sz_res + 2) * sizeof(double *));
    if (!mem) return -1;
    double *w = mem, *in = w + sz_w, *res0 = in + nin;
    casadi_int *iw = (casadi_int *)(res0 + nout);
    const double **arg = (const double **)(iw + sz_iw + 1);
    double **res = (double **)(arg + sz_arg + 1);
    for (int start = 0; start < rows; start += columns) {
        int n = rows - start < columns ? rows - start : columns;
        memcpy(in, x + (size_t)start * width, (size_t)n * width * sizeof(double));
        if (n < columns) memset(in + (size_t)n * width, 0, (size_t)(columns - n) * width * sizeof(double));
        arg[0] = in;
        res[0] = res0;
        eval(arg, res, iw, w, 0);
        memcpy(y + (size_t)start * out, res0, (size_t)n * out * sizeof(double));
    }
    free(mem);
    return 0;
}
