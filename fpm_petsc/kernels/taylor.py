"""The WLS weight and Taylor monomials (as in fpm_kernels.c), shared by the kernels' NumPy twins
and the fits done in Python (surface rows of the viscous term, curvature, fallback stencils)."""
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
