"""The coupled WLS pressure equations of all owned particles, (I - C) p = d."""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..kernels import get as kernels
from ..parallel import Halo, global_sum


@dataclass
class PoissonSystem:
    """(I - C) p = d: C couples owned rows to local (owned + ghost) columns; d the right side.

    Built from the WLS Poisson rows (section 4.1 of the paper): row i says that p_i equals the
    value of the WLS fit through its neighbours' pressures and the constraint rows.
    """

    coupling: sp.csr_matrix
    rhs: np.ndarray
    halo: Halo

    @property
    def n_owned(self):
        return self.coupling.shape[0]

    def apply(self, p_owned):
        """(I - C) p for the owned pressures p (collective: refreshes the ghosts)."""
        return p_owned - self.coupling @ self.halo.extend(p_owned)

    def rhs_norm(self):
        """||d||_2 over all ranks (1 where d = 0, so that residuals stay absolute)."""
        norm = float(np.sqrt(global_sum(self.halo.comm, self.rhs @ self.rhs)))
        return norm if norm > 0 else 1.0

    def relative_residual(self, p_owned):
        """||d - (I - C) p||_2 / ||d||_2, the true relative residual (collective)."""
        r = self.rhs - self.apply(p_owned)
        return float(np.sqrt(global_sum(self.halo.comm, r @ r))) / self.rhs_norm()

    def global_csr(self, backend="compiled"):
        """(indptr, global column indices, values) of I - C for this rank's rows, each row's
        diagonal last, int32 indices: the rows of the distributed PETSc matrix."""
        c = self.coupling
        local_to_global = np.concatenate(
            [self.halo.offset + np.arange(self.n_owned, dtype=np.int64), self.halo.ghost_global])
        return kernels(backend).global_csr(c.indptr, c.indices, c.data, local_to_global,
                                           self.halo.offset)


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
