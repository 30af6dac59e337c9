"""Free surface: detection by the empty-circle test, outward normals, curvature by circle fits.

Sign convention (docs/method.md): kappa > 0 where the fluid is convex (a drop), so that at
rest p_inside - p0 = sigma kappa.
"""
import numpy as np
from scipy.spatial import cKDTree

from .kernels import get as kernels
from .kernels.taylor import weight

SURFACE_TOLERANCE = 0.25  # spacings a point may lie beyond a surface particle's tangent in fluid
AHEAD = 0.5  # cos 60 degrees: a point within 60 degrees of a surface particle's normal is ahead
HEAD_ON = 0.866  # cos 30 degrees: a wall whose normal is this close to a surface's faces it
WALL_CONTACT = 1.5  # spacings: a surface this close to a wall particle ahead of it meets the wall


def detect(x_local, rows, blocks, walls, wall_normal, radius, wall_margin=0.0,
           backend="compiled"):
    """Flags (bool per row) of the particles x_local[rows] on the free surface: a circle of
    `radius` (beta h) with the particle on its rim holds no blocking (fluid) particle and has its
    centre on the fluid side of the walls, at least wall_margin from their lines (local).
    First with the neighbours within the radius alone (a quarter of those within 2 radii, which
    can block): a row they cover is inside, whatever the farther ones; the rows they leave open
    are tested again with every neighbour within 2 radii."""
    rows = np.asarray(rows, dtype=np.int64)
    role = np.zeros(len(x_local), dtype=np.int8)
    role[blocks] = 1
    role[walls] = 2
    k = kernels(backend)
    ptr, idx = k.neighbours_of(x_local, x_local[rows], radius)
    flags = k.free_surface(x_local, rows, ptr, idx, role, wall_normal, radius,
                           wall_margin).astype(bool)
    still_open = np.flatnonzero(flags)
    if len(still_open):
        ptr, idx = k.neighbours_of(x_local, x_local[rows[still_open]], 2.0 * radius)
        flags[still_open] = k.free_surface(x_local, rows[still_open], ptr, idx, role,
                                           wall_normal, radius, wall_margin)
    return flags


def facing_particles(x_local, rows, normals, others_local, distance, condition=None):
    """True for each particle x_local[rows] with one of the particles marked in others_local
    closer than `distance` ahead of it: in the 60-degree cone around its outward normal
    (normals, one per row); condition(k, found), where given, is a further test of the local
    indices `found` for row k (a mask)."""
    rows = np.asarray(rows, dtype=np.int64)
    others = np.flatnonzero(others_local)
    facing = np.zeros(len(rows), dtype=bool)
    if not len(rows) or not len(others):
        return facing
    near = cKDTree(x_local[others]).query_ball_point(x_local[rows], distance)
    for k, (i, found) in enumerate(zip(rows, near)):
        found = others[found]
        d = x_local[found] - x_local[i]
        length = np.linalg.norm(d, axis=1)
        ahead = (d @ normals[k] > AHEAD * length) & (length > 0)
        if condition is not None:
            ahead &= condition(k, found)
        facing[k] = ahead.any()
    return facing


def facing_walls(x_local, rows, normals, velocities, walls_local, wall_normals_local, distance):
    """True for each particle x_local[rows] coming at a wall: a wall particle (marked in
    walls_local) closer than `distance` ahead of it (facing_particles) whose wall faces it (the
    wall's outward normal, out of the fluid and into the wall, within 30 degrees of the
    particle's: n_i . n_w > cos 30) and which it moves towards (v_i . n_w > 0; the walls are at
    rest). A surface sliding along a wall does not come at it: the dam break's front on the
    floor, whose tip particles' normals point down and forward."""
    def coming(k, found):
        wall_normal = wall_normals_local[found]
        return (wall_normal @ normals[k] > HEAD_ON) & (wall_normal @ velocities[k] > 0.0)
    return facing_particles(x_local, rows, normals, walls_local, distance, coming)


def across_surface(x_local, neighbours, fluid_local, surface_local, normal_local):
    """True for each neighbour entry (a mask over the lists' idx) of fluid particles that a free
    surface separates: one of them a surface particle and the other ahead of it, in the
    60-degree cone around its outward normal, (x_j - x_i) . n_i > cos 60 |x_j - x_i|; or two
    surface particles that face each other, each on the other's gas side ((x_j - x_i) . n_i > 0
    and (x_i - x_j) . n_j > 0) with normals more than 60 degrees apart (n_i . n_j < cos 60),
    at any angle to their normals (with the cone asked of them too, pairs across a gap more
    than 60 degrees off the normal stayed, and two approaching drops gained 0.2-0.8% of their
    kinetic energy before contact: docs/design-notes.md). Two particles along one surface are
    kept, where at a front or a bend the one behind has the one ahead in its cone. Such a pair
    lies across a gas gap (two drops before they touch): inside one body nothing is ahead of a
    surface particle."""
    n = neighbours.n_rows
    apart = np.zeros(len(neighbours.idx), dtype=bool)
    of_surface_rows, _ = neighbours.entries(np.flatnonzero(surface_local[:n]))
    pairs = np.union1d(of_surface_rows, np.flatnonzero(surface_local[neighbours.idx]))
    i, j = neighbours.rows()[pairs], neighbours.idx[pairs]
    pairs, i, j = (a[fluid_local[i] & fluid_local[j]] for a in (pairs, i, j))
    d = x_local[j] - x_local[i]
    ahead_i = np.einsum("ij,ij->i", d, normal_local[i])  # of j, along n_i (0 off the surface)
    ahead_j = -np.einsum("ij,ij->i", d, normal_local[j])
    cone = AHEAD * np.linalg.norm(d, axis=1)
    in_cone = (surface_local[i] & (ahead_i > cone)) | (surface_local[j] & (ahead_j > cone))
    both = surface_local[i] & surface_local[j]
    facing = (ahead_i > 0) & (ahead_j > 0) & (
        np.einsum("ij,ij->i", normal_local[i], normal_local[j]) < AHEAD)
    apart[pairs] = np.where(both, facing, in_cone)
    return apart


def beyond_surface(points, corners, surface, normals, tolerance):
    """True for each point q_t lying beyond the tangent line of one of its triangle's
    free-surface corners, (q_t - x_tk) . n_tk > tolerance, i.e. outside the fluid (points (t, 2),
    corners and normals (t, 3, 2), surface (t, 3) flags)."""
    distance = np.einsum("tkd,tkd->tk", points[:, None, :] - corners, normals)
    return (surface & (distance > tolerance)).any(axis=1)


def moment_normals(x_local, neighbours, fluid_local, h, alpha=6.0, rows=None):
    """Unit vectors pointing away from the weighted mean of each owned particle's fluid
    neighbours, n_i = -sum_j w_ij (x_j - x_i) / |...| (zero where that sum vanishes), of the
    owned particles of the mask `rows` (all by default; zero elsewhere)."""
    keep = fluid_local[neighbours.idx] if rows is None else \
        neighbours.entries_to(rows, fluid_local)  # the rows' own entries, in the lists' order
    row_of, idx = neighbours.rows()[keep], neighbours.idx[keep]
    d = x_local[idx] - x_local[row_of]
    w = weight((d * d).sum(axis=1) / h ** 2, alpha)
    m = -np.stack([np.bincount(row_of, weights=w * d[:, a], minlength=neighbours.n_rows)
                   for a in range(x_local.shape[1])], axis=1)
    length = np.linalg.norm(m, axis=1)
    return np.where(length[:, None] > 0, m / np.maximum(length, 1e-300)[:, None], 0.0)


def circle_fit(points, weights):
    """(kappa, gradient) of the homogeneous weighted fit a (x^2 + y^2) + D x + E y + F = 0 through
    points given relative to the particle (which is the origin): kappa = 2a / sqrt(D^2 + E^2 -
    4aF) up to sign, and the implicit function's gradient (D, E) at the origin. A straight
    stretch gives a = 0, hence kappa = 0, without a special case. Batched: points (..., k, 2),
    weights (..., k); rows of zero weight are padding."""
    m = np.stack([(points ** 2).sum(axis=-1), points[..., 0], points[..., 1],
                  np.ones(points.shape[:-1])], axis=-1) * np.sqrt(weights)[..., None]
    _, _, vt = np.linalg.svd(m, full_matrices=False)
    a, d, e, f = np.moveaxis(vt[..., -1, :], -1, 0)
    disc = d * d + e * e - 4 * a * f
    kappa = np.where(disc > 0, 2 * a / np.sqrt(np.maximum(disc, 1e-300)), 0.0)
    return kappa, np.stack([d, e], axis=-1)


def curvature(x_local, neighbours, surface_local, normal_local, h, alpha=6.0):
    """(kappa, normal) of each owned free-surface particle by a circle fit through it and its
    surface neighbours whose normals agree with its own (n_i . n_j > 0, so that two facing
    surfaces are not fitted together): the least-squares circle where there are 3 or more, the
    circle through the three points where there are 2 (a sparse stretch of the surface). Rows
    with fewer keep kappa = 0 and their normal. Other rows get zeros."""
    n = neighbours.n_rows
    kappa = np.zeros(n)
    normal = normal_local[:n].copy()
    rows = neighbours.rows()
    j = neighbours.idx
    use = surface_local[rows] & surface_local[j] & \
        (np.einsum("ij,ij->i", normal_local[j], normal_local[rows]) > 0)
    counts = np.bincount(rows[use], minlength=n)
    fitted = np.flatnonzero(surface_local[:n] & (counts >= 2))
    if not len(fitted):
        return kappa, normal
    slot = np.full(n, -1)
    slot[fitted] = np.arange(len(fitted))
    keep = use & (slot[rows] >= 0)
    width = counts[fitted].max() + 1
    points = np.zeros((len(fitted), width, 2))
    weights = np.zeros((len(fitted), width))
    weights[:, 0] = 1.0  # the particle itself, at the origin
    r, k = slot[rows[keep]], _rank_within(rows[keep]) + 1
    points[r, k] = (x_local[j[keep]] - x_local[rows[keep]]) / h
    weights[r, k] = weight((points[r, k] ** 2).sum(axis=1), alpha)
    fit, gradient = circle_fit(points, weights)
    length = np.linalg.norm(gradient, axis=1)
    ok = length > 0
    gradient[ok] /= length[ok, None]
    # Orient: the fitted normal points out of the fluid like the moment normal.
    flip = np.einsum("ij,ij->i", gradient, normal_local[fitted]) < 0
    gradient[flip] *= -1
    normal[fitted[ok]] = gradient[ok]
    # kappa > 0 where the surface bends away from the outward normal (a convex drop): the
    # neighbours then lie behind the tangent line.
    side = (weights[:, 1:] * np.einsum("rkc,rc->rk", points[:, 1:], normal[fitted])).sum(axis=1)
    kappa[fitted] = np.where(side < 0, 1.0, -1.0) * np.abs(fit) / h
    return kappa, normal


def _rank_within(sorted_rows):
    """0, 1, 2, ... within each run of equal values of a sorted array."""
    starts = np.flatnonzero(np.r_[True, sorted_rows[1:] != sorted_rows[:-1]])
    first = np.repeat(starts, np.diff(np.r_[starts, len(sorted_rows)]))
    return np.arange(len(sorted_rows)) - first
