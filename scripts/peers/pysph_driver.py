"""Run one PySPH example inside PySPH's own virtual environment and time only its solve.

Called by pysph_runs.py (never imported by fpm-petsc): the PySPH venv's python runs

    python pysph_driver.py --json RESULT.json [--analyse dam_break|taylor_green] \
        MODULE [EXAMPLE ARGUMENTS...]

e.g. ``pysph_driver.py --json r.json pysph.examples.dam_break_2d --scheme wcsph --tf 0.7
--disable-output``. The example's arguments are exactly its command line. The driver builds the
example's Application, calls ``setup(argv)`` (parsing, particles and the one-time Cython
compilation of the kernels, cached in ~/.pysph/source) and then times ``solve()`` alone: the
same interval PySPH prints as "Run took". With output enabled, ``--analyse`` reads the output
files the way the example's own post_process does and adds the errors to the result.
"""

import argparse
import importlib
import json
import math
import os
import sys
import time

import numpy as np

G = 9.81           # dam_break_2d's gravity
COLUMN_WIDTH = 1.0  # dam_break_2d's fluid_column_width (Martin & Moyce's a)
FRONT_NEIGHBOURS = 5    # as fpm-petsc's front_x: at least 5 fluid neighbours ...
FRONT_RADIUS_DX = 3.0   # ... within 3 spacings (fpm-petsc's h is 3 spacings)


def application_class(module):
    from pysph.solver.application import Application
    found = [v for v in vars(module).values()
             if isinstance(v, type) and issubclass(v, Application) and v is not Application
             and v.__module__ == module.__name__]
    if len(found) != 1:
        raise SystemExit(f"pysph_driver: {module.__name__} defines {len(found)} Applications")
    return found[0]


def output_files(output_dir):
    from pysph.solver.utils import get_files
    return get_files(output_dir)


def load(fname):
    from pysph.solver.utils import load as pysph_load
    return pysph_load(fname)


def bulk_front(x, y, radius):
    """Largest x among particles with at least FRONT_NEIGHBOURS others within radius."""
    order = np.argsort(-x)
    r2 = radius * radius
    for i in order:
        close = (x - x[i]) ** 2 + (y - y[i]) ** 2 <= r2
        if close.sum() - 1 >= FRONT_NEIGHBOURS:
            return float(x[i])
    return float("nan")


def analyse_dam_break(output_dir, dx):
    """Front x/a against T = t sqrt(2 g / a), as dam_break_2d's post_process (x.max() of the
    fluid), plus the front of the fluid particles with >= 5 fluid neighbours within 3 dx."""
    T, Z, Z_bulk = [], [], []
    for fname in output_files(output_dir):
        data = load(fname)
        fluid = data["arrays"]["fluid"]
        x, y = fluid.get("x"), fluid.get("y")
        T.append(data["solver_data"]["t"] * math.sqrt(2.0 * G / COLUMN_WIDTH))
        Z.append(float(x.max()) / COLUMN_WIDTH)
        Z_bulk.append(bulk_front(x, y, FRONT_RADIUS_DX * dx) / COLUMN_WIDTH)
    return {"front_T": T, "front_Z": Z, "front_Z_bulk": Z_bulk}


def exact_taylor_green(U, b, t, x, y):
    """taylor_green.exact_solution: the decaying vortex on the unit square."""
    f = U * math.exp(b * t)
    u = -np.cos(2 * np.pi * x) * np.sin(2 * np.pi * y)
    v = np.sin(2 * np.pi * x) * np.cos(2 * np.pi * y)
    return f * u, f * v


def analyse_taylor_green(output_dir, re, U=1.0):
    """taylor_green's post_process for every output file, velocity part: L1 error of the speed
    relative to the mean exact speed, and the relative error of the peak speed against
    U exp(-8 pi^2 t / Re) (its "linf", the decay error)."""
    b = -8.0 * math.pi ** 2 / re
    rows = []
    for fname in output_files(output_dir):
        data = load(fname)
        t = float(data["solver_data"]["t"])
        fluid = data["arrays"]["fluid"]
        x, y, m, u, v = fluid.get("x", "y", "m", "u", "v")
        ue, ve = exact_taylor_green(U, b, t, x, y)
        vmag = np.sqrt(u ** 2 + v ** 2)
        vmag_e = np.sqrt(ue ** 2 + ve ** 2)
        peak_e = U * math.exp(b * t)
        rows.append({
            "t": t,
            "n": int(len(x)),
            "l1": float(np.average(np.abs(vmag - vmag_e)) / np.average(np.abs(vmag_e))),
            "decay": float(abs(vmag.max() - peak_e) / peak_e),
            "peak_speed": float(vmag.max()),
            "peak_speed_exact": peak_e,
            "ke": float(0.5 * np.sum(m * vmag ** 2)),
            "ke_exact": float(0.5 * np.sum(m * vmag_e ** 2)),
            "file": os.path.basename(fname),
        })
    return {"history": rows}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", required=True, help="write the result here")
    parser.add_argument("--analyse", choices=["dam_break", "taylor_green"])
    parser.add_argument("module", help="e.g. pysph.examples.dam_break_2d")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the example's arguments")
    opts = parser.parse_args(argv)

    module = importlib.import_module(opts.module)
    app = application_class(module)()
    t0 = time.perf_counter()
    app.setup(argv=list(opts.args))
    setup_s = time.perf_counter() - t0

    solver = app.solver
    # real particles only (periodic runs hold ghost copies too)
    arrays = {pa.name: pa.get_number_of_particles(real=True) for pa in app.particles}
    fluid = next(pa for pa in app.particles if pa.name == "fluid")
    result = {
        "module": opts.module,
        "args": list(opts.args),
        "application": type(app).__name__,
        "pysph_version": __import__("pysph").__version__,
        "particles": arrays,
        "fluid_h": float(fluid.get("h")[0]),
        "dt_initial": float(solver.dt),
        "tf": float(solver.tf),
        "adaptive_timestep": bool(getattr(solver, "adaptive_timestep", False)),
        "kernel": type(solver.kernel).__name__ if getattr(solver, "kernel", None) else None,
        "integrator": type(solver.integrator).__name__,
        "output_dir": app.output_dir,
        "setup_seconds": setup_s,   # includes the one-time kernel compilation (or cache load)
        "openmp": bool(__import__("compyle.config", fromlist=["get_config"])
                       .get_config().use_openmp),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
        else None,
    }
    for name in ("dx", "hdx", "h", "nu", "dt", "co"):
        value = getattr(app, name, None)
        if isinstance(value, (int, float)):
            result["app_" + name] = float(value)
    for pa in app.particles:
        n = pa.get_number_of_particles(real=True)
        x, y = pa.get("x")[:n], pa.get("y")[:n]
        result[f"bbox_{pa.name}"] = [float(x.min()), float(x.max()), float(y.min()),
                                     float(y.max())]

    c0, w0 = time.process_time(), time.perf_counter()
    app.solve()
    result["wall_seconds"] = time.perf_counter() - w0
    result["cpu_seconds"] = time.process_time() - c0
    result["steps"] = int(solver.count)
    result["t_end"] = float(solver.t)
    result["seconds_per_step"] = result["wall_seconds"] / max(1, solver.count)
    total = sum(arrays.values())
    result["us_per_particle_step"] = 1e6 * result["wall_seconds"] / max(1, solver.count * total)

    if opts.analyse and not app.options.disable_output:
        if opts.analyse == "dam_break":
            result.update(analyse_dam_break(app.output_dir, float(app.dx)))
        else:
            result.update(analyse_taylor_green(app.output_dir, float(app.options.re)))
    with open(opts.json, "w") as f:
        json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
