"""The global pressure solve: I - C as a distributed PETSc matrix, solved with KSP.

GMRES with BoomerAMG (HMIS coarsening, ext+i interpolation, P_max 4: all converged on this
nonsymmetric matrix while planning; strong threshold 0.25, hypre's choice for 2D, and
l1-scaled symmetric Gauss-Seidel smoothing, robust on any number of ranks: 6 iterations a step
and 24.7 CPU us per particle a step on the dam break at 1e5 particles against 8 and 28.1 with
the planning's 0.5 and symmetric SOR/Jacobi; docs/benchmark.md) and right preconditioning, so
that the tolerance bounds the true residual: ||d - (I - C) p||_2 <= rtol ||d||_2. Any KSP or
PC can be chosen through the options database under the prefix `fpm_pressure_`
(e.g. -fpm_pressure_ksp_type bcgs); the command line wins over the scene, the scene over these
defaults.

A pinned system (system.py: no Dirichlet row, the constant in the null space of I - C) is
solved as P (I - C) p = P d, P taking out the mean over the floating rows: the operator is
PETSc's MATLRC applying I - C and then P, the right side is P d, and BoomerAMG is built on I - C
with one floating row replaced by p_k = 0 (nonsingular). With right preconditioning GMRES
then bounds ||P (d - (I - C) p)|| / ||P d||, and the returned p has mean zero on the floating
rows. (PETSc's MatNullSpace alone does not do it: the left null vector of the nonsymmetric
I - C is not the constant, so taking the constant out of d leaves the system inconsistent and
GMRES stalls at that inconsistency; docs/method.md.)

The preconditioner is kept across steps (KeptPreconditioner): set up on one step's matrix, it
preconditions the following steps' matrices, whose rows it finds by the particles' permanent
ids (particles migrate between ranks, management adds and removes some), until a solve takes
more than `reuse_margin` (REUSE_MARGIN) iterations beyond the fewest since the set-up, or fails;
then it is set up again. The particles move a fraction of h a step, so the matrix changes
slowly: on the dam break at 4e4 particles (one rank, management off) a BoomerAMG set-up took
0.23 s, a solve 0.3 s in 7-8 iterations; the one of the first step still gave 8 iterations 11
steps later, 10 after 14 steps, 13 after 36 (docs/benchmark.md, "The cost of a step").
-fpm_pressure_reuse_preconditioner false sets it up for every solve.
"""
import weakref

import numpy as np
from petsc4py import PETSc

from ..parallel import global_all, global_any, global_min, previous_rows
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
    "pc_hypre_boomeramg_strong_threshold": "0.25",
    "pc_hypre_boomeramg_relax_type_all": "l1-Gauss-Seidel",
}
REUSE_MARGIN = 2  # iterations beyond the fewest since the set-up that call for a new one
STALE_FACTOR, STALE_EXTRA = 3, 5  # a kept set-up's solve stops at 3 x its fewest + 5, redone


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
        self.max_iterations = int(max_iterations)
        self.ksp = PETSc.KSP().create(comm=comm)
        self.ksp.setOptionsPrefix(prefix)
        self.ksp.setTolerances(rtol=self.rtol, atol=0.0, max_it=int(max_iterations))
        self.ksp.setInitialGuessNonzero(True)
        self.ksp.setFromOptions()
        db = PETSc.Options(prefix)
        self.kept = None
        if db.getBool("reuse_preconditioner", True):
            self.kept = KeptPreconditioner(comm, prefix, db.getInt("reuse_margin", REUSE_MARGIN))
            self.kept.attach(self.ksp)
            # PETSc destroys a KSP left to it at PetscFinalize, after Python has shut down: a
            # python PC must have gone by then (it segfaulted at exit otherwise).
            weakref.finalize(self, _drop_python_pc, self.ksp)
        self._matrices = 0
        self._matrix = None
        self._pinned = ()  # the shell operator P (I - C) and its preconditioning matrix
        self._prepared_for = None

    @property
    def pc(self):
        """The PC that does the work: the kept one's, or the KSP's own."""
        return self.kept.inner if self.kept else self.ksp.getPC()

    @property
    def setups(self):
        """How many preconditioner set-ups there were so far."""
        return self.kept.setups if self.kept else self._matrices

    def prepare(self, system):
        """Assemble I - C as a distributed matrix and hand it to the KSP, the preconditioner
        set up again where due (collective). The compiled kernel writes PETSc's CSR with sorted
        columns, which PETSc takes as they are: on one rank whole (MatCreateSeqAIJWithArrays),
        on several split at the rank's own columns (MatCreateMPIAIJWithSplitArrays; measured
        at 1.6e5 particles, one rank: 0.36 s with the rows' columns unsorted through
        MatSetValues, 0.01 s now; on 2 ranks PETSc's copy of the whole rows took 37 ms a step
        on each, docs/design-notes.md)."""
        csr = system.global_csr()
        n, n_global = system.n_owned, system.halo.n_global
        if self._matrix is not None and global_any(
                self.comm, self._matrix.getSizes() != ((n, n_global), (n, n_global))):
            self.ksp.reset()  # particles migrated: a KSP keeps its first layout otherwise
        matrix = PETSc.Mat().createAIJWithArrays(size=((n, n_global), (n, n_global)), csr=csr,
                                                 comm=self.comm)
        matrix.assemble()
        self._matrices += 1
        for mat in self._pinned:
            mat.destroy()
        self._pinned = _pinned_operators(matrix, system) if system.pinned else ()
        if self.kept:
            self.kept.follow(system, self._preconditioning(matrix))
        self.ksp.setOperators(*(self._pinned or (matrix,)))
        if self._matrix is not None:
            self._matrix.destroy()
        self._matrix = matrix  # PETSc uses the arrays themselves (petsc4py holds them)
        self._prepared_for = weakref.ref(system)

    def _preconditioning(self, matrix):
        """The matrix the preconditioner is built on: I - C, or for a pinned system I - C with
        one floating row pinned (_pinned_operators)."""
        return self._pinned[1] if self._pinned else matrix

    def solve(self, system, p0, counted=True):
        """(p, SolveInfo) for (I - C) p = d from the initial pressure p0 (collective). A solve
        that fails with a kept preconditioner is done again with a new one. A solve not
        `counted` (the volume correction's second right side) leaves the kept set-up's record
        of iterations, which decides when it is set up again, as it was."""
        if self._prepared_for is None or self._prepared_for() is not system:
            self.prepare(system)
        b = self._matrix.createVecLeft()
        x = self._matrix.createVecRight()
        b.setArray(system.project(system.rhs))
        p0 = np.asarray(p0, dtype=np.float64)
        x.setArray(p0)
        limit = self.kept.iteration_limit() if self.kept and not self.kept.fresh else None
        if limit is not None:  # a kept preconditioner gone stale is given up on early
            self.ksp.setTolerances(max_it=min(limit, self.max_iterations))
        self.ksp.solve(b, x)
        if limit is not None:
            self.ksp.setTolerances(max_it=self.max_iterations)
        iterations, reason = int(self.ksp.getIterationNumber()), self.ksp.getConvergedReason()
        if self.kept and reason <= 0 and not self.kept.fresh:
            self.kept.set_up(system, self._preconditioning(self._matrix))
            x.setArray(p0)
            self.ksp.solve(b, x)
            reason = self.ksp.getConvergedReason()
            iterations += int(self.ksp.getIterationNumber())
        if self.kept and counted:
            self.kept.solved(int(self.ksp.getIterationNumber()))
        p = x.getArray().copy()
        if system.pinned:
            p[system.floating] -= system.floating_mean(p)
        for vec in (b, x):
            vec.destroy()
        return p, SolveInfo(solver=self.name, iterations=iterations,
                            residual=system.relative_residual(p), converged=reason > 0,
                            reason=_reason_name(reason))

    def release(self):
        """Free the last system's matrix and the pinned operators on it once its solves are
        done; the kept preconditioner stays (collective). Between two steps' solves nothing
        holds a matrix then (with the kept set-up on hypre's copy, the dam break's peak RSS at
        99,130 particles on one rank fell from 5.90 to 4.79 KiB a particle; docs/benchmark.md,
        "Memory")."""
        self.ksp.reset()
        for mat in self._pinned + ((self._matrix,) if self._matrix is not None else ()):
            mat.destroy()
        self._pinned, self._matrix, self._prepared_for = (), None, None

    def destroy(self):
        """Free the KSP, the kept preconditioner, the last matrix and the pinned operators
        (collective)."""
        self.release()
        if self.kept:
            self.kept.release()
        self.ksp.destroy()


class KeptPreconditioner:
    """The pressure KSP's preconditioner kept across steps (a PETSc "python" PC): an inner PC
    of the options' type set up on the matrix of an earlier step, applied to a later step's
    vectors through the map from that step's particles (by permanent id) to the set-up's rows.
    A particle new since has no row there, and the set-up is made again (follow); the rows
    of particles gone since get 0."""

    def __init__(self, comm, prefix, margin):
        self.comm = comm
        self.margin = int(margin)
        self.inner = PETSc.PC().create(comm=comm)
        self.inner.setOptionsPrefix(prefix)
        self.inner.setFromOptions()
        self.setups = 0
        self.fresh = False  # set up for the system being solved
        self._due = True
        self._ids = self._offset = None  # the set-up's particles (this rank's) and first row
        self._fewest = None  # iterations of the solves since the set-up
        self._map = None  # (scatter, vector then, vector then), or None: the same numbering

    def attach(self, ksp):
        """Make this the PC of `ksp` (local)."""
        pc = ksp.getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        pc.setPythonContext(self)

    def follow(self, system, matrix):
        """Get ready for `system` (its PETSc matrix `matrix`): set up again where due, else map
        its rows to the set-up's (collective)."""
        if self._due:
            self.set_up(system, matrix)
            return
        self.fresh = False
        self._free_map()
        ids, offset = system.halo.owned_ids, system.halo.offset
        same = offset == self._offset and np.array_equal(ids, self._ids)
        if global_all(self.comm, same):
            return
        rows_then = previous_rows(self.comm, self._ids, self._offset, ids)
        matched = np.flatnonzero(rows_then >= 0)
        if global_any(self.comm, len(matched) < len(ids)):
            # A particle new since the set-up (a fill, an inflow particle) has no row in it and
            # the identity would precondition it: on the dam break at 1e5 particles the solve
            # after each management step ran into the stale limit (29 iterations) and was done
            # again (8-10 more); set up again at once (docs/benchmark.md).
            self.set_up(system, matrix)
            return
        now = PETSc.IS().createGeneral((offset + matched).astype(PETSc.IntType), comm=self.comm)
        then = PETSc.IS().createGeneral(rows_then[matched].astype(PETSc.IntType), comm=self.comm)
        x_then, y_then = self.inner.getOperators()[1].createVecs()
        template = matrix.createVecLeft()
        self._map = (PETSc.Scatter().create(template, now, x_then, then), x_then, y_then)
        for item in (now, then, template):
            item.destroy()

    def set_up(self, system, matrix):
        """Set the inner PC up on `matrix`, the matrix of `system` (collective). It keeps a
        matrix of its own: BoomerAMG hypre's copy (PCHYPRE converts to it anyway, and takes a
        MATHYPRE as it is), any other PC a PETSc copy, so that the step's matrix and its arrays
        can go once its solves are done (KrylovSolver.release)."""
        self._free_map()
        self.inner.reset()  # the old set-up, whose sizes may differ
        own = matrix.convert("hypre", PETSc.Mat()) if self.inner.getType() == PETSc.PC.Type.HYPRE \
            else matrix.duplicate(copy=True)  # convert without `out` would convert in place
        self.inner.setOperators(own, own)  # the PC keeps its own reference to it
        own.destroy()
        self.inner.setUp()
        self._ids = np.array(system.halo.owned_ids, dtype=np.int64)
        self._offset = system.halo.offset
        self._fewest, self._due, self.fresh = None, False, True
        self.setups += 1

    def iteration_limit(self):
        """The most iterations a solve with this set-up may take before it is set up again and
        the solve redone: STALE_FACTOR times the fewest since the set-up, plus STALE_EXTRA (None
        before its first solve). On the dam break at 4e4 particles a stale set-up took 206
        iterations where a fresh one takes 8 (scripts/bench_step.py)."""
        return None if self._fewest is None else STALE_FACTOR * self._fewest + STALE_EXTRA

    def solved(self, iterations):
        """After each solve: a new set-up before the next one when this solve took more than
        `margin` iterations beyond the fewest since the set-up (the same on every rank)."""
        self._fewest = iterations if self._fewest is None else min(self._fewest, iterations)
        self._due = iterations > self._fewest + self.margin

    def apply(self, pc, x, y):
        """y = the inner PC applied to x, through the map to the set-up's rows (collective)."""
        if self._map is None:
            self.inner.apply(x, y)
            return
        scatter, x_then, y_then = self._map
        x_then.zeroEntries()
        scatter.scatter(x, x_then, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
        self.inner.apply(x_then, y_then)
        x.copy(y)
        scatter.scatter(y_then, y, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.REVERSE)

    def _free_map(self):
        if self._map is not None:
            for item in self._map:
                item.destroy()
        self._map = None

    def release(self):
        """Free the inner PC and the map (collective; not `destroy`, which PETSc calls on a
        python PC's context)."""
        self._free_map()
        self.inner.destroy()


def _drop_python_pc(ksp):
    """Give the KSP a plain PC in place of its python one (local: frees the python context)."""
    if ksp.handle:
        ksp.getPC().setType(PETSc.PC.Type.NONE)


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
