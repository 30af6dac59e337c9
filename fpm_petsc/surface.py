"""Free surface: detection by the empty-circle test, outward normals, curvature by circle fits.

Sign convention (DESIGN.md section 1): kappa > 0 where the fluid is convex (a drop), so that at
rest p_inside - p0 = sigma kappa.
"""
import numpy as np

from .kernels import get as kernels
from .kernels.reference import weight


def detect(x_local, rows, blocks, walls, wall_normal, radius, backend="compiled"):
    """Flags (bool per row) of the particles x_local[rows] on the free surface: a circle of
    `radius` (beta h) with the particle on its rim holds no blocking (fluid) particle and has its
    centre on the fluid side of the walls (local)."""
    rows = np.asarray(rows, dtype=np.int64)
    role = np.zeros(len(x_local), dtype=np.int8)
    role[blocks] = 1
    role[walls] = 2
    k = kernels(backend)
    ptr, idx = k.neighbours_of(x_local, x_local[rows], 2.0 * radius)
    return k.free_surface(x_local, rows, ptr, idx, role, wall_normal, radius).astype(bool)


def moment_normals(x_local, neighbours, fluid_local, h, alpha=6.0):
    """Unit vectors pointing away from the weighted mean of each owned particle's fluid
    neighbours, n_i = -sum_j w_ij (x_j - x_i) / |...| (zero where that sum vanishes)."""
    rows = neighbours.rows()
    keep = fluid_local[neighbours.idx]
    d = x_local[neighbours.idx[keep]] - x_local[rows[keep]]
    w = weight((d * d).sum(axis=1) / h ** 2, alpha)
    m = np.zeros((neighbours.n_rows, x_local.shape[1]))
    np.add.at(m, rows[keep], -w[:, None] * d)
    length = np.linalg.norm(m, axis=1)
    return np.where(length[:, None] > 0, m / np.maximum(length, 1e-300)[:, None], 0.0)


def circle_fit(points, weights):
    """(kappa, gradient) of the homogeneous weighted fit a (x^2 + y^2) + D x + E y + F = 0 through
    points given relative to the particle (which is the origin): kappa = 2a / sqrt(D^2 + E^2 -
    4aF) up to sign, and the implicit function's gradient (D, E) at the origin. A straight
    stretch gives a = 0, hence kappa = 0, without a special case."""
    m = np.stack([(points ** 2).sum(axis=1), points[:, 0], points[:, 1], np.ones(len(points))],
                 axis=1) * np.sqrt(weights)[:, None]
    _, _, vt = np.linalg.svd(m, full_matrices=False)
    a, d, e, f = vt[-1]
    disc = d * d + e * e - 4 * a * f
    if disc <= 0:
        return 0.0, np.array([d, e])
    return 2 * a / np.sqrt(disc), np.array([d, e])


def curvature(x_local, neighbours, surface_local, normal_local, h, alpha=6.0):
    """(kappa, normal) of each owned free-surface particle by a circle fit through it and its
    surface neighbours whose normals agree with its own (n_i . n_j > 0, so that two facing
    surfaces are not fitted together). Rows with fewer than 3 such neighbours keep kappa = 0 and
    their normal. Other rows get zeros."""
    n = neighbours.n_rows
    kappa = np.zeros(n)
    normal = normal_local[:n].copy()
    for i in np.flatnonzero(surface_local[:n]):
        j = neighbours.idx[neighbours.ptr[i]:neighbours.ptr[i + 1]]
        j = j[surface_local[j] & ((normal_local[j] @ normal_local[i]) > 0)]
        if len(j) < 3:
            continue
        d = np.concatenate([[np.zeros(2)], (x_local[j] - x_local[i]) / h])
        w = weight((d * d).sum(axis=1), alpha)
        k, gradient = circle_fit(d, w)
        # Orient: the fitted normal points out of the fluid like the moment normal; kappa > 0
        # where the circle's centre lies inside the fluid (a convex surface).
        length = np.linalg.norm(gradient)
        if length > 0:
            gradient /= length
            if gradient @ normal_local[i] < 0:
                gradient = -gradient
            normal[i] = gradient
        kappa[i] = _signed_curvature(d, w, normal[i], abs(k)) / h
    return kappa, normal


def _signed_curvature(d, w, n, magnitude):
    """+magnitude where the surface bends away from the outward normal (convex fluid)."""
    # Neighbours of a convex surface lie behind the tangent line: mean of d . n < 0.
    side = (w[1:] * (d[1:] @ n)).sum()
    return magnitude if side < 0 else -magnitude
