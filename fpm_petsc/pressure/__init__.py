"""The two pressure solvers behind one interface: `prepare(system)`, then
`solve(system, p0) -> (p, SolveInfo)`, both collective, both warm-started from p0, and
`release()` once the system's solves are done (frees its matrix).

- "local":  the paper's local iteration (Jacobi or Gauss-Seidel sweeps of the WLS rows), local.py;
- "krylov": the global sparse matrix with PETSc KSP (GMRES + BoomerAMG by default), krylov.py.
"""
from .local import LocalIteration
from .system import PoissonSystem, SolveInfo

SOLVERS = ("krylov", "local")


def make_solver(name, comm, rtol=1e-8, max_iterations=10000, petsc_options=None,
                stopping="residual", time_budget=None, relaxation=1.0, sweep="jacobi"):
    """The pressure solver called `name` ("krylov" or "local") (collective for "krylov")."""
    if name == "krylov":
        from .krylov import KrylovSolver

        return KrylovSolver(comm, rtol=rtol, max_iterations=max_iterations, options=petsc_options)
    if name == "local":
        return LocalIteration(rtol=rtol, max_iterations=max_iterations, stopping=stopping,
                              time_budget=time_budget, relaxation=relaxation, sweep=sweep)
    raise ValueError(f"unknown pressure solver {name!r} (expected one of {SOLVERS})")


__all__ = ["LocalIteration", "PoissonSystem", "SolveInfo", "SOLVERS", "make_solver"]
