"""The manufactured Poisson problem (fpm_petsc.manufactured) as a study's variant: a problem file
instead of a scene, run on any number of ranks with

    mpirun -n RANKS python -m fpm_petsc.study.problem problem.toml

in the variant's directory, which gets summary.json (as a run's: particles, steps = 1, stages,
wall_seconds, end) with the solve's errors against the exact pressure.

    [problem]
    shape = "disk"          # "square" | "disk"
    side = 41               # lattice points across; spacing = (1 or 2) / (side - 1)
    h_over_spacing = 3.0    # h = h_over_spacing * spacing
    jitter = 0.25
    seed = 1
    [pressure]              # the scene's [pressure] fields: solver, rtol, max_iterations, ...
"""
import json
import os
import sys
import time
import tomllib
from types import MappingProxyType

import numpy as np

from ..manufactured import SHAPES, spacing
from ..scene import SECTIONS, Field, SceneError, _table

PROBLEM_FIELDS = {
    "problem": [
        Field("shape", "str", "disk", choices=SHAPES),
        Field("side", "int", 41, low=5, help="lattice points across the square or the disk"),
        Field("h_over_spacing", "float", 3.0, low=2.0, help="h / spacing"),
        Field("jitter", "float", 0.25, low=0.0, high=0.45, help="shift / spacing"),
        Field("seed", "int", 1, low=0),
    ],
    "pressure": SECTIONS["pressure"],
}


def parse_problem(text, path="<problem>"):
    """section -> read-only settings of a problem file (raises SceneError)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise SceneError(path, "", f"not valid TOML: {error}") from None
    for key in raw:
        if key not in PROBLEM_FIELDS:
            raise SceneError(path, key, f"unknown section (known: {', '.join(PROBLEM_FIELDS)})")
    return {name: MappingProxyType(_table(path, name, specs, raw.get(name, {})))
            for name, specs in PROBLEM_FIELDS.items()}


def resolution(problem):
    """(spacing, h) of the problem's cloud."""
    dx = spacing(problem["problem"]["shape"], problem["problem"]["side"])
    return dx, problem["problem"]["h_over_spacing"] * dx


def solve_problem(comm, problem):
    """Build and solve the manufactured problem; the summary (collective)."""
    from ..manufactured import poisson_case
    from ..parallel import global_max
    from ..pressure import make_solver

    start = time.perf_counter()
    p = problem["problem"]
    case = poisson_case(comm, p["shape"], p["side"], h_factor=p["h_over_spacing"],
                        jitter=p["jitter"], seed=p["seed"])
    settings = problem["pressure"]
    solver = make_solver(settings["solver"], comm, rtol=settings["rtol"],
                         max_iterations=settings["max_iterations"],
                         petsc_options=settings["petsc_options"], stopping=settings["stopping"],
                         relaxation=settings["relaxation"], sweep=settings["sweep"])
    solve_start = time.perf_counter()
    pressure, info = solver.solve(case.system, np.zeros(case.system.n_owned))
    stages = dict(case.timings, solve=time.perf_counter() - solve_start)
    max_error, rms_error = case.errors(pressure)
    return {
        "problem": dict(p), "ranks": comm.size,
        "particles": {"total": int(case.system.halo.n_global)}, "steps": 1,
        "solver": {"name": settings["solver"], "rtol": settings["rtol"],
                   "max_iterations": settings["max_iterations"]},
        "iterations": info.iterations, "residual": info.residual,
        "errors": {"max": max_error, "rms": rms_error},
        "stages": {k: global_max(comm, [v], empty=0.0) for k, v in stages.items()},
        "wall_seconds": global_max(comm, [time.perf_counter() - start], empty=0.0),
        "end": "completed" if info.converged else f"the pressure solver did not converge "
                                                  f"({info.reason}, residual {info.residual:.2e})",
    }


def main(argv=None):
    """python -m fpm_petsc.study.problem PROBLEM.toml: solve, write summary.json beside it;
    status 0 when the solve converged, 1 when not, 2 for a bad problem file."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0]
    try:
        with open(path, encoding="utf-8") as f:
            problem = parse_problem(f.read(), path)
    except (OSError, SceneError) as error:
        if comm.rank == 0:
            print(f"fpm-petsc: {error}", file=sys.stderr)
        return 2
    summary = solve_problem(comm, problem)
    if comm.rank == 0:
        with open(os.path.join(os.path.dirname(path), "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
    return 0 if summary["end"] == "completed" else 1


if __name__ == "__main__":
    sys.exit(main())
