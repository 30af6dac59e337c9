"""The global pressure solve: I - C as a distributed PETSc matrix, solved with KSP.

GMRES with BoomerAMG (HMIS coarsening, ext+i interpolation, P_max 4, strong threshold 0.5: all
converged on this nonsymmetric matrix while planning) and right preconditioning, so that the
tolerance bounds the true residual: ||d - (I - C) p||_2 <= rtol ||d||_2. Any KSP or PC can be
chosen through the options database under the prefix `fpm_pressure_`
(e.g. -fpm_pressure_ksp_type bcgs); the command line wins over the scene, the scene over these
defaults.

A pinned system (system.py: no Dirichlet row, the constant in the null space of I - C) is
solved as P (I - C) p = P d, P taking out the mean over the floating rows: the operator is a
shell matrix applying I - C and then P, the right side is P d, and BoomerAMG is built on I - C
with one floating row replaced by p_k = 0 (nonsingular). With right preconditioning GMRES
then bounds ||P (d - (I - C) p)|| / ||P d||, and the returned p has mean zero on the floating
rows. (PETSc's MatNullSpace alone does not do it: the left null vector of the nonsymmetric
I - C is not the constant, so taking the constant out of d leaves the system inconsistent and
GMRES stalls at that inconsistency; docs/method.md.)
"""
import numpy as np
from petsc4py import PETSc

from ..parallel import global_any, global_min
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
        self._pinned = ()  # the shell operator P (I - C) and its preconditioning matrix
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
        for mat in self._pinned:
            mat.destroy()
        self._pinned = _pinned_operators(self._matrix, system) if system.pinned else ()
        self.ksp.setOperators(*(self._pinned or (self._matrix,)))
        self._prepared_for = system

    def solve(self, system, p0):
        """(p, SolveInfo) for (I - C) p = d from the initial pressure p0 (collective)."""
        if self._prepared_for is not system:
            self.prepare(system)
        b = self._matrix.createVecLeft()
        x = self._matrix.createVecRight()
        b.setArray(system.project(system.rhs))
        x.setArray(np.asarray(p0, dtype=np.float64))
        self.ksp.solve(b, x)
        p = x.getArray().copy()
        if system.pinned:
            p[system.floating] -= system.floating_mean(p)
        reason = self.ksp.getConvergedReason()
        for vec in (b, x):
            vec.destroy()
        return p, SolveInfo(solver=self.name, iterations=int(self.ksp.getIterationNumber()),
                            residual=system.relative_residual(p), converged=reason > 0,
                            reason=_reason_name(reason))

    def destroy(self):
        """Free the KSP and the last matrix (collective)."""
        for mat in self._pinned + ((self._matrix,) if self._matrix is not None else ()):
            mat.destroy()
        self.ksp.destroy()


def _pinned_operators(matrix, system):
    """(P (I - C), I - C with its first floating row (in global numbering) replaced by p_k = 0
    for the preconditioner) (collective). P A = A - e (A^T e)^T / n_f with e the indicator of
    the floating rows: a low-rank correction of A (PETSc's MATLRC, applied as A x + U c V^T x
    with U = e, V = A^T e, c = -1 / n_f)."""
    n, n_global = matrix.getSizes()[0]
    e = PETSc.Mat().createDense(((n, n_global), (None, 1)), comm=matrix.comm)
    e.setUp()
    e.getDenseArray()[:, 0] = system.floating
    e.assemble()
    v = e.duplicate()
    column, image = e.getDenseColumnVec(0), v.getDenseColumnVec(0)
    matrix.multTranspose(column, image)
    e.restoreDenseColumnVec(0)
    v.restoreDenseColumnVec(0)
    c = PETSc.Vec().createSeq(1, comm=PETSc.COMM_SELF)
    c.set(-1.0 / system.n_floating)
    operator = PETSc.Mat().createLRC(matrix, e, c, v)
    for item in (e, v, c):
        item.destroy()
    first = np.flatnonzero(system.floating)
    mine = system.halo.offset + first[0] if len(first) else np.inf
    pinned_row = int(global_min(system.halo.comm, [mine]))
    preconditioning = matrix.duplicate(copy=True)
    rows = [pinned_row] if system.halo.offset <= pinned_row < system.halo.offset + len(
        system.floating) else []
    preconditioning.zeroRows(np.array(rows, dtype=PETSc.IntType), diag=1.0)
    return operator, preconditioning


def _reason_name(code):
    for name in dir(PETSc.KSP.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.KSP.ConvergedReason, name) == code:
            return name.lower()
    return str(code)
