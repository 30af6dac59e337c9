"""The WLS weight and Taylor monomials (as in fpm_kernels.c), shared by the kernels' NumPy twins
and the fits done in Python (surface rows of the viscous term, curvature, fallback stencils,
new particles' values)."""
import numpy as np


def weight(r2, alpha):
    """The WLS weight of scaled squared distances r2 = |x_j - x_i|^2 / h^2: the Gaussian
    exp(-alpha r2), 0 beyond h."""
    return np.where(r2 <= 1.0, np.exp(-alpha * r2), 0.0)


def monomials(d):
    """Taylor monomials of the scaled offsets d (k, dim): 2D dx, dy, dx^2/2, dx dy, dy^2/2."""
    if d.shape[1] == 2:
        dx, dy = d[:, 0], d[:, 1]
        return np.stack([dx, dy, dx * dx / 2, dx * dy, dy * dy / 2], axis=1)
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([dx, dy, dz, dx * dx / 2, dx * dy, dx * dz, dy * dy / 2, dy * dz,
                     dz * dz / 2], axis=1)


def linear_fit(d, alpha, floor, constant=True):
    """The weighted linear least-squares fit f(d) = f0 + g . d to values at the scaled offsets d
    (k, dim) (g per unit scaled offset), weights w = weight(|d|^2), as the operator L (rows
    [f0, g] with `constant`, [g] for a fit to differences f_j - f_0 without it): the fit is
    L @ values. None where the normal matrix sum_j w_j m_j m_j^T / sum_j w_j (m_j = [1, d_j] or
    d_j) has its smallest eigenvalue at or below `floor` (too few or collinear neighbours)."""
    w = weight((d * d).sum(axis=1), alpha)
    m = np.column_stack([np.ones(len(d)), d]) if constant else d
    total = w.sum()
    if len(d) < m.shape[1] or total <= 0:
        return None
    a = (m * w[:, None]).T @ m / total
    if np.linalg.eigvalsh(a)[0] <= floor:
        return None
    return np.linalg.solve(a, (m * w[:, None]).T) / total
