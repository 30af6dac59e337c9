"""Weighted-least-squares (WLS) stencils on particles (Tiwari & Kuhnert, sections 3-4).

At particle x with neighbours x_j, the second-order Taylor polynomial is fitted to f_j - f(x)
with the Gaussian weights w_j = exp(-alpha |x_j - x|^2 / h^2), offsets scaled by h. The fit is
linear in the data, so every operator is a sparse matrix (rows: owned particles, columns:
owned + ghost particles), built once per step and applied to any field.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .kernels import get as kernels

DEFAULT_ALPHA = 6.0
# Smallest eigenvalue of the normalised moment matrix sum_j w_j m_j m_j^T / sum_j w_j below
# which a neighbourhood is degenerate (collinear or too few neighbours). Jittered lattices with
# h = 2.5-3.5 spacings give 3e-4 to 5e-3; exactly collinear neighbours give 0 (round-off).
DEFAULT_EIG_FLOOR = 1e-7

# Positions of the derivatives among the fitted unknowns.
_FIRST = {2: (0, 1), 3: (0, 1, 2)}
_SECOND = {2: {"xx": 2, "xy": 3, "yy": 4},
           3: {"xx": 3, "xy": 4, "xz": 5, "yy": 6, "yz": 7, "zz": 8}}
_PURE = {2: ("xx", "yy"), 3: ("xx", "yy", "zz")}


class DegenerateStencilError(ValueError):
    """Neighbourhoods too small or too flat for a second-order WLS stencil."""

    def __init__(self, reasons):
        self.reasons = reasons  # list of (permanent id, position, n_neighbours, min_eig, why)
        first = reasons[0]
        more = f" (and {len(reasons) - 1} more)" if len(reasons) > 1 else ""
        super().__init__(f"particle {first[0]} at {tuple(np.round(first[1], 12))}: {first[4]}"
                         + more)


@dataclass
class DerivativeStencils:
    """Sparse WLS derivative operators D (n_owned x n_local): (D f)_i = sum_j c_ij (f_j - f_i).

    gradient[a] is d/dx_a, second[name] the second derivatives ("xx", "xy", ...), laplacian
    their trace; min_eig the quality of each neighbourhood.
    """

    gradient: list
    second: dict
    laplacian: sp.csr_matrix
    min_eig: np.ndarray

    def grad(self, f_local):
        """(n_owned, dim) gradient of the local field f."""
        return np.stack([g @ f_local for g in self.gradient], axis=1)

    def div(self, v_local):
        """Divergence of the local vector field v (n_local, dim)."""
        return sum(g @ v_local[:, a] for a, g in enumerate(self.gradient))

    def lap(self, f_local):
        """Laplacian of the local field f (any trailing shape)."""
        return self.laplacian @ f_local


def derivative_stencils(x_local, neighbours, h, alpha=DEFAULT_ALPHA, ids=None,
                        eig_floor=DEFAULT_EIG_FLOOR, backend="compiled"):
    """The WLS derivative operators of the owned particles (local; eq. 11 of the paper).

    Raises DegenerateStencilError naming the particles whose neighbourhood is too small
    (fewer neighbours than unknowns) or degenerate (e.g. collinear neighbours)."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    dim = x_local.shape[1]
    n = neighbours.n_rows
    coef, min_eig = kernels(backend).wls_derivatives(
        x_local, neighbours.ptr, neighbours.idx, n, float(h), float(alpha), float(eig_floor))
    _check_neighbourhoods(x_local, neighbours, min_eig, eig_floor, ids, dim)
    pattern = _Pattern(neighbours, len(x_local))
    gradient = [pattern.matrix(coef[:, k] / h) for k in _FIRST[dim]]
    second = {name: pattern.matrix(coef[:, k] / h ** 2) for name, k in _SECOND[dim].items()}
    lap = pattern.matrix(sum(coef[:, _SECOND[dim][name]] for name in _PURE[dim]) / h ** 2)
    return DerivativeStencils(gradient=gradient, second=second, laplacian=lap, min_eig=min_eig)


def _check_neighbourhoods(x, neighbours, min_eig, eig_floor, ids, dim):
    needed = 5 if dim == 2 else 9
    counts = neighbours.counts()
    bad = np.flatnonzero(min_eig <= eig_floor)
    if not len(bad):
        return
    ids = np.arange(neighbours.n_rows) if ids is None else np.asarray(ids)
    reasons = []
    for i in bad:
        if counts[i] < needed:
            why = (f"{counts[i]} neighbours within h = {neighbours.radius:g}; a second-order "
                   f"WLS stencil in {dim}D needs at least {needed}")
        else:
            why = (f"its {counts[i]} neighbours within h = {neighbours.radius:g} are degenerate "
                   f"(collinear or nearly so: smallest moment eigenvalue {min_eig[i]:.2e} "
                   f"<= {eig_floor:.1e})")
        reasons.append((int(ids[i]), x[i], int(counts[i]), float(min_eig[i]), why))
    raise DegenerateStencilError(reasons)


class _Pattern:
    """The CSR pattern shared by all operators: each row's neighbours, then its diagonal."""

    def __init__(self, neighbours, n_local):
        n = neighbours.n_rows
        rows = neighbours.rows()
        self.shape = (n, n_local)
        self.rows = rows
        self.entry = np.arange(len(neighbours.idx)) + rows  # position of each neighbour entry
        self.diag = neighbours.ptr[1:] + np.arange(n)  # position of each row's diagonal
        self.indices = np.empty(len(neighbours.idx) + n, dtype=np.int64)
        self.indices[self.entry] = neighbours.idx
        self.indices[self.diag] = np.arange(n)
        self.indptr = neighbours.ptr + np.arange(n + 1)

    def matrix(self, c):
        """The operator f -> sum_j c_ij (f_j - f_i) for the entry coefficients c."""
        data = np.empty(len(self.indices))
        data[self.entry] = c
        data[self.diag] = -np.bincount(self.rows, weights=c, minlength=self.shape[0])
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)


# Kinds of Poisson rows.
INTERIOR, NEUMANN, DIRICHLET = 0, 1, 2


@dataclass
class PoissonRows:
    """The WLS Poisson rows (section 4.1): the fitted centre value of each owned particle,
    p_i = sum_j C_ij p_j + c_lap_i h^2 f_i + c_neu_i h g_i,
    for Lap p = f with n . grad p = g on NEUMANN rows; DIRICHLET rows have C_i = 0."""

    coupling: sp.csr_matrix
    c_lap: np.ndarray
    c_neu: np.ndarray
    row_kind: np.ndarray
    h: float

    def rhs(self, f, g, dirichlet):
        """d of (I - C) p = d for the source f, the Neumann data g and the Dirichlet values."""
        d = self.c_lap * self.h ** 2 * f + self.c_neu * self.h * g
        return np.where(self.row_kind == DIRICHLET, dirichlet, d)


def poisson_rows(x_local, neighbours, h, row_kind, normal, alpha=DEFAULT_ALPHA,
                 backend="compiled"):
    """The WLS Poisson rows of the owned particles (local). row_kind: INTERIOR, NEUMANN or
    DIRICHLET per owned particle; normal: (n_owned, dim) outward unit normals (NEUMANN rows)."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    n = neighbours.n_rows
    row_kind = np.asarray(row_kind, dtype=np.int8)
    coef, c_lap, c_neu = kernels(backend).wls_poisson(
        x_local, neighbours.ptr, neighbours.idx, n, float(h), float(alpha), normal, row_kind)
    coupling = sp.csr_matrix((coef, neighbours.idx, neighbours.ptr), shape=(n, len(x_local)))
    return PoissonRows(coupling=coupling, c_lap=c_lap, c_neu=c_neu, row_kind=row_kind, h=float(h))
