/* Compiled kernels of fpm-petsc; see fpm_kernels.h for what each computes. */
#include "fpm_kernels.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

void fpm_free(void *p) { free(p); }

/* ---------------------------------------------------------------- cell list */

typedef struct {
    int dim;
    double lo[3], cell;
    int64_t ncell[3];
    int64_t *start; /* start[c] .. start[c+1]: points of cell c in `order` */
    int64_t *order;
    double *sorted; /* the points' coordinates in `order`, so that a cell's scan is contiguous */
} CellList;

static int64_t cell_coord(const CellList *g, int a, double x) {
    int64_t c = (int64_t)floor((x - g->lo[a]) / g->cell);
    if (c < 0) return 0;
    if (c >= g->ncell[a]) return g->ncell[a] - 1;
    return c;
}

static int64_t cell_of(const CellList *g, const double *p) {
    int64_t c = 0;
    for (int a = g->dim - 1; a >= 0; --a) c = c * g->ncell[a] + cell_coord(g, a, p[a]);
    return c;
}

static int cells_build(CellList *g, int dim, int64_t n, const double *pts, double radius) {
    double hi[3];
    g->dim = dim;
    for (int a = 0; a < dim; ++a) { g->lo[a] = 0.0; hi[a] = 0.0; }
    for (int64_t i = 0; i < n; ++i)
        for (int a = 0; a < dim; ++a) {
            double v = pts[i * dim + a];
            if (i == 0 || v < g->lo[a]) g->lo[a] = v;
            if (i == 0 || v > hi[a]) hi[a] = v;
        }
    /* Cells of at least `radius`; coarser where a sparse cloud would need too many cells. */
    g->cell = radius > 0 ? radius : 1.0;
    for (;;) {
        double total = 1.0;
        for (int a = 0; a < dim; ++a) {
            g->ncell[a] = (int64_t)floor((hi[a] - g->lo[a]) / g->cell) + 1;
            total *= (double)g->ncell[a];
        }
        if (total <= 4.0 * (double)n + 1024.0) break;
        g->cell *= 2.0;
    }
    int64_t ncells = 1;
    for (int a = 0; a < dim; ++a) ncells *= g->ncell[a];
    g->start = calloc((size_t)ncells + 1, sizeof(int64_t));
    g->order = malloc((size_t)(n > 0 ? n : 1) * sizeof(int64_t));
    int64_t *cellid = malloc((size_t)(n > 0 ? n : 1) * sizeof(int64_t));
    if (!g->start || !g->order || !cellid) {
        free(g->start); free(g->order); free(cellid);
        return FPM_ERR_NOMEM;
    }
    for (int64_t i = 0; i < n; ++i) {
        cellid[i] = cell_of(g, pts + i * dim);
        g->start[cellid[i] + 1]++;
    }
    for (int64_t c = 0; c < ncells; ++c) g->start[c + 1] += g->start[c];
    int64_t *fill = malloc((size_t)ncells * sizeof(int64_t));
    if (!fill) { free(g->start); free(g->order); free(cellid); return FPM_ERR_NOMEM; }
    memcpy(fill, g->start, (size_t)ncells * sizeof(int64_t));
    for (int64_t i = 0; i < n; ++i) g->order[fill[cellid[i]]++] = i;
    free(fill);
    free(cellid);
    g->sorted = malloc((size_t)(n > 0 ? n : 1) * (size_t)dim * sizeof(double));
    if (!g->sorted) { free(g->start); free(g->order); return FPM_ERR_NOMEM; }
    for (int64_t s = 0; s < n; ++s)
        for (int a = 0; a < dim; ++a) g->sorted[s * dim + a] = pts[g->order[s] * dim + a];
    return FPM_OK;
}

static void cells_free(CellList *g) { free(g->start); free(g->order); free(g->sorted); }

/* Appends to *idx (capacity *cap, length *len) the points within radius of q (but `self`),
 * cell by cell and within a cell in the order of their indices. Branch-free: each candidate is
 * written and kept by its test (with random positions the branch on the distance was
 * mispredicted: 0.33 against 0.21 us a row on a jittered lattice, scripts/bench_kernels.py). */
static int scan_cells(const CellList *g, const double *q, double radius, int64_t self,
                      fpm_index **idx, int64_t *len, int64_t *cap) {
    int dim = g->dim;
    int64_t c0[3] = {0, 0, 0}, c1[3] = {0, 0, 0};
    /* A small margin, so that a point at exactly `radius` is never missed because its cell
     * index rounded the other way than the query's range did. */
    const double reach = radius + 1e-9 * g->cell;
    for (int a = 0; a < dim; ++a) {
        c0[a] = cell_coord(g, a, q[a] - reach);
        c1[a] = cell_coord(g, a, q[a] + reach);
    }
    const double r2 = radius * radius;
    for (int64_t cz = c0[2]; cz <= c1[2]; ++cz)
        for (int64_t cy = c0[1]; cy <= c1[1]; ++cy) {
            /* the cells cx = c0[0] .. c1[0] of a row are consecutive in `order` */
            const int64_t row = g->ncell[0] * (cy + (dim > 1 ? g->ncell[1] : 1) * cz);
            const int64_t first = g->start[row + c0[0]], last = g->start[row + c1[0] + 1];
            if (*len + (last - first) > *cap) {
                int64_t ncap = 2 * *cap + (last - first) + 64;
                fpm_index *grown = realloc(*idx, (size_t)ncap * sizeof(fpm_index));
                if (!grown) return FPM_ERR_NOMEM;
                *idx = grown;
                *cap = ncap;
            }
            fpm_index *out = *idx;
            int64_t n = *len;
            if (dim == 2) {
                const double qx = q[0], qy = q[1];
                for (int64_t s = first; s < last; ++s) {
                    const double dx = g->sorted[2 * s] - qx, dy = g->sorted[2 * s + 1] - qy;
                    const int64_t j = g->order[s];
                    out[n] = (fpm_index)j;
                    n += !(dx * dx + dy * dy > r2) & (j != self);
                }
            } else {
                for (int64_t s = first; s < last; ++s) {
                    double d2 = 0.0;
                    for (int a = 0; a < dim; ++a) {
                        const double d = g->sorted[s * dim + a] - q[a];
                        d2 += d * d;
                    }
                    const int64_t j = g->order[s];
                    out[n] = (fpm_index)j;
                    n += !(d2 > r2) & (j != self);
                }
            }
            *len = n;
        }
    return FPM_OK;
}

static int neighbours_impl(int dim, int64_t n_points, const double *points, int64_t n_query,
                           const double *query, int exclude_self, double radius, int64_t *ptr,
                           fpm_index **idx) {
    if (dim < 1 || dim > 3) return FPM_ERR_DIM;
    CellList g;
    int err = cells_build(&g, dim, n_points, points, radius);
    if (err) return err;
    int64_t len = 0, cap = 32 * (n_query > 0 ? n_query : 1);
    *idx = malloc((size_t)cap * sizeof(fpm_index));
    if (!*idx) { cells_free(&g); return FPM_ERR_NOMEM; }
    ptr[0] = 0;
    for (int64_t i = 0; i < n_query; ++i) {
        if (n_points > 0) {
            err = scan_cells(&g, query + i * dim, radius, exclude_self ? i : -1, idx, &len,
                             &cap);
            if (err) { free(*idx); *idx = NULL; cells_free(&g); return err; }
        }
        ptr[i + 1] = len;
    }
    cells_free(&g);
    return FPM_OK;
}

int fpm_neighbours(int dim, int64_t n_points, const double *points, int64_t n_query,
                   double radius, int64_t *ptr, fpm_index **idx) {
    return neighbours_impl(dim, n_points, points, n_query, points, 1, radius, ptr, idx);
}

int fpm_neighbours_of(int dim, int64_t n_points, const double *points, int64_t n_query,
                      const double *query, double radius, int64_t *ptr, fpm_index **idx) {
    return neighbours_impl(dim, n_points, points, n_query, query, 0, radius, ptr, idx);
}

/* ------------------------------------------------------------ small algebra */

/* Eigen-decomposition of the symmetric n x n matrix a (destroyed) by cyclic Jacobi rotations:
 * eigenvalues in ev, eigenvectors in the columns of v. */
static void sym_eig(int n, double *a, double *ev, double *v) {
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) v[i * n + j] = (i == j);
    for (int sweep = 0; sweep < 50; ++sweep) {
        double off = 0.0, diag = 0.0;
        for (int i = 0; i < n; ++i) {
            diag += a[i * n + i] * a[i * n + i];
            for (int j = i + 1; j < n; ++j) off += a[i * n + j] * a[i * n + j];
        }
        if (off <= 1e-28 * diag || off == 0.0) break;
        for (int p = 0; p < n; ++p)
            for (int q = p + 1; q < n; ++q) {
                double apq = a[p * n + q];
                if (apq == 0.0) continue;
                double theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < n; ++k) {
                    double akp = a[k * n + p], akq = a[k * n + q];
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for (int k = 0; k < n; ++k) {
                    double apk = a[p * n + k], aqk = a[q * n + k];
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for (int k = 0; k < n; ++k) {
                    double vkp = v[k * n + p], vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
    }
    for (int i = 0; i < n; ++i) ev[i] = a[i * n + i];
}

/* Pseudo-inverse of the symmetric n x n matrix a (destroyed) into inv; eigenvalues below
 * rel * max eigenvalue are dropped. Returns the smallest eigenvalue. */
static double sym_pinv(int n, double *a, double *inv, double rel) {
    double ev[FPM_MAX_UNKNOWNS], v[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
    sym_eig(n, a, ev, v);
    double emax = 0.0, emin = ev[0];
    for (int i = 0; i < n; ++i) {
        if (ev[i] > emax) emax = ev[i];
        if (ev[i] < emin) emin = ev[i];
    }
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            double s = 0.0;
            for (int k = 0; k < n; ++k)
                if (ev[k] > rel * emax) s += v[i * n + k] * v[j * n + k] / ev[k];
            inv[i * n + j] = s;
        }
    return emin;
}

/* The symmetric n x n matrix a (destroyed) reduced to a tridiagonal T = Q^T A Q by Householder
 * reflections: diagonal d, off-diagonal e (e[k] between k and k + 1; e[n - 1] = 0). */
static void tridiagonalise(int n, double *a, double *d, double *e) {
    for (int k = 0; k < n - 2; ++k) { /* zero column k below the sub-diagonal */
        double s2 = 0.0;
        for (int i = k + 1; i < n; ++i) s2 += a[i * n + k] * a[i * n + k];
        const double x0 = a[(k + 1) * n + k];
        d[k] = a[k * n + k];
        if (s2 - x0 * x0 <= 0.0) { e[k] = x0; continue; } /* already tridiagonal here */
        const double alpha = -copysign(sqrt(s2), x0);
        e[k] = alpha;
        /* H = I - beta v v^T with v = x - alpha e_1; H B H = B - q v^T - v q^T with
         * p = beta B v, q = p - (beta / 2) (v . p) v, on the trailing block B. */
        double v[FPM_MAX_UNKNOWNS], p[FPM_MAX_UNKNOWNS];
        for (int i = k + 1; i < n; ++i) v[i] = a[i * n + k];
        v[k + 1] -= alpha;
        const double beta = 1.0 / (s2 - x0 * alpha);
        double vp = 0.0;
        for (int i = k + 1; i < n; ++i) {
            double acc = 0.0;
            for (int j = k + 1; j < n; ++j) acc += a[i * n + j] * v[j];
            p[i] = beta * acc;
            vp += v[i] * p[i];
        }
        for (int i = k + 1; i < n; ++i) p[i] -= 0.5 * beta * vp * v[i];
        for (int i = k + 1; i < n; ++i)
            for (int j = k + 1; j < n; ++j) a[i * n + j] -= p[i] * v[j] + v[i] * p[j];
    }
    if (n >= 2) {
        d[n - 2] = a[(n - 2) * n + n - 2];
        e[n - 2] = a[(n - 1) * n + n - 2];
    }
    d[n - 1] = a[(n - 1) * n + n - 1];
    e[n - 1] = 0.0;
}

/* p / p' at lam for p(lam) = det(T - lam I) of the tridiagonal (d, squared off-diagonal e2),
 * by the three-term recurrence p_k = (d_k - lam) p_{k-1} - e2_{k-1} p_{k-2} and its derivative. */
static double newton_ratio(int n, const double *d, const double *e2, double lam) {
    double p_prev = 1.0, p = d[0] - lam, q_prev = 0.0, q = -1.0;
    for (int k = 1; k < n; ++k) {
        const double t = d[k] - lam;
        const double p_next = t * p - e2[k - 1] * p_prev;
        const double q_next = t * q - p - e2[k - 1] * q_prev;
        p_prev = p; p = p_next;
        q_prev = q; q = q_next;
    }
    return p / q;
}

/* The eigenvalue of T nearest to `start`, a point beyond all of them (below them for
 * direction +1, above for -1): Newton's iteration, monotone from there since every root of p
 * is real; stops where a step is below round-off of `scale` or no longer moves that way. */
static double outer_eigenvalue(int n, const double *d, const double *e2, double start,
                               double direction, double scale) {
    double lam = start;
    for (int iter = 0; iter < 200; ++iter) {
        const double step = newton_ratio(n, d, e2, lam);
        const double next = lam - step;
        if (!((next - lam) * direction > 0.0)) break; /* also NaN */
        lam = next;
        if (fabs(step) <= 1e-16 * scale) break;
    }
    return lam;
}

/* Cholesky factor L (lower triangle of a, in place; 1 / L_jj in inv_diag) of the symmetric
 * positive definite n x n matrix a; returns 0, or -1 where a is not numerically positive
 * definite. */
static int cholesky(int n, double *a, double *inv_diag) {
    for (int j = 0; j < n; ++j) {
        double djj = a[j * n + j];
        for (int k = 0; k < j; ++k) djj -= a[j * n + k] * a[j * n + k];
        if (!(djj > 1e-13 * fabs(a[j * n + j]) && djj > 0.0)) return -1;
        const double ljj = sqrt(djj), inv = 1.0 / ljj;
        a[j * n + j] = ljj;
        inv_diag[j] = inv;
        for (int i = j + 1; i < n; ++i) {
            double s = a[i * n + j];
            for (int k = 0; k < j; ++k) s -= a[i * n + k] * a[j * n + k];
            a[i * n + j] = s * inv;
        }
    }
    return 0;
}

/* Solves L L^T z = b in place for the n_rhs right-hand sides b[r][.] (rows of
 * FPM_MAX_UNKNOWNS), L and inv_diag from cholesky; the sides advance together. */
static void cholesky_solve(int n, const double *l, const double *inv_diag, int n_rhs,
                           double (*b)[FPM_MAX_UNKNOWNS]) {
    for (int i = 0; i < n; ++i)
        for (int r = 0; r < n_rhs; ++r) {
            double s = b[r][i];
            for (int k = 0; k < i; ++k) s -= l[i * n + k] * b[r][k];
            b[r][i] = s * inv_diag[i];
        }
    for (int i = n - 1; i >= 0; --i)
        for (int r = 0; r < n_rhs; ++r) {
            double s = b[r][i];
            for (int k = i + 1; k < n; ++k) s -= l[k * n + i] * b[r][k];
            b[r][i] = s * inv_diag[i];
        }
}

/* Monomials of the scaled offset d: 2D dx, dy, dx^2/2, dx dy, dy^2/2; 3D the 9 analogues
 * (first derivatives, then xx, xy, xz, yy, yz, zz with 1/2 on the squares). */
static int monomials(int dim, const double *d, double *m) {
    if (dim == 2) {
        m[0] = d[0]; m[1] = d[1];
        m[2] = 0.5 * d[0] * d[0]; m[3] = d[0] * d[1]; m[4] = 0.5 * d[1] * d[1];
        return 5;
    }
    m[0] = d[0]; m[1] = d[1]; m[2] = d[2];
    m[3] = 0.5 * d[0] * d[0]; m[4] = d[0] * d[1]; m[5] = d[0] * d[2];
    m[6] = 0.5 * d[1] * d[1]; m[7] = d[1] * d[2]; m[8] = 0.5 * d[2] * d[2];
    return 9;
}

/* The scaled offset d = (x_j - x_i) / h of neighbour j seen from row i. */
static void offset(int dim, const double *x, int64_t i, int64_t j, double inv_h, double *d) {
    for (int a = 0; a < dim; ++a) d[a] = (x[j * dim + a] - x[i * dim + a]) * inv_h;
}

/* The scaled offset and the Gaussian weight w = exp(-alpha r^2/h^2) (0 beyond h). */
static double offset_weight(int dim, const double *x, int64_t i, int64_t j, double inv_h,
                            double alpha, double *d) {
    offset(dim, x, i, j, inv_h, d);
    double r2 = 0.0;
    for (int a = 0; a < dim; ++a) r2 += d[a] * d[a];
    return r2 <= 1.0 ? exp(-alpha * r2) : 0.0;
}

void fpm_neighbour_weights(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                           const fpm_index *idx, double h, double alpha, double *w) {
    const double inv_h = 1.0 / h;
    for (int64_t i = 0; i < n_rows; ++i)
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) {
            double d[3];
            w[k] = offset_weight(dim, x, i, idx[k], inv_h, alpha, d);
        }
}

/* Per-row scratch: the monomials of a row's neighbours and the monomials times the weights,
 * by column (monomial p of neighbour k at [p * cap + k]), so that the moment sums and the
 * output coefficients are dot products and updates over contiguous k. */
typedef struct {
    int64_t cap;
    double *m, *wm;
} Scratch;

static int scratch_reserve(Scratch *s, int64_t nk) {
    if (nk <= s->cap) return FPM_OK;
    const int64_t cap = 2 * nk + 16;
    const size_t columns = (size_t)(cap * FPM_MAX_UNKNOWNS) * sizeof(double);
    free(s->m); free(s->wm);
    s->m = malloc(columns);
    s->wm = malloc(columns);
    s->cap = s->m && s->wm ? cap : 0;
    return s->cap ? FPM_OK : FPM_ERR_NOMEM;
}

static void scratch_free(Scratch *s) { free(s->m); free(s->wm); }

/* ------------------------------------------------------------- WLS stencils */

#if defined(__GNUC__)
#define FPM_INLINE static inline __attribute__((always_inline))
#else
#define FPM_INLINE static inline
#endif

/* The moment matrix a = sum_k w_k m_k m_k^T of row i (full, symmetric; nu x nu), with m_k the
 * monomials of neighbour k's scaled offset, after a leading 1 where `value` is set (the fitted
 * value as an unknown); the monomials and weighted monomials kept in s. The weights are
 * `given` (the row's entries of fpm_neighbour_weights) or computed. Returns sum_k w_k.
 * Inlined with constant sizes, so that the accumulation stays in registers. */
FPM_INLINE double accumulate_moments(const int dim, const int nu, const int value,
                                     const double *x, int64_t i, const fpm_index *nbrs,
                                     const double *given, int64_t nk, double inv_h,
                                     double alpha, Scratch *s, double *a) {
    const int64_t cap = s->cap;
    double wsum = 0.0;
    double acc[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS] = {0}; /* the upper triangle, by rows */
    for (int64_t k = 0; k < nk; ++k) {
        double d[3], m[FPM_MAX_UNKNOWNS];
        double w;
        if (given) { offset(dim, x, i, nbrs[k], inv_h, d); w = given[k]; }
        else w = offset_weight(dim, x, i, nbrs[k], inv_h, alpha, d);
        m[0] = 1.0;
        monomials(dim, d, m + value);
        for (int p = 0, t = 0; p < nu; ++p) {
            const double wmp = w * m[p];
            s->m[p * cap + k] = m[p];
            s->wm[p * cap + k] = wmp;
            for (int q = p; q < nu; ++q, ++t) acc[t] += wmp * m[q];
        }
        wsum += w;
    }
    for (int p = 0, t = 0; p < nu; ++p)
        for (int q = p; q < nu; ++q, ++t) a[p * nu + q] = a[q * nu + p] = acc[t];
    return wsum;
}

/* The moment matrix of the derivative fit (no value unknown), normalised by sum_k w_k (where
 * that is not 0); returns sum_k w_k. */
static double moment_matrix(int dim, int nm, const double *x, int64_t i, const fpm_index *nbrs,
                            const double *given, int64_t nk, double inv_h, double alpha,
                            Scratch *s, double *a) {
    const double wsum = dim == 2
        ? accumulate_moments(2, 5, 0, x, i, nbrs, given, nk, inv_h, alpha, s, a)
        : accumulate_moments(3, 9, 0, x, i, nbrs, given, nk, inv_h, alpha, s, a);
    if (wsum > 0.0)
        for (int p = 0; p < nm * nm; ++p) a[p] /= wsum;
    return wsum;
}

/* Smallest and largest eigenvalues of the symmetric positive semi-definite nm x nm matrix a
 * (kept): on its tridiagonal form, Newton's iteration from just below 0 (round-off may put the
 * smallest a little below) and from the Gershgorin bound above. Ten-odd short recurrences
 * against the Givens sweeps of a QL iteration for every eigenvalue. */
static void eigen_range(int nm, const double *a, double *emin, double *emax) {
    double work[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS], d[FPM_MAX_UNKNOWNS], e[FPM_MAX_UNKNOWNS];
    double e2[FPM_MAX_UNKNOWNS];
    memcpy(work, a, sizeof(double) * (size_t)(nm * nm));
    tridiagonalise(nm, work, d, e);
    double lower = 0.0, upper = 0.0; /* the Gershgorin bounds, and 0 */
    for (int k = 0; k < nm; ++k) {
        e2[k] = e[k] * e[k];
        const double radius = fabs(e[k]) + (k > 0 ? fabs(e[k - 1]) : 0.0);
        if (d[k] + radius > upper) upper = d[k] + radius;
        if (d[k] - radius < lower) lower = d[k] - radius;
    }
    if (!(upper > 0.0)) { *emin = *emax = 0.0; return; }
    *emax = outer_eigenvalue(nm, d, e2, upper * (1.0 + 1e-12), -1.0, upper);
    *emin = outer_eigenvalue(nm, d, e2, fmax(lower, -1e-12 * upper), 1.0, upper);
}

/* 1 where the smallest eigenvalue of the symmetric nm x nm matrix a is known to exceed cap,
 * cap being at least 1e-12 of its trace (so of its largest eigenvalue too): a - cap I is
 * positive definite (a Cholesky factorisation of it, a fifth of eigen_range's cost). 0 where
 * that is not known: eigen_range decides. */
static int known_above(int nm, const double *a, double cap) {
    double trace = 0.0;
    for (int p = 0; p < nm; ++p) trace += a[p * nm + p];
    if (!(cap > 1e-12 * trace)) return 0; /* also an infinite cap */
    double l[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS], inv_diag[FPM_MAX_UNKNOWNS];
    memcpy(l, a, sizeof(double) * (size_t)(nm * nm));
    for (int p = 0; p < nm; ++p) l[p * nm + p] -= cap;
    return cholesky(nm, l, inv_diag) == 0;
}

int fpm_wls_derivatives(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                        const fpm_index *idx, const double *weights, double h, double alpha,
                        double eig_floor, double eig_cap, int all_second, double *const *data,
                        double *min_eig) {
    if (dim != 2 && dim != 3) return FPM_ERR_DIM;
    const int nm = dim == 2 ? 5 : 9;
    const int n_ops = all_second ? nm : dim + 1;
    const double inv_h = 1.0 / h, inv_h2 = inv_h * inv_h;
    /* Output operator o combines the fitted unknowns with the weights op[o][.]. */
    double op[FPM_MAX_UNKNOWNS][FPM_MAX_UNKNOWNS] = {{0}};
    for (int o = 0; o < n_ops; ++o) {
        if (o < dim) op[o][o] = inv_h;
        else if (all_second) op[o][o] = inv_h2;
    }
    if (!all_second) { /* the Laplacian: the trace of the Hessian */
        if (dim == 2) { op[dim][2] = inv_h2; op[dim][4] = inv_h2; }
        else { op[dim][3] = inv_h2; op[dim][6] = inv_h2; op[dim][8] = inv_h2; }
    }
    Scratch s = {0, NULL, NULL};
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t k0 = ptr[i], nk = ptr[i + 1] - ptr[i];
        if (scratch_reserve(&s, nk)) return FPM_ERR_NOMEM;
        double a[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
        const double wsum = moment_matrix(dim, nm, x, i, idx + k0, weights ? weights + k0 : NULL,
                                          nk, inv_h, alpha, &s, a);
        double emin = 0.0, emax = 0.0;
        int definite = 0; /* emin above 1e-12 emax: the Cholesky path */
        if (wsum > 0.0 && eig_cap > eig_floor && known_above(nm, a, eig_cap)) {
            emin = eig_cap;
            definite = 1;
        } else if (wsum > 0.0) {
            eigen_range(nm, a, &emin, &emax);
            definite = emin > 1e-12 * emax;
        }
        min_eig[i] = emin;
        /* g[o][.] = op[o] A^{-1} / sum w: the row that turns sum_k w_k m_k (f_k - f_i) into
         * operator o. A^{-1} op[o]^T by Cholesky where A is well conditioned (A symmetric),
         * by the pseudo-inverse (eigenvalues below 1e-14 of the largest dropped) otherwise. */
        double g[FPM_MAX_UNKNOWNS][FPM_MAX_UNKNOWNS] = {{0}};
        if (wsum > 0.0 && emin > eig_floor) {
            double l[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
            memcpy(l, a, sizeof(double) * (size_t)(nm * nm));
            double inv_diag[FPM_MAX_UNKNOWNS];
            if (definite && cholesky(nm, l, inv_diag) == 0) {
                const double inv_wsum = 1.0 / wsum;
                for (int o = 0; o < n_ops; ++o)
                    for (int q = 0; q < nm; ++q) g[o][q] = op[o][q] * inv_wsum;
                cholesky_solve(nm, l, inv_diag, n_ops, g);
            } else { /* a, not l: a failed Cholesky leaves l half factorised */
                double inv[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
                sym_pinv(nm, a, inv, 1e-14);
                for (int o = 0; o < n_ops; ++o)
                    for (int q = 0; q < nm; ++q) {
                        double acc = 0.0;
                        for (int p = 0; p < nm; ++p) acc += op[o][p] * inv[p * nm + q];
                        g[o][q] = acc / wsum;
                    }
            }
        }
        /* c_ik = w_k g[o] . m_k for each operator o; the diagonal -sum_k c_ik. */
        for (int o = 0; o < n_ops; ++o) {
            double *c = data[o] + k0 + i, diag = 0.0;
            for (int64_t k = 0; k < nk; ++k) c[k] = 0.0;
            for (int q = 0; q < nm; ++q) {
                const double gq = g[o][q], *wm = s.wm + q * s.cap;
                for (int64_t k = 0; k < nk; ++k) c[k] += gq * wm[k];
            }
            for (int64_t k = 0; k < nk; ++k) diag -= c[k];
            data[o][ptr[i + 1] + i] = diag;
        }
    }
    scratch_free(&s);
    return FPM_OK;
}

int fpm_wls_quality(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                    const fpm_index *idx, const double *weights, double h, double alpha,
                    double eig_cap, double *min_eig) {
    if (dim != 2 && dim != 3) return FPM_ERR_DIM;
    const int nm = dim == 2 ? 5 : 9;
    Scratch s = {0, NULL, NULL};
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t nk = ptr[i + 1] - ptr[i];
        if (scratch_reserve(&s, nk)) return FPM_ERR_NOMEM;
        double a[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS], emax = 0.0;
        min_eig[i] = 0.0;
        if (moment_matrix(dim, nm, x, i, idx + ptr[i], weights ? weights + ptr[i] : NULL, nk,
                          1.0 / h, alpha, &s, a) > 0.0) {
            if (known_above(nm, a, eig_cap)) min_eig[i] = eig_cap;
            else eigen_range(nm, a, &min_eig[i], &emax);
        }
    }
    scratch_free(&s);
    return FPM_OK;
}

void fpm_count_marked(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                      const uint8_t *marked, int64_t *count) {
    for (int64_t i = 0; i < n_rows; ++i) {
        int64_t c = 0;
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) c += marked[idx[k]] != 0;
        count[i] = c;
    }
}

void fpm_marked_range(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                      const uint8_t *marked, const double *values, double *lo, double *hi) {
    for (int64_t i = 0; i < n_rows; ++i) {
        double a = values[i], b = values[i];
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) {
            if (!marked[idx[k]]) continue;
            const double f = values[idx[k]];
            if (f < a) a = f;
            if (f > b) b = f;
        }
        lo[i] = a;
        hi[i] = b;
    }
}

void fpm_operator_pattern(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                          int32_t *cols) {
    for (int64_t i = 0; i < n_rows; ++i) {
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) cols[k + i] = (int32_t)idx[k];
        cols[ptr[i + 1] + i] = (int32_t)i;
    }
}

int64_t fpm_keep_entries(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                         const uint8_t *keep, int by_column, int64_t *out_ptr,
                         fpm_index *out_idx) {
    int64_t n = 0;
    out_ptr[0] = 0;
    for (int64_t i = 0; i < n_rows; ++i) {
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) {
            out_idx[n] = idx[k];
            n += (by_column ? keep[idx[k]] : keep[k]) != 0;
        }
        out_ptr[i + 1] = n;
    }
    return n;
}

void fpm_row_of(int64_t n_rows, const int64_t *ptr, int32_t *rows) {
    for (int64_t i = 0; i < n_rows; ++i)
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) rows[k] = (int32_t)i;
}

int fpm_wls_poisson(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                    const fpm_index *idx, const double *weights, double h, double alpha,
                    const double *normal, const int8_t *row_kind, double *coef, double *c_lap,
                    double *c_neu, double *c_abs) {
    if (dim != 2 && dim != 3) return FPM_ERR_DIM;
    const int nu = dim == 2 ? 6 : 10; /* value + derivatives */
    const double inv_h = 1.0 / h;
    Scratch s = {0, NULL, NULL};
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t k0 = ptr[i], nk = ptr[i + 1] - ptr[i];
        c_lap[i] = 0.0;
        c_neu[i] = 0.0;
        c_abs[i] = 0.0;
        if (row_kind[i] == 2) {
            for (int64_t k = 0; k < nk; ++k) coef[k0 + k] = 0.0;
            continue;
        }
        if (scratch_reserve(&s, nk)) return FPM_ERR_NOMEM;
        double a[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
        double inv[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
        const double *given = weights ? weights + k0 : NULL;
        if (dim == 2) accumulate_moments(2, 6, 1, x, i, idx + k0, given, nk, inv_h, alpha, &s, a);
        else accumulate_moments(3, 10, 1, x, i, idx + k0, given, nk, inv_h, alpha, &s, a);
        /* Laplacian row: the second-derivative unknowns on the diagonal of the Hessian. */
        double lap[FPM_MAX_UNKNOWNS] = {0};
        if (row_kind[i] == 3) { /* a plain fit: no constraint row */ }
        else if (dim == 2) { lap[3] = 1.0; lap[5] = 1.0; }
        else { lap[4] = 1.0; lap[7] = 1.0; lap[9] = 1.0; }
        double neu[FPM_MAX_UNKNOWNS] = {0};
        if (row_kind[i] == 1)
            for (int c = 0; c < dim; ++c) neu[1 + c] = normal[i * dim + c];
        for (int p = 0; p < nu; ++p)
            for (int q = p; q < nu; ++q) a[p * nu + q] += lap[p] * lap[q] + neu[p] * neu[q];
        for (int p = 0; p < nu; ++p)
            for (int q = 0; q < p; ++q) a[p * nu + q] = a[q * nu + p];
        /* Only the fitted centre value is needed: row 0 of A^{-1}, i.e. A z = e_0 (A is
         * symmetric). Cholesky where A is safely definite, the pseudo-inverse otherwise. */
        double copy[FPM_MAX_UNKNOWNS * FPM_MAX_UNKNOWNS];
        memcpy(copy, a, sizeof(double) * (size_t)(nu * nu));
        double z[1][FPM_MAX_UNKNOWNS], inv_diag[FPM_MAX_UNKNOWNS];
        for (int q = 0; q < nu; ++q) z[0][q] = q == 0;
        if (cholesky(nu, copy, inv_diag) == 0) {
            cholesky_solve(nu, copy, inv_diag, 1, z);
            memcpy(inv, z[0], sizeof(double) * (size_t)nu);
        } else {
            sym_pinv(nu, a, inv, 1e-13);
        }
        double cl = 0.0, cn = 0.0;
        for (int q = 0; q < nu; ++q) {
            cl += inv[q] * lap[q];
            cn += inv[q] * neu[q];
        }
        c_lap[i] = cl;
        c_neu[i] = cn;
        double *c = coef + k0;
        for (int64_t k = 0; k < nk; ++k) c[k] = 0.0;
        for (int q = 0; q < nu; ++q) {
            const double z = inv[q], *wm = s.wm + q * s.cap;
            for (int64_t k = 0; k < nk; ++k) c[k] += z * wm[k];
        }
        double total = 0.0;
        for (int64_t k = 0; k < nk; ++k) total += fabs(c[k]);
        c_abs[i] = total;
    }
    scratch_free(&s);
    return FPM_OK;
}

/* ------------------------------------------------------- free-surface test */

/* Directions on the circle are compared by their pseudo-angle, the position along the
 * diamond |x| + |y| = 1 in [0, 4): monotone in the angle, with one division and no trig. */
#define TURN 4.0

static double pseudo_angle(double x, double y) {
    if (y >= 0.0) return x >= 0.0 ? y / (x + y) : 1.0 - x / (y - x);
    return x < 0.0 ? 2.0 - y / (-x - y) : 3.0 + x / (x - y);
}

typedef struct { double start, end; } Arc; /* pseudo-angles, start in [0, TURN), end > start */

#define ARC_BUCKETS 64 /* of the pseudo-angle's range, for the arcs' counting sort */

/* The bucket of a start in [0, TURN) (0 for anything else, NaN included). */
static int arc_bucket(double start) {
    const double b = start * (ARC_BUCKETS / TURN);
    return b > 0.0 ? (b < ARC_BUCKETS ? (int)b : ARC_BUCKETS - 1) : 0;
}

/* 1 when the arcs leave a gap on the circle; `sorted` is scratch of n arcs. The arcs are put in
 * order of their start by a counting sort into ARC_BUCKETS buckets, then an insertion sort that
 * moves each within its bucket: an interior particle's hundred-odd arcs took a hundred-odd
 * squared moves with the insertion sort alone. */
static int arcs_leave_gap(const Arc *arcs, int64_t n, Arc *sorted) {
    double reach = 0.0; /* covered from 0 on by arcs wrapping past TURN */
    int64_t first[ARC_BUCKETS + 1] = {0};
    for (int64_t k = 0; k < n; ++k) {
        if (arcs[k].end > TURN && arcs[k].end - TURN > reach) reach = arcs[k].end - TURN;
        first[arc_bucket(arcs[k].start) + 1] += 1;
    }
    for (int b = 0; b < ARC_BUCKETS; ++b) first[b + 1] += first[b];
    for (int64_t k = 0; k < n; ++k) sorted[first[arc_bucket(arcs[k].start)]++] = arcs[k];
    for (int64_t k = 1; k < n; ++k) { /* within the buckets */
        const Arc a = sorted[k];
        int64_t m = k;
        for (; m > 0 && sorted[m - 1].start > a.start; --m) sorted[m] = sorted[m - 1];
        sorted[m] = a;
    }
    for (int64_t k = 0; k < n; ++k) {
        if (sorted[k].start > reach) return 1;
        if (sorted[k].end > reach) reach = sorted[k].end;
        if (reach >= TURN) return 0;
    }
    return reach < TURN;
}

/* The arcs of particle i's listed neighbours (entries k0 to k1) that block a test circle (a
 * blocking particle: the circles through x_i that contain x_j; a wall: the circles centred
 * beyond its tangent line moved wall_margin into the fluid) into *arcs (capacity *cap, the same
 * again for the sort's scratch); returns their number, -1 when a wall blocks every centre, -2
 * out of memory. Each blocks the centres c = x_i + radius (cos t, sin t) with t within `half`
 * of the direction u: cos(half) = ch, the arc's ends u turned by -half, +half. */
static int64_t row_arcs(int64_t i, int64_t k0, int64_t k1, const double *x, const fpm_index *idx,
                        const int8_t *role, const double *normal, double radius,
                        double wall_margin, Arc **arcs, int64_t *cap) {
    int64_t n = 0;
    for (int64_t k = k0; k < k1; ++k) {
        const int64_t j = idx[k];
        const double dx = x[2 * j] - x[2 * i], dy = x[2 * j + 1] - x[2 * i + 1];
        double ux, uy, ch;
        if (role[j] == 1) {
            const double d = sqrt(dx * dx + dy * dy);
            if (d >= 2.0 * radius || d <= 1e-12 * radius) continue;
            ux = dx / d;
            uy = dy / d;
            ch = d / (2.0 * radius);
        } else if (role[j] == 2) {
            ux = normal[2 * j];
            uy = normal[2 * j + 1];
            const double depth = dx * ux + dy * uy - wall_margin; /* x_i from that line */
            if (depth >= radius) continue;
            ch = depth / radius;
            if (ch <= -1.0) return -1; /* every centre is beyond it */
        } else {
            continue;
        }
        const double sh = sqrt(1.0 - ch * ch);
        const double start = pseudo_angle(ux * ch + uy * sh, uy * ch - ux * sh);
        double end = pseudo_angle(ux * ch - uy * sh, uy * ch + ux * sh);
        if (end < start || (end == start && ch < 0.0)) end += TURN; /* past angle 0 */
        if (n == *cap) {
            Arc *grown = realloc(*arcs, (size_t)(4 * *cap) * sizeof(Arc));
            if (!grown) return -2;
            *arcs = grown;
            *cap *= 2;
        }
        (*arcs)[n].start = start;
        (*arcs)[n].end = end;
        ++n;
    }
    return n;
}

int fpm_free_surface(int64_t n_rows, const int64_t *rows, const double *x, const int64_t *ptr,
                     const fpm_index *idx, const int8_t *role, const double *normal,
                     double radius, double wall_margin, int8_t *flag) {
    int64_t cap = 64;
    Arc *arcs = malloc((size_t)(2 * cap) * sizeof(Arc)); /* the arcs, then the sort's scratch */
    if (!arcs) return FPM_ERR_NOMEM;
    for (int64_t r = 0; r < n_rows; ++r) {
        const int64_t n = row_arcs(rows[r], ptr[r], ptr[r + 1], x, idx, role, normal, radius,
                                   wall_margin, &arcs, &cap);
        if (n == -2) { free(arcs); return FPM_ERR_NOMEM; }
        flag[r] = (int8_t)(n >= 0 && arcs_leave_gap(arcs, n, arcs + cap));
    }
    free(arcs);
    return FPM_OK;
}

/* ------------------------------------------------------- Gauss-Seidel sweep */

double fpm_sor_sweep(int64_t n_rows, const int64_t *ptr, const fpm_index *idx, const double *coef,
                     const double *rhs, double omega, double *p) {
    double changed = 0.0;
    for (int64_t i = 0; i < n_rows; ++i) {
        double fit = rhs[i];
        for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k) fit += coef[k] * p[idx[k]];
        const double step = omega * (fit - p[i]);
        p[i] += step;
        changed += fabs(step);
    }
    return changed;
}

/* The most entries of any of the n_rows rows of the CSR pointers ptr. */
static int64_t longest_row(int64_t n_rows, const int64_t *ptr) {
    int64_t longest = 0;
    for (int64_t i = 0; i < n_rows; ++i)
        if (ptr[i + 1] - ptr[i] > longest) longest = ptr[i + 1] - ptr[i];
    return longest;
}

/* ------------------------------------------------- the pressure matrix's rows */

/* Row i of I - C in global columns, in increasing order, into cols / vals: its entries -C and
 * its diagonal 1 (insertion by column); returns its length. */
static int64_t global_row(int64_t i, const int64_t *ptr, const fpm_index *idx, const double *coef,
                          const int64_t *local_to_global, int64_t row_offset, int32_t *cols,
                          double *vals) {
    int64_t end = 0;
    cols[end] = (int32_t)(row_offset + i);
    vals[end++] = 1.0;
    for (int64_t k = ptr[i]; k < ptr[i + 1]; ++k, ++end) {
        const int32_t col = (int32_t)local_to_global[idx[k]];
        int64_t at = end;
        while (at > 0 && cols[at - 1] > col) {
            cols[at] = cols[at - 1];
            vals[at] = vals[at - 1];
            --at;
        }
        cols[at] = col;
        vals[at] = -coef[k];
    }
    return end;
}

int fpm_global_csr(int64_t n_rows, const int64_t *ptr, const fpm_index *idx, const double *coef,
                   const int64_t *local_to_global, int64_t row_offset, int32_t *out_ptr,
                   int32_t *out_cols, double *out_vals) {
    out_ptr[0] = 0;
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t first = ptr[i] + i; /* each earlier row has one more entry: its diagonal */
        out_ptr[i + 1] = (int32_t)(first + global_row(i, ptr, idx, coef, local_to_global,
                                                      row_offset, out_cols + first,
                                                      out_vals + first));
    }
    return FPM_OK;
}

int64_t fpm_count_owned_columns(int64_t nnz, const fpm_index *idx, const int64_t *local_to_global,
                                int64_t lo, int64_t hi) {
    int64_t count = 0;
    for (int64_t k = 0; k < nnz; ++k) {
        const int64_t col = local_to_global[idx[k]];
        count += col >= lo && col < hi;
    }
    return count;
}

int fpm_global_csr_split(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                         const double *coef, const int64_t *local_to_global, int64_t row_offset,
                         int64_t lo, int64_t hi, int32_t *dptr, int32_t *dcols, double *dvals,
                         int32_t *optr, int32_t *ocols, double *ovals) {
    const int64_t longest = longest_row(n_rows, ptr);
    int32_t *cols = malloc((size_t)(longest + 1) * sizeof(int32_t));
    double *vals = malloc((size_t)(longest + 1) * sizeof(double));
    if (!cols || !vals) { free(cols); free(vals); return FPM_ERR_NOMEM; }
    int32_t nd = 0, no = 0;
    dptr[0] = optr[0] = 0;
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t n = global_row(i, ptr, idx, coef, local_to_global, row_offset, cols, vals);
        for (int64_t k = 0; k < n; ++k) {
            if (cols[k] >= lo && cols[k] < hi) {
                dcols[nd] = (int32_t)(cols[k] - lo);
                dvals[nd++] = vals[k];
            } else {
                ocols[no] = cols[k];
                ovals[no++] = vals[k];
            }
        }
        dptr[i + 1] = nd;
        optr[i + 1] = no;
    }
    free(cols);
    free(vals);
    return FPM_OK;
}

/* ------------------------------------------------------- the nearest segment */

/* Distance from p to segment s, with the foot's offset p - foot in *dx, *dy (the arithmetic of
 * geometry.segment_foot and the NumPy twin). */
static double segment_distance(const double *p, const double *a, const double *b, double *dx,
                               double *dy) {
    const double ex = b[0] - a[0], ey = b[1] - a[1];
    double t = ((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / (ex * ex + ey * ey);
    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    *dx = p[0] - (a[0] + t * ex);
    *dy = p[1] - (a[1] + t * ey);
    return sqrt(*dx * *dx + *dy * *dy);
}

typedef struct {
    double lo[2], cell[2];
    int64_t side;      /* cells per axis */
    int64_t *start;    /* start[c] .. start[c+1]: the candidates of cell c in `segment` */
    int64_t *segment;  /* in increasing order within each cell */
} SegmentGrid;

/* The grid over the points and segments: cell c lists every segment whose distance from the
 * cell's centre is within 4 half-diagonals of the nearest one's, a superset of the segments
 * that can be nearest (or tie within 2 half-diagonals) to any point of the cell. */
static int segment_grid_build(SegmentGrid *g, int64_t n, const double *x, int64_t n_seg,
                              const double *a, const double *b) {
    double lo[2] = {a[0], a[1]}, hi[2] = {a[0], a[1]};
    for (int64_t s = 0; s < n_seg; ++s)
        for (int k = 0; k < 2; ++k) {
            lo[k] = fmin(lo[k], fmin(a[2 * s + k], b[2 * s + k]));
            hi[k] = fmax(hi[k], fmax(a[2 * s + k], b[2 * s + k]));
        }
    for (int64_t i = 0; i < n; ++i)
        for (int k = 0; k < 2; ++k) {
            if (x[2 * i + k] < lo[k]) lo[k] = x[2 * i + k];
            if (x[2 * i + k] > hi[k]) hi[k] = x[2 * i + k];
        }
    g->side = (int64_t)ceil(2.0 * sqrt((double)n_seg));
    if (g->side > 64) g->side = 64;
    for (int k = 0; k < 2; ++k) {
        g->lo[k] = lo[k];
        g->cell[k] = (hi[k] > lo[k] ? hi[k] - lo[k] : 1.0) / (double)g->side;
    }
    const int64_t ncells = g->side * g->side;
    double *d = malloc((size_t)n_seg * sizeof(double));
    g->start = malloc((size_t)(ncells + 1) * sizeof(int64_t));
    int64_t cap = ncells + n_seg;
    g->segment = malloc((size_t)cap * sizeof(int64_t));
    if (!d || !g->start || !g->segment) {
        free(d); free(g->start); free(g->segment);
        return FPM_ERR_NOMEM;
    }
    const double reach = 4.0 * 0.5 * sqrt(g->cell[0] * g->cell[0] + g->cell[1] * g->cell[1]);
    int64_t used = 0;
    for (int64_t c = 0; c < ncells; ++c) {
        const double centre[2] = {g->lo[0] + ((double)(c % g->side) + 0.5) * g->cell[0],
                                  g->lo[1] + ((double)(c / g->side) + 0.5) * g->cell[1]};
        double nearest = INFINITY, dx, dy;
        for (int64_t s = 0; s < n_seg; ++s) {
            d[s] = segment_distance(centre, a + 2 * s, b + 2 * s, &dx, &dy);
            if (d[s] < nearest) nearest = d[s];
        }
        g->start[c] = used;
        for (int64_t s = 0; s < n_seg; ++s) {
            if (d[s] > nearest + reach) continue;
            if (used == cap) {
                cap *= 2;
                int64_t *grown = realloc(g->segment, (size_t)cap * sizeof(int64_t));
                if (!grown) { free(d); free(g->start); free(g->segment); return FPM_ERR_NOMEM; }
                g->segment = grown;
            }
            g->segment[used++] = s;
        }
    }
    g->start[ncells] = used;
    free(d);
    return FPM_OK;
}

static int64_t segment_cell(const SegmentGrid *g, const double *p) {
    int64_t c[2];
    for (int k = 0; k < 2; ++k) {
        c[k] = (int64_t)floor((p[k] - g->lo[k]) / g->cell[k]);
        c[k] = c[k] < 0 ? 0 : (c[k] >= g->side ? g->side - 1 : c[k]);
    }
    return c[1] * g->side + c[0];
}

int fpm_nearest_segment(int64_t n, const double *x, int64_t n_seg, const double *a,
                        const double *b, double *side, double *distance, double *normal) {
    for (int64_t i = 0; i < n; ++i) {
        side[i] = -INFINITY;
        distance[i] = INFINITY;
        normal[2 * i] = normal[2 * i + 1] = 0.0;
    }
    if (n == 0 || n_seg == 0) return FPM_OK;
    double *outward = malloc((size_t)(2 * n_seg) * sizeof(double));
    if (!outward) return FPM_ERR_NOMEM;
    for (int64_t s = 0; s < n_seg; ++s) {
        const double ex = b[2 * s] - a[2 * s], ey = b[2 * s + 1] - a[2 * s + 1];
        const double length = sqrt(ex * ex + ey * ey);
        outward[2 * s] = ey / length;
        outward[2 * s + 1] = -ex / length;
    }
    SegmentGrid g;
    int err = segment_grid_build(&g, n, x, n_seg, a, b);
    if (err != FPM_OK) { free(outward); return err; }
    for (int64_t i = 0; i < n; ++i) {
        const double *p = x + 2 * i;
        const int64_t c = segment_cell(&g, p);
        double nearest = INFINITY;
        for (int64_t k = g.start[c]; k < g.start[c + 1]; ++k) {
            const int64_t s = g.segment[k];
            double dx, dy;
            const double d = segment_distance(p, a + 2 * s, b + 2 * s, &dx, &dy);
            if (d < nearest - 1e-12) { /* a switch only to a segment closer by more than this */
                side[i] = dx * outward[2 * s] + dy * outward[2 * s + 1];
                normal[2 * i] = outward[2 * s];
                normal[2 * i + 1] = outward[2 * s + 1];
            }
            if (d < nearest) nearest = d;
        }
        distance[i] = nearest;
    }
    free(g.start);
    free(g.segment);
    free(outward);
    return FPM_OK;
}

/* ------------------------------------------------------ the Delaunay stars */

/* A line p . (nx, ny) = c of a cell's boundary: the bisector of x_i and a neighbour
 * (n = x_j - x_i, c = |n|^2 / 2, about x_i) or a side of the starting square. */
typedef struct { double nx, ny, c; } Line;

/* The crossing of lines a and b (never parallel where asked: two bisectors become adjacent
 * only where they cross inside the square). */
static void crossing(const Line *a, const Line *b, double *p) {
    const double det = a->nx * b->ny - a->ny * b->nx;
    p[0] = (a->c * b->ny - b->c * a->ny) / det;
    p[1] = (a->nx * b->c - b->nx * a->c) / det;
}

/* Row i's Voronoi cell among its listed neighbours, clipped to the square |p - x_i|_inf <= L:
 * the polygon's nv vertices (v, counterclockwise), the line of the edge from each vertex to the
 * next (side; 0-3 the square's, 4 + k the bisector of the row's k-th nearest neighbour, whose
 * local index is near[k]); buffers of cap >= 5 + the row's length. Neighbours are taken nearest
 * first, and stop once none can cut the polygon (|x_j - x_i| / 2 beyond its farthest vertex). */
static int64_t voronoi_cell(int64_t i, int64_t k0, int64_t k1, const double *x,
                            const fpm_index *idx, double L, Line *lines, int64_t *near,
                            double *v, int64_t *side, double *v2, int64_t *side2, double *s) {
    int64_t m = 0;
    for (int64_t k = k0; k < k1; ++k) { /* insertion by distance */
        const int64_t j = idx[k];
        const double dx = x[2 * j] - x[2 * i], dy = x[2 * j + 1] - x[2 * i + 1];
        const double c = 0.5 * (dx * dx + dy * dy);
        if (c == 0.0) continue; /* a particle on x_i itself bounds nothing */
        int64_t at = m++;
        for (; at > 0 && lines[4 + at - 1].c > c; --at) {
            lines[4 + at] = lines[4 + at - 1];
            near[at] = near[at - 1];
        }
        lines[4 + at] = (Line){dx, dy, c};
        near[at] = j;
    }
    lines[0] = (Line){1.0, 0.0, L};
    lines[1] = (Line){0.0, 1.0, L};
    lines[2] = (Line){-1.0, 0.0, L};
    lines[3] = (Line){0.0, -1.0, L};
    const double corner[8] = {L, -L, L, L, -L, L, -L, -L};
    int64_t nv = 4;
    for (int64_t a = 0; a < 8; ++a) v[a] = corner[a];
    for (int64_t a = 0; a < 4; ++a) side[a] = a;
    double far2 = 2.0 * L * L; /* the farthest vertex's squared distance */
    for (int64_t k = 0; k < m; ++k) {
        const Line *cut = &lines[4 + k];
        if (cut->c > 2.0 * far2) break; /* (|x_j - x_i| / 2)^2 = c / 2 beyond far2 */
        int any_out = 0;
        for (int64_t a = 0; a < nv; ++a) {
            s[a] = v[2 * a] * cut->nx + v[2 * a + 1] * cut->ny - cut->c;
            any_out |= s[a] > 0.0;
        }
        if (!any_out) continue;
        int64_t nw = 0;
        for (int64_t a = 0; a < nv; ++a) { /* Sutherland-Hodgman, keeping the edges' lines */
            const int64_t b = (a + 1) % nv;
            const int in_a = s[a] <= 0.0, in_b = s[b] <= 0.0;
            if (in_a) {
                v2[2 * nw] = v[2 * a];
                v2[2 * nw + 1] = v[2 * a + 1];
                side2[nw++] = side[a];
            }
            if (in_a != in_b) { /* the edge crosses the cut: its crossing starts the cut's edge
                                 * (leaving) or the rest of this edge (entering) */
                crossing(&lines[side[a]], cut, &v2[2 * nw]);
                side2[nw++] = in_a ? 4 + k : side[a];
            }
        }
        nv = nw;
        far2 = 0.0;
        for (int64_t a = 0; a < nv; ++a) {
            v[2 * a] = v2[2 * a];
            v[2 * a + 1] = v2[2 * a + 1];
            side[a] = side2[a];
            const double r2 = v[2 * a] * v[2 * a] + v[2 * a + 1] * v[2 * a + 1];
            if (r2 > far2) far2 = r2;
        }
    }
    return nv;
}

int fpm_delaunay_stars(int64_t n_rows, int64_t n_emit, const double *x, const int64_t *ptr,
                       const fpm_index *idx, double emit_radius, double reach_radius,
                       int8_t *reach, int64_t *n_triangles, fpm_index **triangles) {
    int64_t len = 0, cap = 4 * (n_emit > 0 ? n_emit : 1);
    const int64_t vcap = longest_row(n_rows, ptr) + 5;
    Line *lines = malloc((size_t)vcap * sizeof(Line));
    int64_t *near = malloc((size_t)vcap * 3 * sizeof(int64_t));
    double *v = malloc((size_t)vcap * 5 * sizeof(double));
    *triangles = malloc((size_t)cap * 3 * sizeof(fpm_index));
    if (!lines || !near || !v || !*triangles) {
        free(lines); free(near); free(v); free(*triangles); *triangles = NULL;
        return FPM_ERR_NOMEM;
    }
    int64_t *side = near + vcap, *side2 = near + 2 * vcap;
    double *v2 = v + 2 * vcap, *s = v + 4 * vcap;
    const double emit2 = emit_radius * emit_radius, reach2 = reach_radius * reach_radius;
    for (int64_t i = 0; i < n_rows; ++i) {
        const int64_t nv = voronoi_cell(i, ptr[i], ptr[i + 1], x, idx, 2.0 * emit_radius, lines,
                                        near, v, side, v2, side2, s);
        reach[i] = 0;
        for (int64_t a = 0; a < nv; ++a) {
            const double r2 = v[2 * a] * v[2 * a] + v[2 * a + 1] * v[2 * a + 1];
            if (r2 > reach2) reach[i] = 1;
            const int64_t before = side[(a + nv - 1) % nv], after = side[a];
            if (i >= n_emit || r2 > emit2 || before < 4 || after < 4) continue;
            const int64_t j = near[before - 4], k = near[after - 4];
            if (j < i || k < i) continue; /* the triangle's lowest corner lists it */
            if (len == cap) {
                fpm_index *grown = realloc(*triangles, (size_t)(2 * cap) * 3 * sizeof(fpm_index));
                if (!grown) {
                    free(lines); free(near); free(v); free(*triangles); *triangles = NULL;
                    return FPM_ERR_NOMEM;
                }
                *triangles = grown;
                cap *= 2;
            }
            (*triangles)[3 * len] = (fpm_index)i;
            (*triangles)[3 * len + 1] = (fpm_index)j;
            (*triangles)[3 * len + 2] = (fpm_index)k;
            ++len;
        }
    }
    free(lines); free(near); free(v);
    *n_triangles = len;
    return FPM_OK;
}
