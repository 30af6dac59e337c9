#!/usr/bin/env python3
"""Demonstration of the parallel particle core: a manufactured pressure Poisson problem on a
jittered disk (Dirichlet on the upper half of the circle, Neumann on the lower), solved with
both pressure solvers on however many ranks it is launched with.

    mpirun -n 2 .venv/bin/python scripts/demo_poisson.py --output out/demo

writes particles.h5 (positions, permanent ids, owner rank, pressure of both solvers, exact
pressure), summary.json and poisson.png into the output directory.
"""
import argparse
import json
import os
import time

import numpy as np

import fpm_petsc  # noqa: F401
from mpi4py import MPI

from fpm_petsc.io import read_particles, write_particles
from fpm_petsc.manufactured import poisson_case
from fpm_petsc.pressure import make_solver


def _plot(directory):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_particles(os.path.join(directory, "particles.h5"))
    x = data["position"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    error = data["pressure_krylov"] - data["pressure_exact"]
    ranks = int(data["rank"].max()) + 1
    panels = [(data["pressure_krylov"], "pressure (Krylov)", "viridis", None),
              (error, "error against exact", "coolwarm", np.abs(error).max() * np.array([-1, 1])),
              (data["rank"], "owner rank", plt.get_cmap("tab10", ranks), (-0.5, ranks - 0.5))]
    for ax, (value, title, cmap, limits) in zip(axes, panels):
        vmin, vmax = limits if limits is not None else (None, None)
        art = ax.scatter(x[:, 0], x[:, 1], c=value, s=4, cmap=cmap, vmin=vmin, vmax=vmax)
        ax.set_aspect("equal")
        ax.set_title(title)
        fig.colorbar(art, ax=ax, shrink=0.8)
    fig.suptitle("WLS pressure Poisson problem on a jittered disk")
    fig.tight_layout()
    path = os.path.join(directory, "poisson.png")
    fig.savefig(path, dpi=110)
    return path


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/demo")
    parser.add_argument("--side", type=int, default=81, help="lattice points across the disk")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        os.makedirs(args.output, exist_ok=True)
    comm.Barrier()
    case = poisson_case(comm, "disk", args.side)
    fields = {"position": case.cloud.x, "id": case.cloud.ids, "kind": case.cloud.kind,
              "rank": np.full(len(case.cloud.ids), comm.rank, np.int32),
              "pressure_exact": case.exact}
    summary = {"ranks": comm.size, "particles": int(case.system.halo.n_global), "solvers": {}}
    for name in ("krylov", "local"):
        solver = make_solver(name, comm, rtol=1e-8, max_iterations=10 ** 6)
        start = time.perf_counter()
        p, info = solver.solve(case.system, np.zeros(case.system.n_owned))
        seconds = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
        max_error, rms_error = case.errors(p)
        fields[f"pressure_{name}"] = p
        summary["solvers"][name] = dict(iterations=info.iterations, residual=info.residual,
                                        seconds=seconds, max_error=max_error, rms_error=rms_error)
        if comm.rank == 0:
            print(f"{name:6s}: {info.iterations:6d} iterations, true residual {info.residual:.1e}, "
                  f"{seconds:.3f} s, max error {max_error:.2e}, RMS error {rms_error:.2e}")
    write_particles(comm, os.path.join(args.output, "particles.h5"), fields)
    if comm.rank == 0:
        with open(os.path.join(args.output, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
        picture = _plot(args.output)
        print(f"{summary['particles']} particles on {comm.size} ranks; results in {args.output}/ "
              f"(particles.h5, summary.json, {os.path.basename(picture)})")


if __name__ == "__main__":
    main()
