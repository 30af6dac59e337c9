"""The coupled WLS pressure equations of all owned particles, (I - C) p = d."""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..kernels import get as kernels
from ..parallel import Halo, global_count, global_sum


@dataclass
class PoissonSystem:
    """(I - C) p = d: C couples owned rows to local (owned + ghost) columns; d the right side.

    Built from the WLS Poisson rows (section 4.1 of the paper): row i says that p_i equals the
    value of the WLS fit through its neighbours' pressures and the constraint rows.

    `floating` (a mask of owned rows, or None) marks a system with no Dirichlet row among its
    coupled rows (a periodic box without free surface, walls all round): the constant on those
    rows is in the null space of I - C (every fit reproduces constants, sum_j C_ij = 1), and
    the equations are solvable only up to the part of d along the left null vector. Such a
    system is pinned (docs/method.md, "Pressure in a box without Dirichlet rows"): both solvers
    solve P (I - C) p = P d with P r = r - mean(r) on the floating rows, i.e.
    (I - C) p = d - c 1 for the one constant c that makes it solvable, and return the p of mean
    zero over those rows.
    """

    coupling: sp.csr_matrix
    rhs: np.ndarray
    halo: Halo
    floating: np.ndarray = None

    def __post_init__(self):
        """The number of floating rows over all ranks (collective, for a pinned system)."""
        self.n_floating = 0 if self.floating is None else \
            global_count(self.halo.comm, self.floating)

    @property
    def n_owned(self):
        return self.coupling.shape[0]

    @property
    def pinned(self):
        return self.floating is not None

    def apply(self, p_owned):
        """(I - C) p for the owned pressures p (collective: refreshes the ghosts)."""
        return p_owned - self.coupling @ self.halo.extend(p_owned)

    def floating_mean(self, values):
        """The mean of `values` over the floating rows of all ranks (collective)."""
        return global_sum(self.halo.comm, values[self.floating].sum()) / max(self.n_floating, 1)

    def project(self, r):
        """P r: r less its mean over the floating rows, on those rows; r itself when the system
        is not pinned (collective where it is)."""
        if not self.pinned:
            return r
        r = np.array(r, dtype=np.float64)
        r[self.floating] -= self.floating_mean(r)
        return r

    def rhs_norm(self):
        """||P d||_2 over all ranks (1 where it is 0, so that residuals stay absolute)."""
        d = self.project(self.rhs)
        norm = float(np.sqrt(global_sum(self.halo.comm, d @ d)))
        return norm if norm > 0 else 1.0

    def relative_residual(self, p_owned):
        """||P (d - (I - C) p)||_2 / ||P d||_2, the true relative residual (collective)."""
        r = self.project(self.rhs - self.apply(p_owned))
        return float(np.sqrt(global_sum(self.halo.comm, r @ r))) / self.rhs_norm()

    def global_csr(self, backend="compiled"):
        """(indptr, global column indices, values) of I - C for this rank's rows, each row's
        columns in increasing order, int32 indices: the rows of the distributed PETSc matrix.
        On several ranks split at this rank's own columns, ((indptr, columns local to the
        rank's first, values), (indptr, global columns, values)), the form PETSc takes without
        a copy."""
        c = self.coupling
        owned = None if self.halo.comm.size == 1 else (self.halo.offset,
                                                       self.halo.offset + self.n_owned)
        return kernels(backend).global_csr(c.indptr, c.indices, c.data,
                                           self.halo.local_to_global(), self.halo.offset,
                                           owned=owned)


@dataclass(frozen=True)
class SolveInfo:
    """How a pressure solve went: iterations, the true relative residual reached, and why it
    stopped. `change` is the paper's stopping measure sum |p^{j+1} - p^j| / sum |p^{j+1}| of
    the last sweep (local iteration only)."""

    solver: str
    iterations: int
    residual: float
    converged: bool
    reason: str
    change: float = float("nan")
