#!/usr/bin/env python3
"""The Taylor-Green vortex side by side: fpm-petsc (cases/taylor_green.toml, one rank) and
PySPH's EDAC scheme (pysph.examples.taylor_green, its own set-up: nx = 50, Re = 100, t = 2),
each on one core (taskset -c 0 where present), one after the other in one run.

    .venv/bin/python scripts/peers/compare_taylor_green.py [--output out/peers/tgv] [--nx 50]

Prints a markdown table (wall and CPU seconds of each run, the relative L1 velocity error and
the speeds' L1 error at t = 2, the decay rate's error) and writes it to OUTPUT/comparison.md.
PySPH must be installed first (scripts/peers/install_pysph.sh); without it only fpm-petsc runs.
"""
import argparse
import math
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

import pysph_runs  # noqa: E402


def timed_run(scene, output):
    """(wall s, CPU s) of `fpm-petsc run SCENE --output OUTPUT` on one rank, pinned to core 0
    (taskset where present); the peers' scripts time fpm-petsc with it."""
    command = [os.path.join(os.path.dirname(sys.executable), "fpm-petsc"), "run", scene,
               "--output", output, "--quiet"]
    if shutil.which("taskset"):
        command = ["taskset", "-c", "0"] + command
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, check=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def fpm_petsc_run(nx, output):
    """(wall s, CPU s, snapshots) of cases/taylor_green.toml at nx across on one rank."""
    import validate
    from fpm_petsc.io.results import read_snapshot, snapshot_paths

    shutil.rmtree(output, ignore_errors=True)
    scene = validate.scene_path("taylor_green" if nx == 50 else f"taylor_green_{nx}", output)
    wall, cpu = timed_run(scene, output)
    snaps = [read_snapshot(p) for p in snapshot_paths(output)]
    return wall, cpu, snaps


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/peers/tgv")
    parser.add_argument("--nx", type=int, default=50)
    args = parser.parse_args()
    import validate

    os.makedirs(args.output, exist_ok=True)
    wall, cpu, snaps = fpm_petsc_run(args.nx, os.path.join(args.output, "fpm-petsc"))
    last = snaps[-1]
    vector, speed, _ = validate.taylor_green_errors(last)
    decay = math.exp(-8 * math.pi ** 2 * last["time"] / validate.RE)
    fluid = last["kind"] == 0
    peak = abs(float(np.linalg.norm(last["velocity"][fluid, :2], axis=1).max()) / decay - 1)
    rows = [("fpm-petsc (midpoint step, Krylov)", wall, cpu, f"{100 * vector:.3f}%", speed, peak)]
    if pysph_runs.installed():
        r = pysph_runs.taylor_green(nx=args.nx, scheme="edac",
                                    output_dir=os.path.join(args.output, "pysph"))
        rows.append(("PySPH 1.0b2 EDAC", r["wall_seconds"], r["cpu_seconds"], "-",
                     r["l1_error"], r["decay_error"]))
    else:
        print("PySPH is not installed (scripts/peers/install_pysph.sh): fpm-petsc only")
    lines = [f"Taylor-Green vortex, {args.nx} across, Re = 100, t = 2, one core each:", "",
             "| code | wall s | CPU s | L1 velocity (vector) error | L1 speed error (PySPH's "
             "measure) | peak speed error |", "| --- | --- | --- | --- | --- | --- |"]
    for name, w, c, v, s, d in rows:
        lines.append(f"| {name} | {w:.1f} | {c:.1f} | {v} | {100 * s:.3f}% | {100 * d:.3f}% |")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(args.output, "comparison.md"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
