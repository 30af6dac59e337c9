"""The compiled kernels agree with their NumPy reference implementations."""
import numpy as np
import pytest

from fpm_petsc.kernels import compiled, reference
from fpm_petsc.kernels.taylor import linear_fits
from fpm_petsc.wls import DIRICHLET, FIT, INTERIOR, NEUMANN

from clouds import random_points


def _cloud(dim, n=600, seed=5):
    return random_points(n, seed, dim=dim)


def _sorted_rows(ptr, idx):
    return [sorted(idx[ptr[i]:ptr[i + 1]]) for i in range(len(ptr) - 1)]


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_neighbours_match_reference(dim):
    x = _cloud(dim)
    radius = 0.12 if dim == 2 else 0.25
    n_query = len(x) - 50  # the last points play ghosts: neighbours, but no rows
    c = compiled.neighbours(x, n_query, radius)
    r = reference.neighbours(x, n_query, radius)
    assert np.array_equal(c[0], r[0])
    assert _sorted_rows(*c) == _sorted_rows(*r)
    q = random_points(40, 9, dim=dim) * 1.2 - 0.1  # partly outside the cloud's box
    assert _sorted_rows(*compiled.neighbours_of(x, q, radius)) == \
        _sorted_rows(*reference.neighbours_of(x, q, radius))


def test_neighbours_of_an_empty_cloud():
    ptr, idx = compiled.neighbours(np.zeros((0, 2)), 0, 0.1)
    assert ptr.tolist() == [0] and len(idx) == 0
    ptr, idx = compiled.neighbours_of(np.zeros((0, 2)), np.ones((3, 2)), 0.1)
    assert ptr.tolist() == [0, 0, 0, 0]


def _with_degenerate_rows(x, h):
    """x with a row of nearly collinear points (offsets across the line of 1e-6 h) and an
    exactly collinear one added far from it: their moment matrices are singular or nearly so."""
    dim = x.shape[1]
    k = np.arange(12)[:, None] * 0.2 * h
    line = np.zeros((12, dim))
    line[:, :1] = 3.0 + k
    line[:, 1] = 3.0 + 1e-6 * h * (np.arange(12) % 3)
    exact = line.copy()
    exact[:, 1] = 5.0
    return np.concatenate([x, line, exact])


@pytest.mark.parametrize("dim", [2, 3])
def test_a_capped_quality_is_the_smaller_of_the_eigenvalue_and_the_cap(dim):
    """eig_cap: min_eig = min(smallest eigenvalue, cap) (a row above the cap known from a
    Cholesky factorisation of A - cap I, no eigenvalue), the operators the same to the bit, the
    twin alike; a cap not above eig_floor leaves every eigenvalue exact."""
    h = 0.12 if dim == 2 else 0.3
    x = _with_degenerate_rows(_cloud(dim), h)
    ptr, idx = compiled.neighbours(x, len(x), h)
    exact = compiled.wls_quality(x, ptr, idx, len(x), h, 6.0)
    cap = float(np.median(exact))  # half the rows above it, half below
    capped = compiled.wls_quality(x, ptr, idx, len(x), h, 6.0, eig_cap=cap)
    assert (exact > cap).sum() > len(x) // 3 and (exact < cap).sum() > len(x) // 3
    np.testing.assert_array_equal(capped[exact < cap], exact[exact < cap])
    assert np.all(capped[exact > cap] == cap)
    np.testing.assert_allclose(capped, reference.wls_quality(x, ptr, idx, len(x), h, 6.0,
                                                             eig_cap=cap), rtol=1e-8, atol=1e-13)
    for all_second in (False, True):
        data, eig = compiled.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second)
        c_data, c_eig = compiled.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second,
                                                 eig_cap=cap)
        assert all(np.array_equal(a, b) for a, b in zip(data, c_data))
        np.testing.assert_array_equal(c_eig, capped)
        r_eig = reference.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second,
                                          eig_cap=cap)[1]
        np.testing.assert_allclose(c_eig, r_eig, rtol=1e-8, atol=1e-13)
    _, low = compiled.wls_derivatives(x, ptr, idx, len(x), h, 6.0, cap, eig_cap=cap)
    np.testing.assert_array_equal(low, exact)


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_derivative_stencils_match_reference(dim):
    """Also where the moment matrix is singular or nearly so (those rows get no operators)."""
    h = 0.12 if dim == 2 else 0.3
    x = _with_degenerate_rows(_cloud(dim), h)
    ptr, idx = compiled.neighbours(x, len(x), h)
    quality = compiled.wls_quality(x, ptr, idx, len(x), h, 6.0)
    np.testing.assert_allclose(quality, reference.wls_quality(x, ptr, idx, len(x), h, 6.0),
                               rtol=1e-8, atol=1e-13)
    assert quality[-12:].max() < 1e-13 < quality[:-24].min()
    for all_second in (False, True):
        c_data, c_eig = compiled.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second)
        r_data, r_eig = reference.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second)
        np.testing.assert_array_equal(c_eig, quality)
        n_ops = (dim + 1, 5 if dim == 2 else 9)[all_second]
        assert len(c_data) == len(r_data) == n_ops
        assert c_data[0].shape == r_data[0].shape == (len(idx) + len(x),)
        np.testing.assert_allclose(c_eig, r_eig, rtol=1e-8, atol=1e-13)
        for c_op, r_op in zip(c_data, r_data):
            np.testing.assert_allclose(c_op, r_op, rtol=0, atol=1e-10 * np.abs(r_op).max())


def test_compiled_operator_pattern_matches_reference():
    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 500, 0.1)
    assert np.array_equal(compiled.operator_pattern(ptr, idx, 500),
                          reference.operator_pattern(ptr, idx, 500))


def test_compiled_row_of_matches_reference_with_empty_rows():
    ptr = np.array([0, 3, 3, 3, 7, 8, 8])  # rows 1, 2 and 5 empty
    rows = compiled.row_of(ptr, 6)
    assert rows.dtype == np.int32
    assert rows.tolist() == [0, 0, 0, 3, 3, 3, 3, 4]
    assert np.array_equal(rows, reference.row_of(ptr, 6))
    x = _cloud(2)
    ptr, _ = compiled.neighbours(x, 500, 0.1)
    assert np.array_equal(compiled.row_of(ptr, 500), reference.row_of(ptr, 500))
    with pytest.raises(ValueError):
        compiled.row_of(np.array([0, 3, 2]), 2)


def test_compiled_keep_entries_matches_reference():
    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 500, 0.1)
    keep = np.random.default_rng(3).random(len(idx)) < 0.7
    keep[ptr[4]:ptr[5]] = False  # a row left empty
    c_ptr, c_idx = compiled.keep_entries(ptr, idx, 500, keep)
    r_ptr, r_idx = reference.keep_entries(ptr, idx, 500, keep)
    assert np.array_equal(c_ptr, r_ptr) and np.array_equal(c_idx, r_idx)
    assert c_ptr[5] == c_ptr[4] and c_ptr[-1] == keep.sum() and c_idx.dtype == np.int32
    marked = np.random.default_rng(4).random(len(x)) < 0.6  # by the neighbour's own flag
    by_column = compiled.keep_entries(ptr, idx, 500, marked, by_column=True)
    for a, b in zip(by_column, compiled.keep_entries(ptr, idx, 500, marked[idx])):
        assert np.array_equal(a, b)
    for a, b in zip(by_column, reference.keep_entries(ptr, idx, 500, marked, by_column=True)):
        assert np.array_equal(a, b)


def test_compiled_count_marked_matches_reference():
    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 500, 0.1)
    marked = np.random.default_rng(3).random(len(x)) < 0.3
    count = compiled.count_marked(ptr, idx, 500, marked)
    assert count.dtype == np.int64 and 0 < count.sum() < len(idx)
    assert np.array_equal(count, reference.count_marked(ptr, idx, 500, marked))
    rows = np.repeat(np.arange(500), np.diff(ptr))
    assert np.array_equal(count, np.bincount(rows, weights=marked[idx], minlength=500))


def test_compiled_marked_range_matches_reference():
    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 500, 0.1)
    rng = np.random.default_rng(4)
    marked, values = rng.random(len(x)) < 0.3, rng.normal(size=len(x))
    lo, hi = compiled.marked_range(ptr, idx, 500, marked, values)
    ref_lo, ref_hi = reference.marked_range(ptr, idx, 500, marked, values)
    assert np.array_equal(lo, ref_lo) and np.array_equal(hi, ref_hi)
    for i in (0, 17, 499):  # the row itself and its marked neighbours
        among = np.append(values[idx[ptr[i]:ptr[i + 1]]][marked[idx[ptr[i]:ptr[i + 1]]]], values[i])
        assert lo[i] == among.min() and hi[i] == among.max()
    assert np.any(lo < values[:500]) and np.any(lo == values[:500])


def test_wide_indices_are_checked_before_the_32_bit_cast():
    # The kernels take 32-bit local indices: an int64 list with an index beyond the points (or
    # one that would wrap to a valid index in 32 bits) is refused, not cast.
    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 50, 0.1)
    assert idx.dtype == np.int32
    for bad in (len(x), 2 ** 32 + 3, -1):
        wide = idx[:ptr[50]].astype(np.int64)
        wide[0] = bad
        with pytest.raises(ValueError, match="out of range"):
            compiled.count_marked(ptr[:51], wide, 50, np.ones(len(x), bool))


def test_compiled_poisson_rows_match_reference():
    x = _cloud(2)
    h = 0.12
    ptr, idx = compiled.neighbours(x, len(x), h)
    kind = np.array([INTERIOR, NEUMANN, DIRICHLET, FIT], np.int8)[np.arange(len(x)) % 4]
    angle = np.arange(len(x)) * 0.7
    normal = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    c = compiled.wls_poisson(x, ptr, idx, len(x), h, 6.0, normal, kind)
    r = reference.wls_poisson(x, ptr, idx, len(x), h, 6.0, normal, kind)
    for got, want in zip(c, r):  # the plain fits (no constraint row) at the cloud's edge
        # have condition numbers near 1e6: Cholesky and eigen-decomposition differ by 1e-9
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * max(1.0, np.abs(want).max()))
    assert np.all(c[0][np.repeat(kind, np.diff(ptr)) == DIRICHLET] == 0)
    assert np.all(c[1][kind == FIT] == 0) and np.all(c[2][kind == FIT] == 0)


@pytest.mark.parametrize("dim", [2, 3])
def test_given_neighbour_weights_change_no_bit_of_the_stencils(dim):
    """The weights computed once (neighbour_weights, the twin's to round-off) give the WLS
    kernels exactly what they compute themselves; Neighbours keeps them per positions and hands
    them to its subsets."""
    from fpm_petsc.neighbours import find_neighbours

    h = 0.12 if dim == 2 else 0.3
    x = _with_degenerate_rows(_cloud(dim), h)
    nbrs = find_neighbours(x, len(x), h)
    ptr, idx, n = nbrs.ptr, nbrs.idx, len(x)
    w = compiled.neighbour_weights(x, ptr, idx, n, h, 6.0)
    np.testing.assert_allclose(w, reference.neighbour_weights(x, ptr, idx, n, h, 6.0),
                               rtol=1e-14, atol=0)
    assert w.min() > 0 and w.max() <= 1
    for plain, given in [(compiled.wls_derivatives(x, ptr, idx, n, h, 6.0, 1e-7),
                          compiled.wls_derivatives(x, ptr, idx, n, h, 6.0, 1e-7, weights=w)),
                         ((compiled.wls_quality(x, ptr, idx, n, h, 6.0),),
                          (compiled.wls_quality(x, ptr, idx, n, h, 6.0, weights=w),))]:
        assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(plain, given))
    kind = np.array([INTERIOR, NEUMANN, DIRICHLET, FIT], np.int8)[np.arange(n) % 4]
    normal = np.zeros((n, dim))
    normal[:, 0] = 1.0
    plain = compiled.wls_poisson(x, ptr, idx, n, h, 6.0, normal, kind)
    given = compiled.wls_poisson(x, ptr, idx, n, h, 6.0, normal, kind, weights=w)
    assert all(np.array_equal(a, b) for a, b in zip(plain, given))
    assert nbrs.weights(x, h, 6.0) is nbrs.weights(x, h, 6.0)  # computed once
    assert np.array_equal(nbrs.weights(x, h, 6.0), w)
    assert not np.array_equal(nbrs.weights(x, h, 3.0), w)  # another alpha, other weights
    keep = idx % 3 != 0
    sub = nbrs.subset(keep)
    assert np.array_equal(sub.weights(x, h, 6.0), w[keep])
    moved = x + 0.01 * h  # other positions: computed for them
    assert sub.weights(moved, h, 6.0) is not sub.weights(x, h, 6.0)
    with pytest.raises(ValueError, match="do not match"):
        compiled.wls_poisson(x, ptr, idx, n, h, 6.0, normal, kind, weights=w[:-1])


@pytest.mark.parametrize("wall_margin", [0.0, 0.02])
def test_compiled_free_surface_test_matches_reference(wall_margin):
    """A jittered lattice of fluid in the unit square over a floor of wall particles (normals
    down: the fluid is above), a hole in the middle: the same flags as the reference's angles,
    with surface particles at the top, the hole's rim and the open sides, none at the bottom."""
    rng = np.random.default_rng(3)
    grid = (np.stack(np.meshgrid(np.arange(40), np.arange(40)), -1).reshape(-1, 2) + 0.5) / 40
    fluid = grid + rng.uniform(-0.0025, 0.0025, grid.shape)  # spacing 0.025, jittered
    fluid = fluid[np.hypot(*(fluid - 0.5).T) > 0.15]
    floor = np.stack([np.linspace(-0.1, 1.1, 49), np.zeros(49)], axis=1)
    x = np.concatenate([fluid, floor])
    role = np.r_[np.ones(len(fluid), np.int8), np.full(len(floor), 2, np.int8)]
    normal = np.tile([0.0, -1.0], (len(x), 1))
    radius = 0.75 * 3 * 0.025
    rows = np.arange(len(fluid))
    ptr, idx = compiled.neighbours_of(x, x[rows], 2 * radius)
    got = compiled.free_surface(x, rows, ptr, idx, role, normal, radius, wall_margin)
    want = reference.free_surface(x, rows, ptr, idx, role, normal, radius, wall_margin)
    np.testing.assert_array_equal(got, want)
    flagged = fluid[got.astype(bool)]
    assert flagged[:, 1].max() > 0.95 and (np.hypot(*(flagged - 0.5).T) < 0.2).sum() > 5
    assert not ((fluid[:, 1] < 0.04) & (np.abs(fluid[:, 0] - 0.5) < 0.3) & got.astype(bool)).any()


def test_compiled_free_surface_test_matches_reference_on_a_random_cloud():
    """Uniform random points (gaps of every size, inside too): the compiled test's flags are the
    reference's, and so are surface.detect's, which tests the neighbours within the radius
    first and lists those within 2 radii only for the rows they leave open."""
    from fpm_petsc.surface import detect

    x = np.random.default_rng(5).random((700, 2))
    role = np.ones(len(x), np.int8)
    radius = 0.045
    rows = np.arange(0, len(x), 2)
    ptr, idx = compiled.neighbours_of(x, x[rows], 2 * radius)
    got = compiled.free_surface(x, rows, ptr, idx, role, np.zeros((len(x), 2)), radius)
    want = reference.free_surface(x, rows, ptr, idx, role, np.zeros((len(x), 2)), radius)
    np.testing.assert_array_equal(got, want)
    assert 0.1 < got.mean() < 0.9  # both outcomes, many of each
    split = detect(x, rows, np.ones(len(x), bool), np.zeros(len(x), bool), np.zeros((len(x), 2)),
                   radius)
    np.testing.assert_array_equal(split, want.astype(bool))


def _triangle_set(triangles):
    return {tuple(t) for t in np.sort(triangles, axis=1).tolist()}


@pytest.mark.parametrize("layout", ["random", "lattice"])
def test_compiled_delaunay_stars_match_reference_and_the_whole_triangulation(layout):
    """Uniform random points and a lattice moved by 1e-7 of its spacing (four cocircular
    points in every cell): the stars' triangles of circumradius at most r are those of Qhull's
    triangulation of every point, each once; the rows flagged as reaching beyond r hold every
    corner of its larger triangles and its hull; the NumPy twin (each row's own Qhull
    triangulation) agrees on rows with fewer neighbours than the cloud's 2 r too."""
    from scipy.spatial import Delaunay

    from fpm_petsc.view import circumcircles

    rng = np.random.default_rng(8)
    if layout == "random":
        x, spacing = rng.random((900, 2)), 1 / 30
    else:
        grid = np.stack(np.meshgrid(np.arange(36), np.arange(25)), axis=-1).reshape(-1, 2)
        x, spacing = (grid + 1e-7 * rng.random(grid.shape)) / 36, 1 / 36
    r = 1.5 * spacing
    ptr, idx = compiled.neighbours(x, len(x), 2 * r)
    reach, triangles = compiled.delaunay_stars(x, ptr, idx, len(x), len(x), r, r)
    mesh = Delaunay(x)
    every = np.sort(mesh.simplices, axis=1)
    circumradius = circumcircles(x[every])[1]
    assert _triangle_set(triangles) == _triangle_set(every[circumradius <= r])
    assert len(_triangle_set(triangles)) == len(triangles) > 1.5 * len(x)
    corners = np.unique(np.concatenate([every[circumradius > r].ravel(),
                                        mesh.convex_hull.ravel()]))
    assert reach[corners].all() and 0 < reach.sum() < 0.5 * len(x)
    n_rows, n_emit = 700, 400  # rows with short lists, rows that list nothing
    ptr, idx = compiled.neighbours(x, n_rows, 1.2 * r)
    got = compiled.delaunay_stars(x, ptr, idx, n_rows, n_emit, r, 0.8 * r)
    want = reference.delaunay_stars(x, ptr, idx, n_rows, n_emit, r, 0.8 * r)
    np.testing.assert_array_equal(got[0], want[0])
    assert _triangle_set(got[1]) == _triangle_set(want[1])
    assert len(got[1]) and np.min(got[1]) == 0 and np.all(np.min(got[1], axis=1) < n_emit)


def test_compiled_gauss_seidel_sweep_matches_reference():
    x = _cloud(2)
    h = 0.12
    ptr, idx = compiled.neighbours(x, 300, h)  # 300 rows, the other particles as ghosts
    coef = np.random.default_rng(3).normal(size=len(idx)) / 30
    rhs = np.linspace(-1.0, 1.0, 300)
    p = np.random.default_rng(4).normal(size=len(x))
    a, b = p.copy(), p.copy()
    changed_a = compiled.sor_sweep(ptr, idx, coef, rhs, 1.5, a)
    changed_b = reference.sor_sweep(ptr, idx, coef, rhs, 1.5, b)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-13)
    assert changed_a == pytest.approx(changed_b, rel=1e-12)
    assert np.array_equal(a[300:], p[300:])  # the ghosts are read, never written
    with pytest.raises(ValueError, match="column index"):
        compiled.sor_sweep(ptr, idx, coef, rhs, 1.5, a[:301])


def _polygon_segments(sides, radius=1.0):
    angle = 2 * np.pi * np.arange(sides + 1) / sides
    line = radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return line[:-1], line[1:]


@pytest.mark.parametrize("sides", [3, 40, 400])
def test_compiled_nearest_segment_matches_reference(sides):
    starts, ends = _polygon_segments(sides)
    starts = np.concatenate([starts, [[0.0, -2.0], [0.0, 0.0]]])  # a wall through the middle
    ends = np.concatenate([ends, [[0.0, 0.0], [0.0, -2.0]]])  # and the same one reversed
    rng = np.random.default_rng(sides)
    x = rng.uniform(-3.0, 3.0, size=(4000, 2))
    x[:50] = rng.uniform(-0.01, 0.01, size=(50, 2))  # near the reversed pair: the first counts
    c = compiled.nearest_segment(x, starts, ends)
    r = reference.nearest_segment(x, starts, ends)
    np.testing.assert_allclose(c[1], r[1], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(c[0], r[0], rtol=1e-12, atol=1e-13)
    # the same segment chosen everywhere (neighbouring sides' normals differ by > 1e-2)
    np.testing.assert_allclose(c[2], r[2], rtol=0, atol=1e-15)
    brute = np.min([reference.nearest_segment(x, [a], [b])[1] for a, b in zip(starts, ends)],
                   axis=0)
    np.testing.assert_allclose(c[1], brute, rtol=1e-13)


def test_nearest_segment_ties_and_no_segments():
    # The dam break's tank: points on the bisector of the corner at the origin are as far from
    # the side wall (segment 0) as from the floor (segment 1); the side wall counts.
    line = np.array([[0.0, 0.4], [0.0, 0.0], [0.6, 0.0], [0.6, 0.4]])
    x = np.array([[0.1, 0.1], [0.25, 0.25], [0.5, 0.1], [-0.1, -0.1], [0.3, 0.05]])
    for kernels in (compiled, reference):
        side, distance, normal = kernels.nearest_segment(x, line[:-1], line[1:])
        assert normal.tolist() == [[-1, 0], [-1, 0], [0, -1], [-1, 0], [0, -1]]
        np.testing.assert_allclose(distance, [0.1, 0.25, 0.1, np.sqrt(0.02), 0.05])
        np.testing.assert_allclose(side, [-0.1, -0.25, -0.1, 0.1, -0.05])
        side, distance, normal = kernels.nearest_segment(x, np.zeros((0, 2)), np.zeros((0, 2)))
        assert np.all(side == -np.inf) and np.all(distance == np.inf) and not normal.any()


def test_compiled_global_csr_matches_reference():
    import scipy.sparse as sp

    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 450, 0.12)  # 450 rows, 150 ghost columns
    coef = np.random.default_rng(8).normal(size=len(idx))
    local_to_global = np.concatenate([1000 + np.arange(450),
                                      np.random.default_rng(9).permutation(900)[:150]])
    c = compiled.global_csr(ptr, idx, coef, local_to_global, 1000)
    r = reference.global_csr(ptr, idx, coef, local_to_global, 1000)
    for got, want in zip(c, r):
        assert got.dtype == want.dtype and np.array_equal(got, want)
    matrix = sp.csr_matrix((c[2], c[1], c[0]), shape=(450, 2000)).toarray()
    coupling = sp.csr_matrix((coef, idx, ptr), shape=(450, 600)).toarray()
    expected = np.zeros((450, 2000))
    expected[:, local_to_global] -= coupling
    expected[np.arange(450), 1000 + np.arange(450)] += 1.0
    assert np.array_equal(matrix, expected)
    assert np.all(np.diff(c[0]) == np.diff(ptr) + 1)
    assert all(np.all(np.diff(c[1][c[0][i]:c[0][i + 1]]) > 0) for i in range(450))  # sorted


def test_global_csr_split_at_the_owned_columns_keeps_every_entry_in_order():
    """The rows split at the owned columns [1000, 1450): the diagonal part's columns local to
    1000, the rest global, each in increasing order; together the whole matrix."""
    import scipy.sparse as sp

    x = _cloud(2)
    ptr, idx = compiled.neighbours(x, 450, 0.12)
    coef = np.random.default_rng(8).normal(size=len(idx))
    ghosts = np.random.default_rng(9).permutation(2000)  # some among the owned: images
    local_to_global = np.concatenate([1000 + np.arange(450),
                                      ghosts[(ghosts < 1000) | (ghosts >= 1450)][:140],
                                      1000 + np.arange(10)])
    full = compiled.global_csr(ptr, idx, coef, local_to_global, 1000)
    split = compiled.global_csr(ptr, idx, coef, local_to_global, 1000, owned=(1000, 1450))
    for got, want in zip(split, reference.global_csr(ptr, idx, coef, local_to_global, 1000,
                                                     owned=(1000, 1450))):
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and np.array_equal(a, b)
    (dp, dc, dv), (op, oc, ov) = split
    assert dc.min() >= 0 and dc.max() < 450 and not np.any((oc >= 1000) & (oc < 1450))
    assert len(oc) > 0 and np.all(np.diff(dp) >= 1)  # every row keeps its diagonal
    whole = sp.csr_matrix((full[2], full[1], full[0]), shape=(450, 2000)).toarray()
    parts = np.zeros((450, 2000))
    parts[:, 1000:1450] = sp.csr_matrix((dv, dc, dp), shape=(450, 450)).toarray()
    parts += sp.csr_matrix((ov, oc, op), shape=(450, 2000)).toarray()
    assert np.array_equal(parts, whole)
    for p_, c_ in ((dp, dc), (op, oc)):
        assert all(np.all(np.diff(c_[p_[i]:p_[i + 1]]) > 0) for i in range(450))


def test_linear_fits_reproduce_linear_fields_and_refuse_degenerate_rows():
    """Batched linear fits: exact on a linear field where a row has a fit; a collinear
    neighbourhood and a single neighbour get none (coefficients 0), alone as in the batch."""
    rng = np.random.default_rng(4)
    good = rng.uniform(-0.7, 0.7, (12, 2))
    line = np.stack([np.linspace(-0.6, 0.6, 7), 0.5 * np.linspace(-0.6, 0.6, 7)], axis=1)
    single = np.array([[0.3, 0.1]])
    d = np.concatenate([good, line, single])
    owner = np.repeat([0, 1, 2], [12, 7, 1])
    f0, g = 2.0, np.array([0.5, -1.5])
    for constant in (True, False):
        coef, ok = linear_fits(d, owner, 3, 6.0, 1e-4, constant=constant)
        assert ok.tolist() == [True, False, False]
        assert not coef[owner > 0].any()
        values = d[:12] @ g + (f0 if constant else 0.0)
        fitted = coef[:12].T @ values
        np.testing.assert_allclose(fitted, np.r_[f0, g] if constant else g, atol=1e-12)
        alone, alone_ok = linear_fits(good, np.zeros(12, np.int64), 1, 6.0, 1e-4, constant)
        np.testing.assert_allclose(alone, coef[:12], rtol=1e-12)  # rows do not mix
        assert alone_ok.tolist() == [True]
        assert not linear_fits(line, np.zeros(7, np.int64), 1, 6.0, 1e-4, constant)[1][0]
