#!/usr/bin/env python3
"""Pressure benchmark: WLS stencils and both pressure solvers against N and the rank count.

For each N (2D jittered lattice on the unit square, Dirichlet on two sides, Neumann on the
others, a manufactured solution) and each rank count, it measures the stencil build (halo,
neighbour lists, derivative stencils), the assembly (Poisson rows, and the PETSc matrix for
Krylov), the iterations and solve time of both solvers to the same true relative residual, and
the error against the exact solution. The local iteration may be capped by a time budget; its
record then says so and gives the residual reached.

    .venv/bin/python scripts/bench_pressure.py --output out/bench
writes out/bench/bench_pressure.json (one record per run), bench_pressure.md and
bench_pressure.png. Each rank count runs as its own `mpirun -n R` job of this script.
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

SIZES = (100, 200, 400, 800)  # lattice sides: N = 1e4, 4e4, 1.6e5, 6.4e5
REFERENCE_SIZES = (100, 400)  # where the NumPy reference stencils are timed too (1 rank)
# The solvers compared: Krylov, the paper's Jacobi sweeps, over-relaxed Gauss-Seidel sweeps.
SOLVERS = {"krylov": dict(solver="krylov"), "local": dict(solver="local"),
           "local-sor": dict(solver="local", sweep="gauss-seidel", relaxation=1.5)}


def _arguments():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/bench", help="directory for the results")
    parser.add_argument("--sides", type=int, nargs="+", default=list(SIZES),
                        help="lattice sides n (N = n^2 particles)")
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rtol", type=float, default=1e-8, help="true relative residual")
    parser.add_argument("--h-factor", type=float, default=3.0, help="h in lattice spacings")
    parser.add_argument("--local-budget", type=float, default=30.0,
                        help="seconds the local iteration may take per solve")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return parser.parse_args()


def _timed(comm, work):
    """(result, seconds) of a collective piece of work, timed from a barrier to the slowest rank."""
    comm.Barrier()
    start = time.perf_counter()
    result = work()
    comm.Barrier()
    return result, time.perf_counter() - start


def worker(args):
    """Runs inside mpirun: every size, both solvers; rank 0 prints one JSON record per line."""
    import fpm_petsc  # noqa: F401
    from mpi4py import MPI

    from fpm_petsc.kernels import reference
    from fpm_petsc.manufactured import poisson_case, spacing
    from fpm_petsc.neighbours import find_neighbours
    from fpm_petsc.pressure import make_solver

    comm = MPI.COMM_WORLD
    for side in args.sides:
        case, _ = _timed(comm, lambda: poisson_case(comm, "square", side, h_factor=args.h_factor))
        n = int(case.system.halo.n_global)
        stencil_s = comm.allreduce(case.timings["stencil"], op=MPI.MAX)
        rows_s = comm.allreduce(case.timings["rows"], op=MPI.MAX)
        neighbours = comm.allreduce(float(case.system.coupling.nnz), op=MPI.SUM) / n
        extra = {}
        if comm.size == 1 and side in REFERENCE_SIZES:
            h = args.h_factor * spacing("square", side)
            x = case.cloud.x
            nbrs = find_neighbours(x, len(x), h)
            start = time.perf_counter()
            reference.neighbours(x, len(x), h)
            reference.wls_derivatives(x, nbrs.ptr, nbrs.idx, len(x), h, 6.0, 1e-7)
            extra["stencil_reference_s"] = time.perf_counter() - start
        for name, settings in SOLVERS.items():
            solver = make_solver(settings["solver"], comm, rtol=args.rtol,
                                 max_iterations=10 ** 9, time_budget=args.local_budget,
                                 **{k: v for k, v in settings.items() if k != "solver"})
            _, prepare_s = _timed(comm, lambda: solver.prepare(case.system))
            (p, info), solve_s = _timed(
                comm, lambda: solver.solve(case.system, np.zeros(case.system.n_owned)))
            if not info.converged and 0 < info.residual < 1:
                # Sweeps slow down as they go, so this straight-line extrapolation in log
                # residual is a lower estimate of the time to reach rtol.
                extra["estimated_s"] = solve_s * np.log(args.rtol) / np.log(info.residual)
            else:
                extra.pop("estimated_s", None)
            record = dict(solver=name, ranks=comm.size, n=n, stencil_s=stencil_s,
                          assembly_s=rows_s + prepare_s, iterations=info.iterations,
                          solve_s=solve_s, residual=info.residual,
                          max_error=case.errors(p)[0], converged=info.converged,
                          stopped_by=info.reason, mean_neighbours=neighbours, **extra)
            if comm.rank == 0:
                print("RECORD " + json.dumps(record), flush=True)
            if name == "krylov":
                solver.destroy()


def _mpirun(ranks, args):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    command = ["mpirun", "-n", str(ranks), "--oversubscribe", sys.executable, __file__,
               "--worker", "--sides", *map(str, args.sides), "--rtol", str(args.rtol),
               "--h-factor", str(args.h_factor), "--local-budget", str(args.local_budget)]
    records = []
    with subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=env) as job:
        for line in job.stdout:
            if line.startswith("RECORD "):
                records.append(json.loads(line[7:]))
                r = records[-1]
                print(f"  {r['solver']:6s} ranks {r['ranks']} N {r['n']:7d}: stencil "
                      f"{r['stencil_s']:.3f} s, {r['iterations']} its, solve {r['solve_s']:.3f} s, "
                      f"residual {r['residual']:.1e} ({r['stopped_by']})", flush=True)
    if job.returncode:
        raise SystemExit(f"benchmark job on {ranks} ranks failed (exit {job.returncode})")
    return records


def _table(records):
    lines = ["| solver | ranks | N | neighbours | stencil s (us/particle) | assembly s | iterations "
             "| solve s | true residual | max error | stopped by |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in records:
        lines.append(
            f"| {r['solver']} | {r['ranks']} | {r['n']} | {r['mean_neighbours']:.1f} | "
            f"{r['stencil_s']:.3f} ({1e6 * r['stencil_s'] / r['n'] * r['ranks']:.2f}) | "
            f"{r['assembly_s']:.3f} | {r['iterations']} | {r['solve_s']:.3f} | "
            f"{r['residual']:.1e} | {r['max_error']:.2e} | {r['stopped_by']} |")
    return "\n".join(lines)


def _comparisons(records):
    find = {(r["solver"], r["ranks"], r["n"]): r for r in records}
    lines = ["", "| N | ranks | Krylov faster than local (same residual) | than local-sor |",
             "| --- | --- | --- | --- |"]
    for (solver, ranks, n), r in sorted(find.items(), key=lambda kv: (kv[0][2], kv[0][1])):
        if solver != "krylov" or ("local", ranks, n) not in find:
            continue
        texts = []
        for name in ("local", "local-sor"):
            local = find.get((name, ranks, n))
            if local is None:
                texts.append("-")
            elif local["converged"]:
                texts.append(f"{local['solve_s'] / r['solve_s']:.0f}x")
            else:
                texts.append(f"> {local['solve_s'] / r['solve_s']:.0f}x (stopped at its budget "
                             f"with residual {local['residual']:.1e}; extrapolated to the "
                             f"residual: at least {local['estimated_s'] / r['solve_s']:.0f}x)")
        lines.append(f"| {n} | {ranks} | {' | '.join(texts)} |")
    lines += ["", "| N | Krylov solve 1 rank / 2 ranks | stencil build, compiled vs NumPy "
              "reference (1 rank) |", "| --- | --- | --- |"]
    for n in sorted({r["n"] for r in records}):
        one, two = find.get(("krylov", 1, n)), find.get(("krylov", 2, n))
        speedup = f"{one['solve_s'] / two['solve_s']:.2f}x" if one and two else "-"
        ref = one.get("stencil_reference_s") if one else None
        versus = f"{ref / one['stencil_s']:.0f}x ({ref:.2f} s vs {one['stencil_s']:.3f} s)" \
            if ref else "-"
        lines.append(f"| {n} | {speedup} | {versus} |")
    return "\n".join(lines)


def _plot(records, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for solver, marker in (("krylov", "o"), ("local", "s"), ("local-sor", "D")):
        for ranks, style in ((1, "-"), (2, "--")):
            rs = sorted((r for r in records if r["solver"] == solver and r["ranks"] == ranks),
                        key=lambda r: r["n"])
            if rs:
                open_marks = [r for r in rs if not r["converged"]]
                ax.loglog([r["n"] for r in rs], [r["solve_s"] for r in rs], style,
                          marker=marker, label=f"{solver} solve, {ranks} rank(s)")
                if open_marks:
                    ax.loglog([r["n"] for r in open_marks], [r["solve_s"] for r in open_marks],
                              "x", color="k", markersize=10)
                    ax.loglog([r["n"] for r in open_marks], [r["estimated_s"] for r in open_marks],
                              ":", marker=marker, fillstyle="none", color="k", alpha=0.5)
    for ranks, style in ((1, "-"), (2, "--")):
        rs = sorted((r for r in records if r["solver"] == "krylov" and r["ranks"] == ranks),
                    key=lambda r: r["n"])
        if rs:
            ax.loglog([r["n"] for r in rs], [r["stencil_s"] for r in rs], style, marker="^",
                      color="grey", label=f"stencil build, {ranks} rank(s)")
    ax.set_xlabel("particles N")
    ax.set_ylabel("wall time [s]")
    ax.set_title("WLS pressure solve to the same true residual\n"
                 "(x: local stopped at its time budget; dotted: its extrapolated time)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    args = _arguments()
    if args.worker:
        return worker(args)
    os.makedirs(args.output, exist_ok=True)
    records = []
    for ranks in args.ranks:
        print(f"pressure benchmark on {ranks} rank(s):", flush=True)
        records += _mpirun(ranks, args)
    with open(os.path.join(args.output, "bench_pressure.json"), "w") as f:
        json.dump(records, f, indent=1)
    text = (f"Pressure benchmark: rtol {args.rtol:g} (true relative residual), h = "
            f"{args.h_factor:g} spacings, local iteration budget {args.local_budget:g} s per "
            f"solve.\n\n" + _table(records) + "\n" + _comparisons(records) + "\n")
    with open(os.path.join(args.output, "bench_pressure.md"), "w") as f:
        f.write(text)
    _plot(records, os.path.join(args.output, "bench_pressure.png"))
    print(text)
    print(f"results in {args.output}/bench_pressure.json, .md and .png")


if __name__ == "__main__":
    main()
