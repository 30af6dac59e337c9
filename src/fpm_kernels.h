/* Compiled kernels of fpm-petsc: neighbour search and weighted-least-squares (WLS) stencils.
 *
 * Plain C99, no Python: the Cython layer (_compiled.pyx) owns all memory handed in and out.
 * Every kernel has a NumPy twin in fpm_petsc/kernels/reference.py that the tests compare against.
 * Arrays are row-major; particle indices are int64; dim is 2 or 3.
 */
#ifndef FPM_KERNELS_H
#define FPM_KERNELS_H
#include <stdint.h>

/* Largest number of WLS unknowns: 1 + 9 (value + first and second derivatives in 3D). */
#define FPM_MAX_UNKNOWNS 10

/* A local particle's index in a neighbour list (and a CSR column): 32 bits, so a rank holds
 * fewer than 2^31 local particles; half the memory of the lists, and the int32 indices
 * SciPy and PETSc keep are taken as they are. */
typedef int32_t fpm_index;

/* Error codes returned by the kernels. */
#define FPM_OK 0
#define FPM_ERR_DIM -1
#define FPM_ERR_NOMEM -2

/* Neighbours within `radius` of each of the first n_query points, among all n_points points
 * (a cell list with cells of at least `radius`). The query points are points[0:n_query], so a
 * point is not its own neighbour. On return row i is idx[ptr[i]:ptr[i+1]]; *idx is allocated
 * with malloc and owned by the caller (free it with fpm_free). */
int fpm_neighbours(int dim, int64_t n_points, const double *points, int64_t n_query,
                   double radius, int64_t *ptr, fpm_index **idx);

/* Neighbours of n_query outside points among n_points points (no self exclusion); same output. */
int fpm_neighbours_of(int dim, int64_t n_points, const double *points, int64_t n_query,
                      const double *query, double radius, int64_t *ptr, fpm_index **idx);

void fpm_free(void *p);

/* WLS derivative stencils (Tiwari & Kuhnert, eq. 11): at row i, with scaled offsets
 * d = (x_j - x_i) / h, weights w = exp(-alpha |d|^2) and the monomials m(d) (2D: dx, dy, dx^2/2,
 * dx dy, dy^2/2), the fit a = A^{-1} sum_j w_j m_j (f_j - f_i) with A = sum_j w_j m_j m_j^T.
 * Output: the operators D f = sum_j c_ij (f_j - f_i) in physical units, as CSR data in the
 * layout "each row's neighbours, then its diagonal": operator o, row i, neighbour entry k sits at
 * data[o][k + i] and the diagonal (-sum_j c_ij) at data[o][ptr[i + 1] + i]. The operators are d/dx_a (a < dim) and then, if all_second is 0, the Laplacian;
 * otherwise each second derivative (2D: xx, xy, yy). min_eig[i] is the smallest eigenvalue of
 * A / sum_j w_j (the neighbourhood's quality; 0 for collinear neighbours), capped at eig_cap:
 * min(smallest eigenvalue, eig_cap), so that a row whose A / sum w - eig_cap I is positive definite
 * needs no eigenvalue (INFINITY: exact); rows whose min_eig is not above eig_floor get zero
 * coefficients. */
int fpm_wls_derivatives(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                        const fpm_index *idx, const double *weights, double h, double alpha,
                        double eig_floor, double eig_cap, int all_second, double *const *data,
                        double *min_eig);

/* min_eig of fpm_wls_derivatives alone (the neighbourhoods' quality), no operators. */
int fpm_wls_quality(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                    const fpm_index *idx, const double *weights, double h, double alpha,
                    double eig_cap, double *min_eig);

/* The weight w = exp(-alpha |d|^2) (0 beyond |d| = 1) of every neighbour entry k, d = (x_j -
 * x_i) / h: the WLS kernels' own, computed once for the kernels that share a neighbour list
 * (their `weights` argument; NULL: each computes them). The exp was 0.3 us of a row's 1.0-2.4 us
 * at 27 neighbours. */
void fpm_neighbour_weights(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                           const fpm_index *idx, double h, double alpha, double *w);

/* How many neighbours of each row are marked (marked: one 0/1 byte per local particle):
 * count[i] = sum_k marked[idx[k]] over the row's entries. One pass; NumPy's gather, compress
 * and bincount took 25-40 ms a call at 1e5 particles, four calls a step. */
void fpm_count_marked(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                      const uint8_t *marked, int64_t *count);

/* The range of a local field over each row's marked neighbours and the row itself:
 * lo[i] = min(values[i], min_k values[idx[k]]) over the row's entries with marked[idx[k]],
 * hi[i] the max (values: one per local particle, the rows first). */
void fpm_marked_range(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                      const uint8_t *marked, const double *values, double *lo, double *hi);

/* The column indices of the derivative operators' CSR layout (each row's neighbours, then the
 * row itself): cols[k + i] = idx[k], cols[ptr[i + 1] + i] = i. */
void fpm_operator_pattern(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                          int32_t *cols);

/* The lists with only the entries k where keep[k] (one 0/1 byte an entry), or with by_column
 * where keep[idx[k]] (one a local particle): out_ptr (n_rows + 1) and out_idx (room for every
 * entry: each is written, then kept or overwritten); returns how many are kept. One pass for
 * NumPy's gather, compress and bincount. */
int64_t fpm_keep_entries(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                         const uint8_t *keep, int by_column, int64_t *out_ptr,
                         fpm_index *out_idx);

/* The row of every entry of the CSR lists ptr (n_rows + 1 offsets): rows[k] = i for k in
 * ptr[i]..ptr[i + 1]. NumPy's repeat took 9.6 ms at 1e5 rows of 28 entries. */
void fpm_row_of(int64_t n_rows, const int64_t *ptr, int32_t *rows);

/* WLS Poisson rows (Tiwari & Kuhnert, section 4.1): unknowns [p, first and second derivatives]
 * (scaled by h), rows: the neighbours' Taylor rows (weights w_j), the Laplacian row
 * p_xx + p_yy = h^2 f (weight 1) and, where row_kind == 1, the Neumann row n . grad p = h g
 * (weight 1). The fitted centre value is p_i = sum_k coef[k] p_j + c_lap[i] h^2 f_i
 * + c_neu[i] h g_i. Rows with row_kind == 2 (Dirichlet) are skipped (left as zero); rows with
 * row_kind == 3 have no constraint row: coef is then the plain quadratic fit's centre value
 * from the neighbours alone (c_lap = c_neu = 0). c_abs[i] = sum_k |coef[k]| of row i (0 on the
 * skipped rows). */
int fpm_wls_poisson(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                    const fpm_index *idx, const double *weights, double h, double alpha,
                    const double *normal, const int8_t *row_kind, double *coef, double *c_lap,
                    double *c_neu, double *c_abs);

/* One Gauss-Seidel (SOR) sweep of p = C p + d over the rows in order: each row takes the newest
 * values, p_i += omega (sum_k coef[k] p[idx[k]] + rhs[i] - p_i) for k in ptr[i]..ptr[i+1]
 * (p holds the rows first, then any further columns, which the sweep reads only). Returns
 * sum_i |change of p_i|. */
double fpm_sor_sweep(int64_t n_rows, const int64_t *ptr, const fpm_index *idx, const double *coef,
                     const double *rhs, double omega, double *p);


/* The rows of the pressure matrix I - C in global numbering (PETSc's CSR, 32-bit indices): row i
 * holds -coef[k] at global column local_to_global[idx[k]] for its entries k in ptr[i]..ptr[i+1]
 * and 1 at its diagonal, global column row_offset + i (none of the entries), in increasing
 * columns (what MatCreateSeqAIJWithArrays needs, and MatSetValues inserts fastest). out_ptr has
 * n_rows + 1 entries, out_cols and out_vals ptr[n_rows] + n_rows. */
int fpm_global_csr(int64_t n_rows, const int64_t *ptr, const fpm_index *idx, const double *coef,
                   const int64_t *local_to_global, int64_t row_offset, int32_t *out_ptr,
                   int32_t *out_cols, double *out_vals);

/* fpm_global_csr's rows split at the owned columns [lo, hi): the diagonal part (dptr, dcols local
 * to lo, dvals) and the off-diagonal part (optr, ocols global, ovals), each row's columns in
 * increasing order (PETSc's MatCreateMPIAIJWithSplitArrays takes them without a copy); the
 * diagonal part holds n_rows + fpm_count_owned_columns(nnz, idx, local_to_global, lo, hi)
 * entries. */
int fpm_global_csr_split(int64_t n_rows, const int64_t *ptr, const fpm_index *idx,
                         const double *coef, const int64_t *local_to_global, int64_t row_offset,
                         int64_t lo, int64_t hi, int32_t *dptr, int32_t *dcols, double *dvals,
                         int32_t *optr, int32_t *ocols, double *ovals);
int64_t fpm_count_owned_columns(int64_t nnz, const fpm_index *idx, const int64_t *local_to_global,
                                int64_t lo, int64_t hi);

/* The nearest of n_seg segments a[s] -> b[s] (2D) to each of the n points x: distance[i] the
 * smallest distance, and of the nearest segment in the order of the segments (a later one
 * replaces an earlier one only where it is closer by more than 1e-12) side[i] = (x_i - foot) .
 * outward (> 0 behind it) and normal[i] = outward, its unit normal (the edge turned clockwise);
 * -inf, inf and 0 where there are no segments. A uniform grid over the points and segments
 * lists per cell the segments that can be nearest within it. */
int fpm_nearest_segment(int64_t n, const double *x, int64_t n_seg, const double *a,
                        const double *b, double *side, double *distance, double *normal);

/* The empty-circle free-surface test (2D): row r (particle rows[r]) is on the free surface
 * (flag[r] = 1) when a circle of the given radius with x_i on its rim contains no particle
 * with role 1 among its listed neighbours idx[ptr[r]:ptr[r+1]] and has its centre on the fluid
 * side of the tangent lines of those with role 2 (walls, with outward unit normals), at least
 * wall_margin inside, so that a contact-line particle a spacing above a wall can still be
 * found; role 0 is ignored.
 * Neighbours should be listed within 2 * radius; a shorter list (surface.detect's first,
 * within the radius) gives 0 only where the listed ones cover the circle, so that 0 holds. */
int fpm_free_surface(int64_t n_rows, const int64_t *rows, const double *x, const int64_t *ptr,
                     const fpm_index *idx, const int8_t *role, const double *normal,
                     double radius, double wall_margin, int8_t *flag);

/* The Delaunay triangles of small circumcircles, each particle's star (2D): row i's Voronoi
 * cell among its listed neighbours idx[ptr[i]:ptr[i+1]] (clipped to a square of half-width
 * 2 emit_radius about x_i), whose vertices are the circumcentres of the Delaunay triangles at
 * x_i. With every particle within 2 emit_radius of x_i listed, a vertex within emit_radius of x_i
 * is one of all the particles' Voronoi vertices (no particle is nearer to it than x_i), and each
 * triangle with its circumradius at most emit_radius appears. Rows i < n_emit list the
 * triangles (i, j, k) of such vertices with i < j and i < k (each once, by its lowest corner;
 * with the ghosts after the owned rows, every triangle with an owned corner) in *triangles
 * (3 per triangle, *n_triangles of them; allocated with malloc, freed with fpm_free);
 * reach[i] = 1 where a vertex lies farther than reach_radius from x_i: every corner of a
 * Delaunay triangle with a larger circumradius (and every particle of the hull) has it. */
int fpm_delaunay_stars(int64_t n_rows, int64_t n_emit, const double *x, const int64_t *ptr,
                       const fpm_index *idx, double emit_radius, double reach_radius,
                       int8_t *reach, int64_t *n_triangles, fpm_index **triangles);

#endif
