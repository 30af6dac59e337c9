"""NumPy reference implementations of the compiled kernels (same signatures and results).

Written for clarity, not speed: the tests compare the compiled kernels against them, and the
stencil benchmark measures how much faster the compiled ones are.
"""
import numpy as np
from scipy.spatial import Delaunay, cKDTree

from .taylor import monomials, weight


def _csr_from_lists(rows):
    ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(r) for r in rows])
    idx = np.concatenate([np.asarray(r, dtype=np.int32) for r in rows]) if rows else \
        np.zeros(0, np.int32)
    return ptr, idx  # 32-bit local indices, as the compiled kernels


def neighbours(points, n_query, radius):
    """CSR (ptr, idx) of the neighbours within radius of points[:n_query], self excluded."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or n_query == 0:
        return np.zeros(n_query + 1, np.int64), np.zeros(0, np.int64)
    rows = cKDTree(points).query_ball_point(points[:n_query], radius)
    return _csr_from_lists([[j for j in r if j != i] for i, r in enumerate(rows)])


def neighbours_of(points, query, radius):
    """CSR (ptr, idx) of the points within radius of each query point."""
    points = np.asarray(points, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    if len(points) == 0 or len(query) == 0:
        return np.zeros(len(query) + 1, np.int64), np.zeros(0, np.int64)
    return _csr_from_lists(list(cKDTree(points).query_ball_point(query, radius)))


def _pinv_sym(a, rel):
    ev, v = np.linalg.eigh(a)
    keep = ev > rel * ev.max() if ev.size else ev
    inv = (v[:, keep] / ev[keep]) @ v[:, keep].T
    return inv, ev.min()


def _offsets(points, i, nbrs, h, alpha):
    d = (points[nbrs] - points[i]) / h
    return d, weight(np.einsum("ij,ij->i", d, d), alpha)


def neighbour_weights(points, ptr, idx, n_rows, h, alpha):
    """The WLS weight of every neighbour entry: weight(|x_j - x_i|^2 / h^2)."""
    points = np.asarray(points, dtype=np.float64)
    rows = np.repeat(np.arange(n_rows), np.diff(np.asarray(ptr)))
    d = (points[np.asarray(idx)] - points[rows]) / h
    return weight(np.einsum("ij,ij->i", d, d), alpha)


def derivative_weights(dim, h, all_second):
    """(n_ops, n_monomials) map from the fitted scaled unknowns to the output operators: the
    gradient components, then the Laplacian or (all_second) each second derivative."""
    nm = 5 if dim == 2 else 9
    ops = np.zeros((nm if all_second else dim + 1, nm))
    ops[np.arange(dim), np.arange(dim)] = 1.0 / h
    if all_second:
        ops[np.arange(dim, nm), np.arange(dim, nm)] = 1.0 / h ** 2
    else:
        ops[dim, [2, 4] if dim == 2 else [3, 6, 8]] = 1.0 / h ** 2
    return ops


def wls_derivatives(points, ptr, idx, n_rows, h, alpha, eig_floor, all_second=False,
                    weights=None, eig_cap=np.inf):
    """(data, min_eig): operator o's coefficient of neighbour entry k of row i at
    data[o][k + i], the row's diagonal (minus their sum) at data[o][ptr[i + 1] + i]; min_eig the
    smallest eigenvalue of the normalised moment matrix, at most eig_cap. (`weights`,
    neighbour_weights' of the lists, is the compiled kernel's shortcut: the twin computes the
    same.)"""
    points = np.asarray(points, dtype=np.float64)
    ops = derivative_weights(points.shape[1], h, all_second)
    data = np.zeros((len(ops), len(idx) + n_rows))
    min_eig = np.zeros(n_rows)
    for i in range(n_rows):
        if ptr[i + 1] == ptr[i]:
            continue
        d, w = _offsets(points, i, idx[ptr[i]:ptr[i + 1]], h, alpha)
        m = monomials(d)
        w = w / w.sum()
        inv, min_eig[i] = _pinv_sym((m * w[:, None]).T @ m, 1e-14)
        if min_eig[i] > eig_floor:
            coef = w[:, None] * (m @ inv @ ops.T)  # (neighbours, n_ops)
            data[:, ptr[i] + i:ptr[i + 1] + i] = coef.T
            data[:, ptr[i + 1] + i] = -coef.sum(axis=0)
    return list(data), np.minimum(min_eig, eig_cap)


def wls_quality(points, ptr, idx, n_rows, h, alpha, weights=None, eig_cap=np.inf):
    """The min_eig of wls_derivatives alone."""
    return wls_derivatives(points, ptr, idx, n_rows, h, alpha, np.inf, eig_cap=eig_cap)[1]


def count_marked(ptr, idx, n_rows, marked):
    """How many neighbours of each row are marked in the local mask `marked` (int64)."""
    rows = np.repeat(np.arange(n_rows), np.diff(ptr))
    return np.bincount(rows[np.asarray(marked, dtype=bool)[idx]], minlength=n_rows)


def marked_range(ptr, idx, n_rows, marked, values):
    """(lo, hi): the least and the largest of the local field `values` over each row itself and
    its neighbours marked in the local mask `marked`."""
    values = np.asarray(values, dtype=np.float64)
    lo, hi = values[:n_rows].copy(), values[:n_rows].copy()
    keep = np.asarray(marked, dtype=bool)[idx]
    rows = np.repeat(np.arange(n_rows), np.diff(ptr))[keep]
    picked = values[idx[keep]]
    np.minimum.at(lo, rows, picked)
    np.maximum.at(hi, rows, picked)
    return lo, hi


def keep_entries(ptr, idx, n_rows, keep, by_column=False):
    """(ptr, idx) of the lists with only the entries of the mask `keep` (one per entry), or
    with `by_column` those whose neighbour is marked in it (one per local particle)."""
    keep = np.asarray(keep, dtype=bool)
    keep = keep[np.asarray(idx)] if by_column else keep
    rows = row_of(ptr, n_rows)[keep]
    return (np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n_rows))]).astype(np.int64),
            np.asarray(idx)[keep].astype(np.int32))


def row_of(ptr, n_rows):
    """int32: the row of every entry of the CSR lists with row offsets ptr."""
    return np.repeat(np.arange(n_rows, dtype=np.int32), np.diff(ptr))


def operator_pattern(ptr, idx, n_rows):
    """int32 column indices of the derivative operators' CSR layout: each row's neighbours,
    then the row itself."""
    rows = np.repeat(np.arange(n_rows), np.diff(ptr))
    cols = np.empty(len(idx) + n_rows, dtype=np.int32)
    cols[np.arange(len(idx)) + rows] = idx
    cols[np.asarray(ptr[1:]) + np.arange(n_rows)] = np.arange(n_rows)
    return cols


def wls_poisson(points, ptr, idx, n_rows, h, alpha, normal, row_kind, weights=None):
    """(coef, c_lap, c_neu, c_abs): the fitted centre value p_i = sum coef p_j + c_lap h^2 f
    + c_neu h g from the neighbours' Taylor rows and the Laplacian (and, on kind 1, Neumann)
    constraint rows (none on kind 3: the plain fit; nothing on kind 2), and each row's sum of
    |coef|. Given `weights` (one per entry) replace the computed ones (wls.fit_values zeroes
    some)."""
    points = np.asarray(points, dtype=np.float64)
    dim = points.shape[1]
    nu = 6 if dim == 2 else 10
    coef = np.zeros(len(idx))
    c_lap = np.zeros(n_rows)
    c_neu = np.zeros(n_rows)
    c_abs = np.zeros(n_rows)
    lap_row = np.zeros(nu)
    lap_row[[3, 5] if dim == 2 else [4, 7, 9]] = 1.0
    normal = np.asarray(normal, dtype=np.float64).reshape(n_rows, dim)
    for i in range(n_rows):
        if row_kind[i] == 2:
            continue
        rows = slice(ptr[i], ptr[i + 1])
        d, w = _offsets(points, i, idx[rows], h, alpha)
        if weights is not None:
            w = np.asarray(weights[rows], dtype=np.float64)
        m = np.hstack([np.ones((len(d), 1)), monomials(d)])
        lap = np.zeros(nu) if row_kind[i] == 3 else lap_row
        neu = np.zeros(nu)
        if row_kind[i] == 1:
            neu[1:1 + dim] = normal[i]
        a = (m * w[:, None]).T @ m + np.outer(lap, lap) + np.outer(neu, neu)
        inv, _ = _pinv_sym(a, 1e-13)
        coef[rows] = w * (m @ inv[0])
        c_lap[i] = inv[0] @ lap
        c_neu[i] = inv[0] @ neu
        c_abs[i] = np.abs(coef[rows]).sum()
    return coef, c_lap, c_neu, c_abs


def free_surface(points, rows, ptr, idx, role, normal, radius, wall_margin=0.0):
    """The empty-circle test, one row at a time: the directions u for which the circle centred
    at x_i + radius u contains a blocking neighbour, or has its centre beyond a wall's tangent
    line moved wall_margin into the fluid, are arcs;
    x_i is on the free surface when they leave a gap."""
    points = np.asarray(points, dtype=np.float64)
    flag = np.zeros(len(rows), dtype=np.int8)
    for r, i in enumerate(rows):
        arcs = []
        for j in idx[ptr[r]:ptr[r + 1]]:
            d = points[j] - points[i]
            if role[j] == 1:
                dist = np.hypot(*d)
                if dist >= 2 * radius or dist <= 1e-12 * radius:
                    continue
                centre, half = np.arctan2(d[1], d[0]), np.arccos(dist / (2 * radius))
            elif role[j] == 2:
                depth = d @ normal[j] - wall_margin
                if depth >= radius:
                    continue
                centre = np.arctan2(normal[j][1], normal[j][0])
                half = np.pi if depth / radius <= -1 else np.arccos(depth / radius)
            else:
                continue
            start = (centre - half) % (2 * np.pi)
            arcs.append((start, start + 2 * half))
        flag[r] = _gap(arcs)
    return flag


def _gap(arcs):
    """True when arcs (start in [0, 2 pi), end > start) leave part of the circle uncovered."""
    if any(end - start >= 2 * np.pi for start, end in arcs):
        return False
    reach = max([end - 2 * np.pi for _, end in arcs if end > 2 * np.pi], default=0.0)
    for start, end in sorted(arcs):
        if start > reach:
            return True
        reach = max(reach, end)
    return reach < 2 * np.pi


def sor_sweep(indptr, indices, coef, rhs, omega, p, checked=True):
    """One Gauss-Seidel (SOR) sweep of p = C p + rhs in place, row by row; sum |change|."""
    changed = 0.0
    for i in range(len(rhs)):
        k = slice(indptr[i], indptr[i + 1])
        step = omega * (coef[k] @ p[indices[k]] + rhs[i] - p[i])
        p[i] += step
        changed += abs(step)
    return changed


def global_csr(indptr, indices, coef, local_to_global, row_offset, owned=None):
    """(indptr, columns, values) of I - C in global numbering, int32 indices: each row's
    entries -C and its diagonal 1, in increasing columns; with `owned` = (lo, hi) split into
    those columns (local to lo) and the others (_split_columns)."""
    indptr = np.asarray(indptr, dtype=np.int64)
    n = len(indptr) - 1
    rows = np.concatenate([np.repeat(np.arange(n), np.diff(indptr)), np.arange(n)])
    cols = np.concatenate([np.asarray(local_to_global, dtype=np.int64)[np.asarray(indices)],
                           row_offset + np.arange(n)])
    vals = np.concatenate([-np.asarray(coef, dtype=np.float64), np.ones(n)])
    order = np.lexsort((cols, rows))
    csr = (indptr + np.arange(n + 1)).astype(np.int32), cols[order].astype(np.int32), vals[order]
    return csr if owned is None else _split_columns(*csr, *owned)


def _split_columns(indptr, columns, values, lo, hi):
    """((indptr, columns - lo, values), (indptr, columns, values)): the entries of the columns
    [lo, hi) and the others, each row in its given order."""
    indptr = np.asarray(indptr, dtype=np.int64)
    columns, values = np.asarray(columns, dtype=np.int64), np.asarray(values, dtype=np.float64)
    rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    own = (columns >= lo) & (columns < hi)
    parts = []
    for mask, shift in ((own, lo), (~own, 0)):
        counts = np.bincount(rows[mask], minlength=len(indptr) - 1)
        parts.append((np.concatenate([[0], np.cumsum(counts)]).astype(np.int32),
                      (columns[mask] - shift).astype(np.int32), values[mask]))
    return tuple(parts)


def nearest_segment(points, starts, ends):
    """(side, distance, normal) of each point's nearest segment, a loop over the segments in
    order (a later one replaces an earlier one only where it is closer by more than 1e-12)."""
    x = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    side = np.full(len(x), -np.inf)
    nearest = np.full(len(x), np.inf)
    normal = np.zeros_like(x)
    for a, b in zip(np.asarray(starts, dtype=np.float64).reshape(-1, 2),
                    np.asarray(ends, dtype=np.float64).reshape(-1, 2)):
        edge = b - a
        t = np.clip(((x - a) @ edge) / (edge @ edge), 0.0, 1.0)
        offset = x - (a + t[:, None] * edge)
        distance = np.linalg.norm(offset, axis=1)
        outward = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)
        closer = distance < nearest - 1e-12
        side = np.where(closer, offset @ outward, side)
        normal[closer] = outward
        nearest = np.minimum(nearest, distance)
    return side, nearest, normal


def delaunay_stars(points, ptr, idx, n_rows, n_emit, emit_radius, reach_radius):
    """(reach, triangles) from each row's own Delaunay triangulation of itself and its listed
    neighbours: its triangles of circumradius at most emit_radius at the rows below n_emit, each
    listed by its lowest corner, and the rows with a triangle of larger circumradius than
    reach_radius or on that triangulation's hull (an unbounded Voronoi cell), or with a
    circumcentre beyond the compiled kernel's square of half-width 2 emit_radius."""
    points = np.asarray(points, dtype=np.float64)
    reach = np.zeros(n_rows, dtype=np.int8)
    found = []
    for i in range(n_rows):
        local = np.concatenate([[i], idx[ptr[i]:ptr[i + 1]]]).astype(np.int64)
        if len(local) < 3:
            reach[i] = 1
            continue
        mesh = Delaunay(points[local])
        star = mesh.simplices[(mesh.simplices == 0).any(axis=1)]
        corners = points[local[star]]
        a, b = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        d = 2 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        aa, bb = (a * a).sum(axis=1), (b * b).sum(axis=1)
        centre = corners[:, 0] + np.stack([(b[:, 1] * aa - a[:, 1] * bb) / d,
                                           (a[:, 0] * bb - b[:, 0] * aa) / d], axis=1)
        offset = centre - points[i]
        radius = np.hypot(offset[:, 0], offset[:, 1])
        reach[i] = (radius > reach_radius).any() or (mesh.convex_hull == 0).any() or \
            (np.abs(offset) > 2 * emit_radius).any()
        if i < n_emit:
            for t in local[star[radius <= emit_radius]]:
                if (t >= i).all():
                    found.append(np.sort(t))
    triangles = np.array(found, dtype=np.int32).reshape(-1, 3)
    return reach, triangles
