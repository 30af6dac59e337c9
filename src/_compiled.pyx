# cython: language_level=3, boundscheck=False, wraparound=False
"""Python border of the C kernels in fpm_kernels.c: checks shapes, owns memory, turns error
codes into exceptions. Each function has a NumPy twin in fpm_petsc/kernels/reference.py."""
import numpy as np
cimport numpy as cnp
from libc.stdint cimport int64_t, int8_t
from libc.string cimport memcpy
from libc.stdint cimport int32_t, uint8_t

cnp.import_array()

cdef extern from "fpm_kernels.h":
    int fpm_neighbours(int dim, int64_t n_points, const double *points, int64_t n_query,
                       double radius, int64_t *ptr, int32_t **idx) nogil
    int fpm_neighbours_of(int dim, int64_t n_points, const double *points, int64_t n_query,
                          const double *query, double radius, int64_t *ptr, int32_t **idx) nogil
    void fpm_free(void *p) nogil
    int fpm_wls_derivatives(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                            const int32_t *idx, const double *weights, double h, double alpha,
                            double eig_floor, double eig_cap, int all_second,
                            double *const *data, double *min_eig) nogil
    int fpm_wls_quality(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                        const int32_t *idx, const double *weights, double h, double alpha,
                        double eig_cap, double *min_eig) nogil
    void fpm_neighbour_weights(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                               const int32_t *idx, double h, double alpha, double *w) nogil
    int fpm_free_surface(int64_t n_rows, const int64_t *rows, const double *x,
                         const int64_t *ptr, const int32_t *idx, const int8_t *role,
                         const double *normal, double radius, double wall_margin,
                         int8_t *flag) nogil
    void fpm_count_marked(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                          const uint8_t *marked, int64_t *count) nogil
    void fpm_marked_range(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                          const uint8_t *marked, const double *values, double *lo,
                          double *hi) nogil
    void fpm_row_of(int64_t n_rows, const int64_t *ptr, int32_t *rows) nogil
    int64_t fpm_keep_entries(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                             const uint8_t *keep, int by_column, int64_t *out_ptr,
                             int32_t *out_idx) nogil
    void fpm_operator_pattern(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                              int32_t *cols) nogil
    double fpm_sor_sweep(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                         const double *coef, const double *rhs, double omega, double *p) nogil
    int fpm_wls_poisson(int dim, int64_t n_rows, const double *x, const int64_t *ptr,
                        const int32_t *idx, const double *weights, double h, double alpha,
                        const double *normal, const int8_t *row_kind, double *coef,
                        double *c_lap, double *c_neu, double *c_abs) nogil
    int fpm_global_csr(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                       const double *coef, const int64_t *local_to_global, int64_t row_offset,
                       int32_t *out_ptr, int32_t *out_cols, double *out_vals) nogil
    int fpm_global_csr_split(int64_t n_rows, const int64_t *ptr, const int32_t *idx,
                             const double *coef, const int64_t *local_to_global,
                             int64_t row_offset, int64_t lo, int64_t hi, int32_t *dptr,
                             int32_t *dcols, double *dvals, int32_t *optr, int32_t *ocols,
                             double *ovals) nogil
    int64_t fpm_count_owned_columns(int64_t nnz, const int32_t *idx,
                                    const int64_t *local_to_global, int64_t lo,
                                    int64_t hi) nogil
    int fpm_nearest_segment(int64_t n, const double *x, int64_t n_seg, const double *a,
                            const double *b, double *side, double *distance,
                            double *normal) nogil
    int fpm_delaunay_stars(int64_t n_rows, int64_t n_emit, const double *x, const int64_t *ptr,
                           const int32_t *idx, double emit_radius, double reach_radius,
                           int8_t *reach, int64_t *n_triangles, int32_t **triangles) nogil


def _check(int err):
    if err == -1:
        raise ValueError("fpm kernels support dimension 2 or 3 only")
    if err == -2:
        raise MemoryError("fpm kernels ran out of memory")
    if err != 0:
        raise RuntimeError(f"fpm kernel failed with code {err}")


def _points(x):
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError("points must be an (n, dim) array")
    return x


cdef _take_rows(int64_t n_query, int64_t[::1] ptr, int32_t *raw):
    cdef int64_t nnz = ptr[n_query]
    idx = np.empty(nnz, dtype=np.int32)
    cdef int32_t[::1] view = idx
    if nnz > 0:
        memcpy(&view[0], raw, nnz * sizeof(int32_t))
    fpm_free(raw)
    return idx


def neighbours(points, Py_ssize_t n_query, double radius):
    """CSR (ptr, idx) of the neighbours within radius of points[:n_query] among all points,
    a point not being its own neighbour."""
    cdef double[:, ::1] x = _points(points)
    if n_query < 0 or n_query > x.shape[0]:
        raise ValueError("n_query must lie in [0, len(points)]")
    _fits_the_index(x.shape[0])
    ptr = np.zeros(n_query + 1, dtype=np.int64)
    cdef int64_t[::1] p = ptr
    cdef int32_t *raw = NULL
    cdef int err
    cdef double *xp = &x[0, 0] if x.shape[0] > 0 else NULL
    with nogil:
        err = fpm_neighbours(<int>x.shape[1], x.shape[0], xp, n_query, radius, &p[0], &raw)
    _check(err)
    return ptr, _take_rows(n_query, p, raw)


def neighbours_of(points, query, double radius):
    """CSR (ptr, idx) of the points within radius of each query point."""
    cdef double[:, ::1] x = _points(points)
    cdef double[:, ::1] q = _points(query)
    if q.shape[1] != x.shape[1]:
        raise ValueError("points and query differ in dimension")
    _fits_the_index(x.shape[0])
    ptr = np.zeros(q.shape[0] + 1, dtype=np.int64)
    cdef int64_t[::1] p = ptr
    cdef int32_t *raw = NULL
    cdef int err
    cdef double *xp = &x[0, 0] if x.shape[0] > 0 else NULL
    cdef double *qp = &q[0, 0] if q.shape[0] > 0 else NULL
    with nogil:
        err = fpm_neighbours_of(<int>x.shape[1], x.shape[0], xp, q.shape[0], qp, radius,
                                &p[0], &raw)
    _check(err)
    return ptr, _take_rows(q.shape[0], p, raw)


def _fits_the_index(Py_ssize_t n_points):
    if n_points >= 2 ** 31:
        raise ValueError("more than 2^31 - 1 local particles on one rank (32-bit neighbour "
                         "indices)")


def _csr(ptr, idx, Py_ssize_t n_rows, Py_ssize_t n_points):
    """(ptr, idx) as the kernels take them: int64 row offsets, int32 local indices (n_points
    at most 2^31 - 1: the range is checked before the cast)."""
    ptr = np.ascontiguousarray(ptr, dtype=np.int64)
    idx = np.asarray(idx)
    if ptr.shape[0] != n_rows + 1 or idx.shape[0] != ptr[n_rows]:
        raise ValueError("neighbour lists do not match the number of rows")
    if idx.shape[0] and (idx.min() < 0 or idx.max() >= n_points):
        raise ValueError("neighbour index out of range")
    return ptr, np.ascontiguousarray(idx, dtype=np.int32)


cdef const double *_given(weights, Py_ssize_t nnz) except? NULL:
    """The pointer to the neighbour weights (fpm_neighbour_weights' layout) or NULL for none."""
    if weights is None or nnz == 0:
        return NULL
    cdef double[::1] w = weights
    if w.shape[0] != nnz:
        raise ValueError("neighbour weights do not match the neighbour lists")
    return &w[0]


def neighbour_weights(points, ptr, idx, Py_ssize_t n_rows, double h, double alpha):
    """The WLS weight exp(-alpha |x_j - x_i|^2 / h^2) (0 beyond h) of every neighbour entry."""
    cdef double[:, ::1] x = _points(points)
    ptr, idx = _csr(ptr, idx, n_rows, x.shape[0])
    w = np.zeros(idx.shape[0], dtype=np.float64)
    if idx.shape[0] == 0:
        return w
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx
    cdef double[::1] out = w
    with nogil:
        fpm_neighbour_weights(<int>x.shape[1], n_rows, &x[0, 0], &p[0], &j[0], h, alpha, &out[0])
    return w


def wls_derivatives(points, ptr, idx, Py_ssize_t n_rows, double h, double alpha,
                    double eig_floor, bint all_second=False, weights=None,
                    double eig_cap=np.inf):
    """(data, min_eig): the WLS derivative operators as CSR data, n_ops arrays of nnz + n_rows, each
    row's neighbours then its diagonal (see fpm_kernels.h), and each row's smallest eigenvalue
    of the normalised moment matrix, capped at eig_cap. Operators: gradient components, then the
    Laplacian or (all_second) each second derivative. `weights`: neighbour_weights' of these
    lists, or None."""
    cdef double[:, ::1] x = _points(points)
    ptr, idx = _csr(ptr, idx, n_rows, x.shape[0])
    cdef const double *given = _given(weights, idx.shape[0])
    cdef int dim = <int>x.shape[1]
    n_ops = (5 if dim == 2 else 9) if all_second else dim + 1
    data = [np.zeros(idx.shape[0] + n_rows, dtype=np.float64) for _ in range(n_ops)]
    min_eig = np.zeros(n_rows, dtype=np.float64)
    if n_rows == 0:
        return data, min_eig
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef double *outputs[10]
    cdef double[::1] view
    for o in range(n_ops):
        view = data[o]
        outputs[o] = &view[0]
    cdef double[::1] e = min_eig
    cdef int err
    with nogil:
        err = fpm_wls_derivatives(dim, n_rows, &x[0, 0], &p[0], &j[0], given, h, alpha,
                                  eig_floor, eig_cap, all_second, outputs, &e[0])
    _check(err)
    return data, min_eig


def wls_quality(points, ptr, idx, Py_ssize_t n_rows, double h, double alpha, weights=None,
                double eig_cap=np.inf):
    """Each row's smallest eigenvalue of the normalised moment matrix, capped at eig_cap: the
    min_eig of wls_derivatives, without the operators."""
    cdef double[:, ::1] x = _points(points)
    ptr, idx = _csr(ptr, idx, n_rows, x.shape[0])
    cdef const double *given = _given(weights, idx.shape[0])
    min_eig = np.zeros(n_rows, dtype=np.float64)
    if n_rows == 0:
        return min_eig
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef double[::1] e = min_eig
    cdef int err
    with nogil:
        err = fpm_wls_quality(<int>x.shape[1], n_rows, &x[0, 0], &p[0], &j[0], given, h, alpha,
                              eig_cap, &e[0])
    _check(err)
    return min_eig


def count_marked(ptr, idx, Py_ssize_t n_rows, marked):
    """How many neighbours of each row are marked in the local mask `marked` (int64)."""
    mask = np.ascontiguousarray(marked, dtype=bool).view(np.uint8)
    ptr, idx = _csr(ptr, idx, n_rows, mask.shape[0])
    count = np.zeros(n_rows, dtype=np.int64)
    if n_rows == 0 or idx.shape[0] == 0:
        return count
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx
    cdef uint8_t[::1] m = mask
    cdef int64_t[::1] out = count
    with nogil:
        fpm_count_marked(n_rows, &p[0], &j[0], &m[0], &out[0])
    return count


def marked_range(ptr, idx, Py_ssize_t n_rows, marked, values):
    """(lo, hi): the least and the largest of the local field `values` over each row itself and
    its neighbours marked in the local mask `marked`."""
    mask = np.ascontiguousarray(marked, dtype=bool).view(np.uint8)
    f = np.ascontiguousarray(values, dtype=np.float64)
    if f.shape[0] != mask.shape[0] or f.ndim != 1:
        raise ValueError("values must be one number per local particle, like marked")
    ptr, idx = _csr(ptr, idx, n_rows, mask.shape[0])
    lo = f[:n_rows].copy()
    hi = f[:n_rows].copy()
    if n_rows == 0 or idx.shape[0] == 0:
        return lo, hi
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx
    cdef uint8_t[::1] m = mask
    cdef double[::1] v = f
    cdef double[::1] a = lo
    cdef double[::1] b = hi
    with nogil:
        fpm_marked_range(n_rows, &p[0], &j[0], &m[0], &v[0], &a[0], &b[0])
    return lo, hi


def keep_entries(ptr, idx, Py_ssize_t n_rows, keep, bint by_column=False):
    """(ptr, idx) of the lists with only the entries of the mask `keep` (one per entry), or
    with `by_column` those whose neighbour is marked in it (one per local particle)."""
    mask = np.ascontiguousarray(keep, dtype=bool).view(np.uint8)
    ptr, idx = _csr(ptr, idx, n_rows, mask.shape[0] if by_column else 2 ** 31 - 1)
    if not by_column and mask.shape[0] != idx.shape[0]:
        raise ValueError("keep must be one flag per neighbour entry")
    out_ptr = np.zeros(n_rows + 1, dtype=np.int64)
    out_idx = np.empty(idx.shape[0], dtype=np.int32)
    if idx.shape[0] == 0:
        return out_ptr, out_idx
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx
    cdef uint8_t[::1] m = mask
    cdef int64_t[::1] op = out_ptr
    cdef int32_t[::1] oj = out_idx
    cdef int64_t n
    with nogil:
        n = fpm_keep_entries(n_rows, &p[0], &j[0], &m[0], by_column, &op[0], &oj[0])
    return out_ptr, out_idx[:n].copy()


def row_of(ptr, Py_ssize_t n_rows):
    """int32: the row of every entry of the CSR lists with row offsets ptr."""
    ptr = np.ascontiguousarray(ptr, dtype=np.int64)
    if ptr.shape[0] != n_rows + 1 or (n_rows and (ptr[0] != 0 or np.any(np.diff(ptr) < 0))):
        raise ValueError("row offsets must start at 0 and not decrease, one more than the rows")
    rows = np.empty(ptr[n_rows] if n_rows else 0, dtype=np.int32)
    if rows.shape[0] == 0:
        return rows
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] r = rows
    with nogil:
        fpm_row_of(n_rows, &p[0], &r[0])
    return rows


def operator_pattern(ptr, idx, Py_ssize_t n_rows):
    """int32 column indices of the derivative operators' CSR layout: each row's neighbours,
    then the row itself."""
    ptr, idx = _csr(ptr, idx, n_rows, 2 ** 31 - 1)
    cols = np.empty(idx.shape[0] + n_rows, dtype=np.int32)
    if n_rows == 0:
        return cols
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef int32_t[::1] c = cols
    with nogil:
        fpm_operator_pattern(n_rows, &p[0], &j[0], &c[0])
    return cols


def wls_poisson(points, ptr, idx, Py_ssize_t n_rows, double h, double alpha, normal, row_kind,
                weights=None):
    """(coef, c_lap, c_neu, c_abs): the WLS Poisson rows, p_i = sum coef p_j + c_lap h^2 f
    + c_neu h g, and each row's sum of |coef|."""
    cdef double[:, ::1] x = _points(points)
    ptr, idx = _csr(ptr, idx, n_rows, x.shape[0])
    cdef const double *given = _given(weights, idx.shape[0])
    cdef int dim = <int>x.shape[1]
    normal_a = np.ascontiguousarray(normal, dtype=np.float64).reshape(n_rows, dim)
    kind_a = np.ascontiguousarray(row_kind, dtype=np.int8).reshape(n_rows)
    coef = np.zeros(idx.shape[0], dtype=np.float64)
    c_lap = np.zeros(n_rows, dtype=np.float64)
    c_neu = np.zeros(n_rows, dtype=np.float64)
    c_abs = np.zeros(n_rows, dtype=np.float64)
    if idx.shape[0] == 0:
        return coef, c_lap, c_neu, c_abs
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx
    cdef double[:, ::1] nrm = normal_a
    cdef int8_t[::1] kind = kind_a
    cdef double[::1] c = coef
    cdef double[::1] cl = c_lap
    cdef double[::1] cn = c_neu
    cdef double[::1] ca = c_abs
    cdef int err
    with nogil:
        err = fpm_wls_poisson(dim, n_rows, &x[0, 0], &p[0], &j[0], given, h, alpha, &nrm[0, 0],
                              &kind[0], &c[0], &cl[0], &cn[0], &ca[0])
    _check(err)
    return coef, c_lap, c_neu, c_abs


def free_surface(points, rows, ptr, idx, role, normal, double radius, double wall_margin=0.0):
    """int8 flags: 1 where the empty-circle test puts points[rows[r]] on the free surface.
    Neighbours of row r: idx[ptr[r]:ptr[r+1]]; role per point: 1 blocks, 2 wall, 0 ignored;
    circle centres stay wall_margin inside the walls' tangent lines."""
    cdef double[:, ::1] x = _points(points)
    rows_a = np.ascontiguousarray(rows, dtype=np.int64)
    ptr, idx = _csr(ptr, idx, rows_a.shape[0], x.shape[0])
    role_a = np.ascontiguousarray(role, dtype=np.int8)
    normal_a = np.ascontiguousarray(normal, dtype=np.float64).reshape(x.shape[0], 2)
    flag = np.zeros(rows_a.shape[0], dtype=np.int8)
    if rows_a.shape[0] == 0:
        return flag
    if x.shape[1] != 2:
        raise ValueError("the free-surface test is 2D")
    cdef int64_t[::1] r = rows_a
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef int8_t[::1] ro = role_a
    cdef double[:, ::1] nr = normal_a
    cdef int8_t[::1] f = flag
    cdef int err
    with nogil:
        err = fpm_free_surface(r.shape[0], &r[0], &x[0, 0], &p[0], &j[0], &ro[0], &nr[0, 0],
                               radius, wall_margin, &f[0])
    _check(err)
    return flag


def sor_sweep(indptr, indices, coef, rhs, double omega, p, bint checked=True):
    """One Gauss-Seidel (SOR) sweep of p = C p + rhs in place over the len(rhs) rows of the CSR
    matrix C (indptr, indices, coef: int64, int32, float64, contiguous); p (float64, in place)
    holds the rows' values first, then the other columns'. Returns sum |change|. checked=False
    skips the check of the column indices (for repeated sweeps of a matrix checked once)."""
    cdef int64_t[::1] ptr = indptr
    cdef int32_t[::1] idx = indices
    cdef double[::1] c = coef
    cdef double[::1] d = rhs
    cdef double[::1] values = p
    cdef int64_t n = d.shape[0]
    cdef int64_t k
    cdef double changed
    if ptr.shape[0] != n + 1 or idx.shape[0] < ptr[n] or c.shape[0] < ptr[n] or values.shape[0] < n:
        raise ValueError("sor_sweep: inconsistent CSR matrix, right side or values")
    if n == 0:
        return 0.0
    if checked:
        for k in range(ptr[n]):
            if idx[k] < 0 or idx[k] >= values.shape[0]:
                raise ValueError("sor_sweep: a column index beyond the values")
    with nogil:
        changed = fpm_sor_sweep(n, &ptr[0], &idx[0] if ptr[n] > 0 else NULL,
                                &c[0] if ptr[n] > 0 else NULL, &d[0], omega, &values[0])
    return changed


def global_csr(indptr, indices, coef, local_to_global, row_offset, owned=None):
    """(indptr, columns, values) of I - C in global numbering with int32 indices (PETSc's CSR):
    the rows of the CSR matrix C (indptr, indices, coef) with local columns, local_to_global
    the global index of each local column, row_offset the global index of the first row; each
    row's entries -C and its diagonal 1 (not among them), in increasing columns. With `owned`
    = (lo, hi), the rank's own columns: ((indptr, columns - lo, values) of those,
    (indptr, columns, values) of the others), PETSc's split CSR of a distributed matrix."""
    ptr, idx = _csr(indptr, indices, len(indptr) - 1, len(local_to_global))
    cdef int64_t n = ptr.shape[0] - 1
    values_in = np.ascontiguousarray(coef, dtype=np.float64)
    l2g = np.ascontiguousarray(local_to_global, dtype=np.int64)
    if values_in.shape[0] != idx.shape[0]:
        raise ValueError("global_csr: one coefficient per column index")
    if l2g.shape[0] and (l2g.min() < 0 or l2g.max() >= 2 ** 31 - 1 or
                         row_offset + n >= 2 ** 31 - 1):
        raise ValueError("global_csr: global indices beyond 32 bits")
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef double[::1] c = values_in if idx.shape[0] else np.zeros(1)
    cdef int64_t[::1] g = l2g if l2g.shape[0] else np.zeros(1, np.int64)
    cdef int64_t offset = row_offset, nnz = idx.shape[0]
    if owned is not None:
        return _global_csr_split(n, p, j, c, g, offset, nnz, owned)
    out_ptr = np.zeros(n + 1, dtype=np.int32)
    out_cols = np.empty(nnz + n, dtype=np.int32)
    out_vals = np.empty(nnz + n, dtype=np.float64)
    if n == 0:
        return out_ptr, out_cols, out_vals
    cdef int32_t[::1] op = out_ptr
    cdef int32_t[::1] oc = out_cols
    cdef double[::1] ov = out_vals
    with nogil:
        fpm_global_csr(n, &p[0], &j[0], &c[0], &g[0], offset, &op[0], &oc[0], &ov[0])
    return out_ptr, out_cols, out_vals


cdef _global_csr_split(int64_t n, int64_t[::1] p, int32_t[::1] j, double[::1] c, int64_t[::1] g,
                       int64_t offset, int64_t nnz, owned):
    cdef int64_t lo = owned[0], hi = owned[1], nd = n
    if nnz:
        with nogil:
            nd += fpm_count_owned_columns(nnz, &j[0], &g[0], lo, hi)
    dptr, optr = np.zeros(n + 1, dtype=np.int32), np.zeros(n + 1, dtype=np.int32)
    dcols, dvals = np.empty(nd, dtype=np.int32), np.empty(nd, dtype=np.float64)
    ocols = np.empty(nnz + n - nd, dtype=np.int32)
    ovals = np.empty(nnz + n - nd, dtype=np.float64)
    if n == 0:
        return (dptr, dcols, dvals), (optr, ocols, ovals)
    cdef int32_t[::1] dp = dptr
    cdef int32_t[::1] op = optr
    cdef int32_t[::1] dc = dcols
    cdef double[::1] dv = dvals
    cdef int32_t[::1] oc = ocols if ocols.shape[0] else np.zeros(1, np.int32)
    cdef double[::1] ov = ovals if ovals.shape[0] else np.zeros(1)
    cdef int err
    with nogil:
        err = fpm_global_csr_split(n, &p[0], &j[0], &c[0], &g[0], offset, lo, hi, &dp[0],
                                   &dc[0], &dv[0], &op[0], &oc[0], &ov[0])
    _check(err)
    return (dptr, dcols, dvals), (optr, ocols, ovals)


def nearest_segment(points, starts, ends):
    """(side, distance, normal) of each point's nearest segment starts[s] -> ends[s] (2D): the
    signed distance behind it (> 0 behind, on its right), the distance, its outward unit normal
    (the edge turned clockwise); a later segment replaces an earlier one only where it is
    closer by more than 1e-12; -inf, inf and 0 without segments."""
    cdef double[:, ::1] x = _points(points)
    a_arr = np.ascontiguousarray(starts, dtype=np.float64).reshape(-1, 2)
    b_arr = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1, 2)
    if x.shape[1] != 2 or a_arr.shape[0] != b_arr.shape[0]:
        raise ValueError("nearest_segment: 2D points and as many segment starts as ends")
    cdef int64_t n = x.shape[0]
    side = np.empty(n, dtype=np.float64)
    distance = np.empty(n, dtype=np.float64)
    normal = np.empty((n, 2), dtype=np.float64)
    if n == 0:
        return side, distance, normal
    cdef double[:, ::1] a = a_arr if a_arr.shape[0] else np.zeros((1, 2))
    cdef double[:, ::1] b = b_arr if b_arr.shape[0] else np.zeros((1, 2))
    cdef double[::1] sd = side
    cdef double[::1] ds = distance
    cdef double[:, ::1] nr = normal
    cdef int64_t n_seg = a_arr.shape[0]
    cdef int err
    with nogil:
        err = fpm_nearest_segment(n, &x[0, 0], n_seg, &a[0, 0], &b[0, 0], &sd[0], &ds[0],
                                  &nr[0, 0])
    _check(err)
    return side, distance, normal


def delaunay_stars(points, ptr, idx, Py_ssize_t n_rows, Py_ssize_t n_emit, double emit_radius,
                   double reach_radius):
    """(reach, triangles): from each row's Voronoi cell among its listed neighbours (every
    point within 2 emit_radius), the Delaunay triangles of circumradius at most emit_radius at
    the rows below n_emit, each listed once by its lowest corner (int32, t x 3), and int8 flags
    of the rows with a cell reaching farther than reach_radius."""
    cdef double[:, ::1] x = _points(points)
    if x.shape[1] != 2:
        raise ValueError("the Delaunay stars are 2D")
    if n_emit < 0 or n_emit > n_rows or n_rows > x.shape[0]:
        raise ValueError("n_emit <= n_rows <= len(points) is needed")
    ptr, idx = _csr(ptr, idx, n_rows, x.shape[0])
    reach = np.zeros(n_rows, dtype=np.int8)
    if n_rows == 0:
        return reach, np.zeros((0, 3), dtype=np.int32)
    cdef int64_t[::1] p = ptr
    cdef int32_t[::1] j = idx if idx.shape[0] else np.zeros(1, np.int32)
    cdef int8_t[::1] f = reach
    cdef int32_t *raw = NULL
    cdef int64_t count = 0
    cdef int err
    with nogil:
        err = fpm_delaunay_stars(n_rows, n_emit, &x[0, 0], &p[0], &j[0], emit_radius,
                                 reach_radius, &f[0], &count, &raw)
    _check(err)
    triangles = np.empty((count, 3), dtype=np.int32)
    cdef int32_t[:, ::1] t = triangles
    if count > 0:
        memcpy(&t[0, 0], raw, count * 3 * sizeof(int32_t))
    fpm_free(raw)
    return reach, triangles
