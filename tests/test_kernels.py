"""The compiled kernels agree with their NumPy reference implementations."""
import numpy as np
import pytest

from fpm_petsc.kernels import compiled, reference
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


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_derivative_stencils_match_reference(dim):
    x = _cloud(dim)
    h = 0.12 if dim == 2 else 0.3
    ptr, idx = compiled.neighbours(x, len(x), h)
    for all_second in (False, True):
        c_data, c_eig = compiled.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second)
        r_data, r_eig = reference.wls_derivatives(x, ptr, idx, len(x), h, 6.0, 1e-7, all_second)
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
