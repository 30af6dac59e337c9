#!/usr/bin/env python3
"""How the pressure of a box without Dirichlet rows is pinned (docs/method.md, "Pressure in a
box without Dirichlet rows"), measured on the Taylor-Green vortex's pressure system after
--steps steps: the pinned solve of both solvers against what does not work (PETSc's
MatNullSpace alone, one row replaced by p_k = 0, Gauss-Seidel sweeps that only take the mean
out of p).

    .venv/bin/python scripts/pressure_pinning.py [--steps 20]
"""
import argparse
import os

import numpy as np

import fpm_petsc  # noqa: F401  (puts Debian's petsc4py on the path)
from mpi4py import MPI
from petsc4py import PETSc

from fpm_petsc import stepper
from fpm_petsc.kernels import get as kernels
from fpm_petsc.pressure import make_solver
from fpm_petsc.scene import load
from fpm_petsc.simulation import Simulation

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def vortex_system(steps):
    """The pinned PoissonSystem of the vortex's step `steps` (one rank)."""
    sim = Simulation(MPI.COMM_SELF, load(os.path.join(ROOT, "cases", "taylor_green.toml")),
                     output=os.devnull, quiet=True)
    made = []
    original = stepper.PoissonSystem
    stepper.PoissonSystem = lambda **kw: made.append(original(**kw)) or made[-1]
    try:
        for _ in range(steps):
            sim.stepper.step(sim.state, sim.time_step())
    finally:
        stepper.PoissonSystem = original
    return made[-1]


def assembled(system):
    """I - C as a PETSc matrix (one rank)."""
    indptr, cols, vals = system.global_csr()
    n = system.n_owned
    matrix = PETSc.Mat().createAIJ(size=(n, n), comm=MPI.COMM_SELF,
                                   csr=(indptr.astype(PETSc.IntType), cols.astype(PETSc.IntType),
                                        vals))
    matrix.assemble()
    return matrix


def petsc_solve(matrix, rhs, max_it=300):
    """GMRES + BoomerAMG (right preconditioning) on matrix from zero: (x, PETSc's own residual
    history)."""
    ksp = PETSc.KSP().create(MPI.COMM_SELF)
    ksp.setOperators(matrix)
    ksp.setType("gmres")
    ksp.setPCSide(PETSc.PC.Side.RIGHT)
    ksp.getPC().setType("hypre")
    ksp.setTolerances(rtol=1e-10, atol=0.0, max_it=max_it)
    ksp.setConvergenceHistory()
    b, x = matrix.createVecLeft(), matrix.createVecRight()
    b.setArray(rhs)
    x.set(0.0)
    ksp.solve(b, x)
    history = ksp.getConvergenceHistory()
    return x.getArray().copy(), history[-1] / history[0], ksp.getIterationNumber()


def mean_only_sweeps(system, omega, sweeps):
    """Gauss-Seidel sweeps of (I - C) p = d taking only the mean out of p: the projected
    residual they stall at."""
    c, n = system.coupling, system.n_owned
    p_local = np.zeros(n + system.halo.n_ghost)
    indptr, indices = c.indptr.astype(np.int64), c.indices.astype(np.int64)
    for _ in range(sweeps):
        p_local[:n] -= p_local[:n].mean()
        p_local[n:] = system.halo.exchange(p_local[:n])
        kernels().sor_sweep(indptr, indices, c.data, system.rhs, omega, p_local, False)
    p = p_local[:n] - p_local[:n].mean()
    return system.relative_residual(p)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    system = vortex_system(args.steps)
    d = system.rhs
    print(f"step {args.steps}: {system.n_owned} rows, none Dirichlet; ||d|| = "
          f"{np.linalg.norm(d):.3g}")
    pinned = {}
    for name, settings in (("krylov", {}), ("local", dict(sweep="gauss-seidel", relaxation=1.5,
                                                          max_iterations=20000))):
        p, info = make_solver(name, MPI.COMM_SELF, rtol=1e-10, **settings).solve(
            system, np.zeros(system.n_owned))
        pinned[name] = p
        print(f"pinned, {name}: {info.iterations} iterations, projected residual "
              f"{info.residual:.2g}, mean {p.mean():.1e}")
    scale = np.abs(pinned["krylov"]).max()
    apart = np.abs(pinned["local"] - pinned["krylov"]).max() / scale
    print(f"the two pinned pressures differ by {apart:.2g} of the largest")
    r = d - system.apply(pinned["krylov"])
    print(f"c = {r.mean():.3g} (the residual of (I - C) p = d, uniform to {r.std():.1g}); "
          f"c sqrt(n) / ||d|| = {abs(r.mean()) * np.sqrt(len(d)) / np.linalg.norm(d):.2g}")
    matrix = assembled(system)
    space = PETSc.NullSpace().create(constant=True, comm=MPI.COMM_SELF)
    matrix.setNullSpace(space)
    matrix.setTransposeNullSpace(space)
    p, own, its = petsc_solve(matrix, d)
    p -= p.mean()
    print(f"MatNullSpace alone: {its} iterations, PETSc's residual {own:.2g}, projected residual "
          f"{system.relative_residual(p):.3g}, {np.abs(p - pinned['krylov']).max() / scale:.3g} "
          "off")
    one_row = assembled(system)
    one_row.zeroRows([0], diag=1.0)
    p, _, its = petsc_solve(one_row, np.concatenate([[0.0], d[1:]]))
    p -= p.mean()
    r = d - system.apply(p)
    print(f"one row p_0 = 0: {its} iterations, projected residual "
          f"{system.relative_residual(p):.3g}, residual {abs(r[0]):.2g} in that row and "
          f"{np.abs(r[1:]).max():.2g} elsewhere, "
          f"{np.abs(p - pinned['krylov']).max() / scale:.3g} off")
    for omega in (1.0, 1.5):
        print(f"Gauss-Seidel (omega {omega:g}) taking only the mean out: projected residual "
              f"{mean_only_sweeps(system, omega, 1600):.2g} after 1,600 sweeps")


if __name__ == "__main__":
    main()
