"""Weighted-least-squares (WLS) stencils on particles (Tiwari & Kuhnert, sections 3-4).

At particle x with neighbours x_j, the second-order Taylor polynomial is fitted to f_j - f(x)
with the Gaussian weights w_j = exp(-alpha |x_j - x|^2 / h^2) (0 beyond h), offsets scaled by h.
The weight jumps by exp(-alpha) at r = h: lattice scenes take h a little off a multiple of the
spacing, or pairs at exactly h make a run depend on round-off. The fit is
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

# The second derivatives in the order of the fitted unknowns, and the pure ones.
_SECOND = {2: ("xx", "xy", "yy"), 3: ("xx", "xy", "xz", "yy", "yz", "zz")}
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

    gradient[a] is d/dx_a and laplacian the Laplacian; with all_second, second[name] holds each
    second derivative ("xx", "xy", "yy", ...) instead. min_eig is each neighbourhood's quality.
    """

    gradient: list
    laplacian: sp.csr_matrix
    second: dict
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

    def laplacian_diagonal(self):
        """L_ii of each owned row: in the kernels' layout each row's last entry (scipy's
        diagonal() searches every row: 10 -> 1 ms at 1e5 particles); a sum of the second
        derivatives (all_second) is scipy's canonical CSR."""
        if self.second:
            return self.laplacian.diagonal()
        return self.laplacian.data[self.laplacian.indptr[1:] - 1]

    def release_laplacian(self):
        """Let the Laplacian's coefficients go (8 bytes an entry; the layout is the gradient's)
        once the step's viscous terms have taken it: the pressure stage, where a step's memory
        peaks, and everything after it need only the gradient."""
        self.laplacian = None


def derivative_stencils(x_local, neighbours, h, alpha=DEFAULT_ALPHA, ids=None,
                        eig_floor=DEFAULT_EIG_FLOOR, all_second=False, checked=None,
                        eig_cap=np.inf, backend="compiled"):
    """The WLS derivative operators of the owned particles (local; eq. 11 of the paper), with
    min_eig capped at `eig_cap` (min(smallest eigenvalue, eig_cap): a row known to be above it
    needs no eigenvalue, a Cholesky factorisation of A - eig_cap I instead; the derivative
    rows 0.94-0.96 -> 0.60 us at 26 neighbours, scripts/bench_kernels.py).

    Raises DegenerateStencilError naming the particles (among the `checked` rows, a mask; all
    by default) whose neighbourhood is too small (fewer neighbours than unknowns) or degenerate
    (e.g. collinear neighbours)."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    dim = x_local.shape[1]
    weights = neighbours.weights(x_local, h, alpha, backend)
    data, min_eig = kernels(backend).wls_derivatives(
        x_local, neighbours.ptr, neighbours.idx, neighbours.n_rows, float(h), float(alpha),
        float(eig_floor), bool(all_second), weights=weights, eig_cap=float(eig_cap))
    _check_neighbourhoods(x_local, neighbours, min_eig, eig_floor, ids, dim, checked)
    n = neighbours.n_rows
    if len(x_local) >= 2 ** 31 - 1:
        raise ValueError("more than 2^31 local particles on one rank")
    indices = kernels(backend).operator_pattern(neighbours.ptr, neighbours.idx, n)
    indptr = (neighbours.ptr + np.arange(n + 1)).astype(np.int32)
    shape = (n, len(x_local))
    ops = [sp.csr_matrix((row, indices, indptr), shape=shape) for row in data]
    if all_second:
        second = dict(zip(_SECOND[dim], ops[dim:]))
        laplacian = sum(second[name] for name in _PURE[dim])
    else:
        second, laplacian = {}, ops[dim]
    return DerivativeStencils(gradient=ops[:dim], laplacian=laplacian, second=second,
                              min_eig=min_eig)


def stencil_quality(x_local, neighbours, h, alpha=DEFAULT_ALPHA, eig_cap=np.inf,
                    backend="compiled"):
    """Each owned row's min_eig of derivative_stencils (the smallest eigenvalue of its
    normalised moment matrix, sum_j w_j m_j m_j^T / sum_j w_j, capped at eig_cap), without the
    operators."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    return kernels(backend).wls_quality(x_local, neighbours.ptr, neighbours.idx,
                                        neighbours.n_rows, float(h), float(alpha),
                                        weights=neighbours.weights(x_local, h, alpha, backend),
                                        eig_cap=float(eig_cap))


def _check_neighbourhoods(x, neighbours, min_eig, eig_floor, ids, dim, checked):
    needed = 5 if dim == 2 else 9
    counts = neighbours.counts()
    bad = min_eig <= eig_floor
    bad = np.flatnonzero(bad if checked is None else bad & checked)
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


# Kinds of Poisson rows; FIT rows have no constraint row (the plain fit, for fit_values).
INTERIOR, NEUMANN, DIRICHLET, FIT = 0, 1, 2, 3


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
    # sum_j |C_ij| of each row as fitted: 1 where p_i is a weighted mean of its neighbours'
    # values (all C_ij >= 0, as the bulk's rows are to within a few percent), more where the fit
    # extrapolates with coefficients of both signs
    coupling_sum: np.ndarray

    def rhs(self, f, g, dirichlet):
        """d of (I - C) p = d for the source f, the Neumann data g and the Dirichlet values."""
        d = self.c_lap * self.h ** 2 * f + self.c_neu * self.h * g
        return np.where(self.row_kind == DIRICHLET, dirichlet, d)


def poisson_rows(x_local, neighbours, h, row_kind, normal, alpha=DEFAULT_ALPHA, weights=None,
                 backend="compiled"):
    """The WLS Poisson rows of the owned particles (local). row_kind: INTERIOR, NEUMANN or
    DIRICHLET per owned particle; normal: (n_owned, dim) outward unit normals (NEUMANN rows);
    weights: each entry's (the lists' own by default). The coupling's CSR is the neighbour
    lists' own (idx and ptr, not copied): SciPy's operations that first put a matrix in
    canonical form (abs, sum, eliminate_zeros, sort_indices) sort them in place, and a throwaway
    wrapper that took abs() of it changed a run's trajectory (docs/design-notes.md, "Pressure
    rows that extrapolate"); the row sums come from the kernel."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    n = neighbours.n_rows
    row_kind = np.asarray(row_kind, dtype=np.int8)
    if weights is None:
        weights = neighbours.weights(x_local, h, alpha, backend)
    coef, c_lap, c_neu, c_abs = kernels(backend).wls_poisson(
        x_local, neighbours.ptr, neighbours.idx, n, float(h), float(alpha), normal, row_kind,
        weights=weights)
    coupling = sp.csr_matrix((coef, neighbours.idx, neighbours.ptr), shape=(n, len(x_local)))
    return PoissonRows(coupling=coupling, c_lap=c_lap, c_neu=c_neu, row_kind=row_kind, h=float(h),
                       coupling_sum=c_abs)


def fit_values(x_local, neighbours, h, alpha=DEFAULT_ALPHA, rows=None, among=None,
               backend="compiled"):
    """The operator R (n_owned x n_local) of the centre value of the weighted second-order fit
    through the neighbours alone, f_i ~ (R f)_i = sum_j r_ij f_j (f_i itself left out; exact
    for quadratic fields where the neighbourhood is not degenerate), on the owned rows of the
    mask `rows` (all by default; zero rows elsewhere), through the neighbours marked in the
    local mask `among` only (all by default): the others weigh 0, which gives every
    coefficient to the bit as lists without them would (their coefficients are zeros), without
    a copy of the lists."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    n = neighbours.n_rows
    kind = np.full(n, FIT, dtype=np.int8)
    if rows is not None:
        kind[~rows] = DIRICHLET  # skipped by the kernel: no coefficients
    weights = neighbours.weights(x_local, h, alpha, backend)
    if among is not None:
        weights = np.where(among[neighbours.idx], weights, 0.0)
    fit = poisson_rows(x_local, neighbours, h, kind, np.zeros((n, x_local.shape[1])),
                       alpha=alpha, weights=weights, backend=backend)
    return fit.coupling
