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


def linear_fits(d, owner, n_rows, alpha, floor, constant=True):
    """The weighted linear least-squares fits of n_rows rows at once: d (entries, dim) the scaled
    offsets of the rows' neighbours, owner (entries,) the row of each. Row r fits
    f(d) = f0 + g . d with weights w = weight(|d|^2); its operator L_r (rows [f0, g] with
    `constant`, [g] for a fit to differences f_j - f_0 without it) maps the row's values to the
    fit. Returns (coef, ok): coef (entries, terms) the columns of the rows' operators (entry e's
    column of L_owner[e]), ok (n_rows,) where a row has a fit, i.e. enough neighbours and its
    normal matrix sum_j w_j m_j m_j^T / sum_j w_j (m_j = [1, d_j] or d_j) a smallest eigenvalue
    above `floor`; coef is 0 on the other rows."""
    w = weight((d * d).sum(axis=1), alpha)
    m = np.column_stack([np.ones(len(d)), d]) if constant else d
    terms = m.shape[1]
    total = np.bincount(owner, weights=w, minlength=n_rows).astype(np.float64)
    outer = (w[:, None, None] * m[:, :, None] * m[:, None, :]).reshape(len(d), terms * terms)
    a = np.stack([np.bincount(owner, weights=outer[:, c], minlength=n_rows)
                  for c in range(terms * terms)], axis=1).reshape(n_rows, terms, terms)
    a = a.astype(np.float64)  # bincount of no entries counts in integers
    ok = (np.bincount(owner, minlength=n_rows) >= terms) & (total > 0)
    a[ok] /= total[ok, None, None]
    a[~ok] = np.eye(terms)
    ok &= np.linalg.eigvalsh(a)[:, 0] > floor
    a[~ok] = np.eye(terms)
    scale = np.where(ok, 1.0 / np.where(ok, total, 1.0), 0.0)
    coef = np.einsum("eij,ej->ei", np.linalg.inv(a)[owner], m) * (w * scale[owner])[:, None]
    return coef, ok


def value_weights(d, owner, n_rows, alpha, floor):
    """Per entry, the weight of its value in its row's value at the row's point: the f0 column
    of the row's linear fit (linear_fits) where it has one, else the weighted mean's
    w_j / sum_j w_j (too few or collinear neighbours): the value is sum_j c_j f_j."""
    coef, ok = linear_fits(d, owner, n_rows, alpha, floor)
    w = weight((d * d).sum(axis=1), alpha)
    mean = w / np.maximum(np.bincount(owner, weights=w, minlength=n_rows), 1e-300)[owner]
    return np.where(ok[owner], coef[:, 0], mean)
