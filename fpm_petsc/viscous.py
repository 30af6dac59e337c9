"""The viscous term nu Lap v: the WLS Laplacian in the bulk and, on free-surface particles, the
paper's joint fit of u and v with the zero-tangential-stress row (Tiwari & Kuhnert section 4.2).

On the free surface the one-sided WLS Laplacian is anti-diffusive (DESIGN.md section 7: it broke
the square drop); fitting u and v together with t . (grad v + grad v^T) . n = 0 appended keeps
every step's matrix free of growing modes and leaves rigid rotation stress-free.
"""
import numpy as np
import scipy.sparse as sp

from .kernels.reference import monomials, weight

# Positions of the second derivatives xx, yy among the 5 monomial unknowns (2D).
_PURE = (2, 4)


def surface_laplacians(x_local, neighbours, rows, normals, h, alpha):
    """(L_uu, L_uv, L_vu, L_vv): sparse (n_owned x n_local) operators giving, on the listed
    surface rows, Lap u = L_uu u + L_uv v and Lap v = L_vu u + L_vv v from the joint fit (each
    applied to a local field, as sum_j c_ij (f_j - f_i)); zero on all other rows."""
    n, n_local = neighbours.n_rows, len(x_local)
    entries = {key: ([], [], []) for key in ("uu", "uv", "vu", "vv")}
    for i, normal in zip(rows, normals):
        j = neighbours.idx[neighbours.ptr[i]:neighbours.ptr[i + 1]]
        if len(j) < 5:
            continue
        d = (x_local[j] - x_local[i]) / h
        w = weight((d * d).sum(axis=1), alpha)
        m = monomials(d)
        moments = (m * w[:, None]).T @ m
        tangent = np.array([-normal[1], normal[0]])
        stress = np.zeros(10)  # h t . (grad v + grad v^T) . n in the scaled unknowns
        stress[0] = 2 * tangent[0] * normal[0]
        stress[1] = stress[5] = tangent[0] * normal[1] + tangent[1] * normal[0]
        stress[6] = 2 * tangent[1] * normal[1]
        a = np.zeros((10, 10))
        a[:5, :5] = a[5:, 5:] = moments
        a += np.outer(stress, stress)
        inverse = np.linalg.pinv(a, rcond=1e-13)
        for component, offset in (("u", 0), ("v", 5)):
            row = inverse[[offset + _PURE[0], offset + _PURE[1]]].sum(axis=0) / h ** 2
            for source, block in (("u", slice(0, 5)), ("v", slice(5, 10))):
                c = w * (m @ row[block])
                cols, rows_, vals = entries[component + source]
                cols.append(np.append(j, i))
                rows_.append(np.full(len(j) + 1, i))
                vals.append(np.append(c, -c.sum()))
    out = []
    for key in ("uu", "uv", "vu", "vv"):
        cols, rows_, vals = entries[key]
        if cols:
            out.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows_),
                                                             np.concatenate(cols))),
                                     shape=(n, n_local)))
        else:
            out.append(sp.csr_matrix((n, n_local)))
    return tuple(out)


def viscous_laplacian(laplacian, x_local, neighbours, surface_rows, normals, h, alpha, v_local):
    """Lap v (n_owned, 2): the plain WLS Laplacian off the surface, the joint fit on it."""
    lap = laplacian @ v_local
    if len(surface_rows) == 0:
        return lap
    uu, uv, vu, vv = surface_laplacians(x_local, neighbours, surface_rows, normals, h, alpha)
    lap[surface_rows, 0] = (uu @ v_local[:, 0] + uv @ v_local[:, 1])[surface_rows]
    lap[surface_rows, 1] = (vu @ v_local[:, 0] + vv @ v_local[:, 1])[surface_rows]
    return lap
