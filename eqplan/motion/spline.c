/* The C2 cubic spline of the fastest timing (eqplan/motion/path.py, SplineCurve) in C: its coefficients,
 * its values and derivatives at many points, and its exact largest magnitude.
 *
 * The spline is scipy's CubicSpline with not-a-knot ends (scipy/interpolate/_cubic.py): the slopes s at
 * the knots solve the same tridiagonal system (rows as scipy writes them), here by elimination without
 * pivoting.  The not-a-knot first row (diagonal dx1, next x2 - x0) is eliminated into the second, whose
 * diagonal becomes x2 - x0 >= dx1, and every interior row is diagonally dominant, so no pivot is needed.
 * Three points give the parabola through them, as in scipy; two the straight line.
 *
 * Layout: y (n, dof) row-major; coef (4, n - 1, dof), the highest power first, in x - x_i on piece i
 * (scipy's PPoly layout).
 */
#include <math.h>

/* The coefficients of the not-a-knot spline through y (n >= 2 points, dof coordinates) at the increasing
 * knots x.  work: (3 + dof) n doubles. */
void eq_spline(int n, int dof, const double *x, const double *y, double *coef, double *work) {
    int m = n - 1;
    long stride = (long)m * dof;
    double *diag = work, *upper = work + n, *lower = work + 2 * n;
    double *s = work + 3 * n; /* the slopes at the knots (n, dof) */
    if (n == 2) {
        double h = x[1] - x[0];
        for (int q = 0; q < dof; q++) {
            coef[q] = 0.0, coef[stride + q] = 0.0;
            coef[2 * stride + q] = (y[dof + q] - y[q]) / h;
            coef[3 * stride + q] = y[q];
        }
        return;
    }
    if (n == 3) {
        double h0 = x[1] - x[0], h1 = x[2] - x[1];
        for (int q = 0; q < dof; q++) {
            double m0 = (y[dof + q] - y[q]) / h0, m1 = (y[2 * dof + q] - y[dof + q]) / h1;
            double s1 = (h0 * m1 + h1 * m0) / (h0 + h1), s0 = 2.0 * m0 - s1, s2 = 2.0 * m1 - s1;
            double sl[3] = {s0, s1, s2}, ms[2] = {m0, m1}, hs[2] = {h0, h1};
            for (int i = 0; i < 2; i++) {
                double t = (sl[i] + sl[i + 1] - 2.0 * ms[i]) / hs[i];
                coef[(long)i * dof + q] = t / hs[i];
                coef[stride + (long)i * dof + q] = (ms[i] - sl[i]) / hs[i] - t;
                coef[2 * stride + (long)i * dof + q] = sl[i];
                coef[3 * stride + (long)i * dof + q] = y[(long)i * dof + q];
            }
        }
        return;
    }
    /* the matrix (scipy's rows): row 0: dx1 s0 + (x2 - x0) s1; row i: dx_i s_{i-1} + 2 (dx_{i-1} + dx_i) s_i
     * + dx_{i-1} s_{i+1}; row n-1: (x_{n-1} - x_{n-3}) s_{n-2} + dx_{n-3} s_{n-1} */
    diag[0] = x[2] - x[1], upper[0] = x[2] - x[0], lower[0] = 0.0;
    for (int i = 1; i < n - 1; i++) {
        double a = x[i] - x[i - 1], b = x[i + 1] - x[i];
        lower[i] = b, diag[i] = 2.0 * (a + b), upper[i] = a;
    }
    lower[n - 1] = x[n - 1] - x[n - 3], diag[n - 1] = x[n - 2] - x[n - 3], upper[n - 1] = 0.0;
    /* forward elimination of the matrix, once for every coordinate */
    for (int i = 1; i < n; i++) {
        double f = lower[i] / diag[i - 1];
        lower[i] = f; /* the multiplier, kept for the right-hand sides */
        diag[i] -= f * upper[i - 1];
    }
    for (int q = 0; q < dof; q++) {
        double h0 = x[1] - x[0], h1 = x[2] - x[1], d = x[2] - x[0];
        double m0 = (y[dof + q] - y[q]) / h0, m1 = (y[2 * dof + q] - y[dof + q]) / h1;
        s[q] = ((h0 + 2.0 * d) * h1 * m0 + h0 * h0 * m1) / d;
        for (int i = 1; i < n - 1; i++) {
            double a = x[i] - x[i - 1], b = x[i + 1] - x[i];
            double ma = (y[(long)i * dof + q] - y[(long)(i - 1) * dof + q]) / a;
            double mb = (y[(long)(i + 1) * dof + q] - y[(long)i * dof + q]) / b;
            s[(long)i * dof + q] = 3.0 * (b * ma + a * mb) - lower[i] * s[(long)(i - 1) * dof + q];
        }
        double ha = x[n - 2] - x[n - 3], hb = x[n - 1] - x[n - 2], e = x[n - 1] - x[n - 3];
        double ma = (y[(long)(n - 2) * dof + q] - y[(long)(n - 3) * dof + q]) / ha;
        double mb = (y[(long)(n - 1) * dof + q] - y[(long)(n - 2) * dof + q]) / hb;
        double last = (hb * hb * ma + (2.0 * e + hb) * ha * mb) / e;
        s[(long)(n - 1) * dof + q] = last - lower[n - 1] * s[(long)(n - 2) * dof + q];
        /* back substitution */
        s[(long)(n - 1) * dof + q] /= diag[n - 1];
        for (int i = n - 2; i >= 0; i--)
            s[(long)i * dof + q] = (s[(long)i * dof + q] - upper[i] * s[(long)(i + 1) * dof + q]) / diag[i];
    }
    /* the coefficients from the slopes, as scipy's CubicHermiteSpline computes them */
    for (int i = 0; i < m; i++) {
        double h = x[i + 1] - x[i];
        for (int q = 0; q < dof; q++) {
            double s0 = s[(long)i * dof + q], s1 = s[(long)(i + 1) * dof + q];
            double slope = (y[(long)(i + 1) * dof + q] - y[(long)i * dof + q]) / h;
            double t = (s0 + s1 - 2.0 * slope) / h;
            coef[(long)i * dof + q] = t / h;
            coef[stride + (long)i * dof + q] = (slope - s0) / h - t;
            coef[2 * stride + (long)i * dof + q] = s0;
            coef[3 * stride + (long)i * dof + q] = y[(long)i * dof + q];
        }
    }
}

/* The index i of the interval [v[i], v[i+1]) of the increasing v (len) that holds t, clipped to 0..len-2
 * (numpy's clip(searchsorted(v, t, "right") - 1, 0, len - 2)); the interval guess (or the next one) is
 * tried first, so that increasing points cost a comparison or two each. */
int eq_interval(const double *v, int len, double t, int guess) {
    for (int g = guess; g <= guess + 1 && g <= len - 2; g++)
        if ((g == 0 || v[g] <= t) && (g == len - 2 || t < v[g + 1])) return g;
    int lo = 0, hi = len; /* the first index with v[index] > t lies in [lo, hi] */
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (v[mid] > t)
            hi = mid;
        else
            lo = mid + 1;
    }
    int i = lo - 1;
    return i < 0 ? 0 : (i > len - 2 ? len - 2 : i);
}

/* The piecewise cubic (m pieces at knots x, coef (4, m, dof)) or its derivative of the given order (0 to 3)
 * at the points pts (count): out (count, dof).  Outside the knots the end pieces extend, as scipy's PPoly
 * does. */
void eq_spline_at(int count, const double *pts, int m, int dof, const double *x, const double *coef, int order,
                  double *out) {
    long stride = (long)m * dof;
    int j = 0;
    for (int k = 0; k < count; k++) {
        j = eq_interval(x, m + 1, pts[k], j);
        double t = pts[k] - x[j];
        const double *c3 = coef + (long)j * dof, *c2 = c3 + stride, *c1 = c2 + stride, *c0 = c1 + stride;
        double *o = out + (long)k * dof;
        for (int q = 0; q < dof; q++) {
            if (order == 0)
                o[q] = ((c3[q] * t + c2[q]) * t + c1[q]) * t + c0[q];
            else if (order == 1)
                o[q] = (3.0 * c3[q] * t + 2.0 * c2[q]) * t + c1[q];
            else if (order == 2)
                o[q] = 6.0 * c3[q] * t + 2.0 * c2[q];
            else if (order == 3)
                o[q] = 6.0 * c3[q];
            else
                o[q] = 0.0;
        }
    }
}

static double cubic(const double *c3, const double *c2, const double *c1, const double *c0, int q, double t) {
    return ((c3[q] * t + c2[q]) * t + c1[q]) * t + c0[q];
}

/* The exact largest |y| of the piecewise cubic over its knots and coordinates: on each piece at its ends or
 * where its derivative 3 c3 t^2 + 2 c2 t + c1 (a quadratic, or a linear function when c3 = 0) vanishes
 * inside it, its roots from the form without cancellation (Numerical Recipes 5.6). */
double eq_spline_largest(int m, int dof, const double *x, const double *coef) {
    long stride = (long)m * dof;
    double top = 0.0;
    for (int j = 0; j < m; j++) {
        double h = x[j + 1] - x[j];
        const double *c3 = coef + (long)j * dof, *c2 = c3 + stride, *c1 = c2 + stride, *c0 = c1 + stride;
        for (int q = 0; q < dof; q++) {
            double v = fmax(fabs(c0[q]), fabs(cubic(c3, c2, c1, c0, q, h)));
            double qa = 3.0 * c3[q], qb = 2.0 * c2[q], qc = c1[q];
            double roots[2];
            int k = 0;
            if (qa != 0.0) {
                double disc = qb * qb - 4.0 * qa * qc;
                if (disc >= 0.0) { /* the stable pair (no cancellation when qa is tiny, as on a parabola) */
                    double w = -0.5 * (qb + copysign(sqrt(disc), qb));
                    roots[k++] = w / qa;
                    if (w != 0.0) roots[k++] = qc / w;
                }
            } else if (qb != 0.0) {
                roots[k++] = -qc / qb;
            }
            for (int i = 0; i < k; i++)
                if (roots[i] > 0.0 && roots[i] < h) v = fmax(v, fabs(cubic(c3, c2, c1, c0, q, roots[i])));
            if (v > top) top = v;
        }
    }
    return top;
}
