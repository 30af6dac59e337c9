"""The global pressure solve: I - C as a distributed PETSc matrix, solved with KSP.

GMRES with BoomerAMG (HMIS coarsening, ext+i interpolation, P_max 4, strong threshold 0.5: all
converged on this nonsymmetric matrix while planning) and right preconditioning, so that the
tolerance bounds the true residual: ||d - (I - C) p||_2 <= rtol ||d||_2. Any KSP or PC can be
chosen through the options database under the prefix `fpm_pressure_`
(e.g. -fpm_pressure_ksp_type bcgs); the command line wins over the scene, the scene over these
defaults.
"""
import numpy as np
from petsc4py import PETSc

from ..parallel import global_any
from .system import SolveInfo

PREFIX = "fpm_pressure_"
DEFAULT_OPTIONS = {
    "ksp_type": "gmres",
    "ksp_pc_side": "right",
    "pc_type": "hypre",
    "pc_hypre_type": "boomeramg",
    "pc_hypre_boomeramg_coarsen_type": "HMIS",
    "pc_hypre_boomeramg_interp_type": "ext+i",
    "pc_hypre_boomeramg_P_max": "4",
    "pc_hypre_boomeramg_strong_threshold": "0.5",
}


def set_default_options(options, prefix=PREFIX):
    """Put options (name -> value, without prefix) into the PETSc options database where the
    name is not set yet (local)."""
    db = PETSc.Options()
    for name, value in options.items():
        key = prefix + name
        if not db.hasName(key):
            db.setValue(key, str(value).lower() if isinstance(value, bool) else str(value))


class KrylovSolver:
    """A PETSc KSP on the assembled pressure matrix, warm-started from a given pressure."""

    name = "krylov"

    def __init__(self, comm, rtol=1e-8, max_iterations=10000, options=None, prefix=PREFIX):
        set_default_options(options or {}, prefix)
        set_default_options(DEFAULT_OPTIONS, prefix)
        self.comm = comm
        self.rtol = float(rtol)
        self.ksp = PETSc.KSP().create(comm=comm)
        self.ksp.setOptionsPrefix(prefix)
        self.ksp.setTolerances(rtol=self.rtol, atol=0.0, max_it=int(max_iterations))
        self.ksp.setInitialGuessNonzero(True)
        self.ksp.setFromOptions()
        self._matrix = None
        self._prepared_for = None

    def prepare(self, system):
        """Assemble I - C as a distributed matrix and hand it to the KSP (collective)."""
        indptr, cols, vals = system.global_csr()
        n, n_global = system.n_owned, system.halo.n_global
        if self._matrix is not None:
            moved = self._matrix.getSizes() != ((n, n_global), (n, n_global))
            if global_any(self.comm, moved):
                self.ksp.reset()  # particles migrated: a KSP keeps its first layout otherwise
            self._matrix.destroy()
        self._matrix = PETSc.Mat().createAIJ(
            size=((n, n_global), (n, n_global)),
            csr=(indptr.astype(PETSc.IntType), cols.astype(PETSc.IntType), vals),
            comm=self.comm)
        self._matrix.assemble()
        self.ksp.setOperators(self._matrix)
        self._prepared_for = system

    def solve(self, system, p0):
        """(p, SolveInfo) for (I - C) p = d from the initial pressure p0 (collective)."""
        if self._prepared_for is not system:
            self.prepare(system)
        b = self._matrix.createVecLeft()
        x = self._matrix.createVecRight()
        b.setArray(system.rhs)
        x.setArray(np.asarray(p0, dtype=np.float64))
        self.ksp.solve(b, x)
        p = x.getArray().copy()
        reason = self.ksp.getConvergedReason()
        for vec in (b, x):
            vec.destroy()
        return p, SolveInfo(solver=self.name, iterations=int(self.ksp.getIterationNumber()),
                            residual=system.relative_residual(p), converged=reason > 0,
                            reason=_reason_name(reason))

    def destroy(self):
        """Free the KSP and the last matrix (collective)."""
        if self._matrix is not None:
            self._matrix.destroy()
        self.ksp.destroy()


def _reason_name(code):
    for name in dir(PETSc.KSP.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.KSP.ConvergedReason, name) == code:
            return name.lower()
    return str(code)
