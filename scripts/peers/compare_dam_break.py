#!/usr/bin/env python3
"""PySPH's dam break side by side: fpm-petsc and PySPH's dam_break_2d (WCSPH) on the same
physical set-up (water column 1 m x 2 m in a 4 m tank, rho = 1000, mu = 1e-3, g = 9.81,
spacing 0.03 m on a lattice, about 2,200 fluid particles, to t = 0.7 s), each on one core
(taskset -c 0 where present), one after the other in one run.

    .venv/bin/python scripts/peers/compare_dam_break.py [--output out/peers/dam_break]
                                                        [--variants 1e-3:1e-8 1e-2:1e-6 ...]

fpm-petsc runs cases/hard/dam_water_h31.toml (h = 3.1 spacings) with end_time 0.7 and each
variant MAX_DT:RTOL given (time.max_dt, the CFL and viscous limits still applying, and
pressure.rtol; the scene's own are 1e-3 and 1e-8); PySPH runs with
`--scheme wcsph --tf 0.7 --disable-output` for its time and once more with output for its front.
Both fronts are compared with Martin & Moyce (1952) for T = t sqrt(2 g / a) <= 3 (a = 1 m) by
the same interpolation (pysph_runs.front_rms); fpm-petsc's front is diagnostics.csv's front_x
(the fluid particles with at least 5 fluid neighbours), PySPH's the example's x.max() and the
same bulk measure. Prints a markdown table and writes it to OUTPUT/comparison.md. PySPH must
be installed first (scripts/peers/install_pysph.sh); without it only fpm-petsc runs.
"""
import argparse
import math
import os
import re
import shutil
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)

import pysph_runs  # noqa: E402
from compare_taylor_green import timed_run  # noqa: E402

SCENE = os.path.join(ROOT, "cases", "hard", "dam_water_h31.toml")
END_TIME = 0.7


def scene_text(max_dt, rtol):
    """The metre-scale dam break to t = 0.7 with time.max_dt = max_dt and pressure.rtol = rtol,
    no snapshots but the first and last."""
    with open(SCENE) as f:
        text = f.read()
    text = re.sub(r"(?m)^end_time = \S+", f"end_time = {END_TIME!r}", text)
    text = re.sub(r"(?m)^max_dt = \S+", f"max_dt = {max_dt!r}", text)
    text = re.sub(r"(?m)^rtol = \S+", f"rtol = {rtol!r}", text)
    return re.sub(r"(?m)^every = \S+", f"every = {END_TIME!r}", text)


def fpm_petsc_run(max_dt, rtol, output):
    """(wall s, CPU s, steps, fluid particles, front RMS) of one fpm-petsc run on one rank."""
    shutil.rmtree(output, ignore_errors=True)
    os.makedirs(output)
    scene = os.path.join(output, "scene.toml")
    with open(scene, "w") as f:
        f.write(scene_text(max_dt, rtol))
    wall, cpu = timed_run(scene, output)
    d = np.genfromtxt(os.path.join(output, "diagnostics.csv"), delimiter=",", names=True)
    T = d["time"] * math.sqrt(2 * pysph_runs.G / pysph_runs.COLUMN_WIDTH)
    rms = pysph_runs.front_rms(list(T), list(d["front_x"] / pysph_runs.COLUMN_WIDTH))
    return wall, cpu, len(d), int(d["n_fluid"][0]), rms


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/peers/dam_break")
    parser.add_argument("--variants", nargs="+", default=["1e-3:1e-8", "1e-2:1e-6"],
                        help="MAX_DT:RTOL of each fpm-petsc run")
    args = parser.parse_args()
    os.makedirs(args.output, exist_ok=True)
    rows = []
    for variant in args.variants:
        max_dt, rtol = (float(v) for v in variant.split(":"))
        wall, cpu, steps, n, rms = fpm_petsc_run(
            max_dt, rtol, os.path.join(args.output, f"fpm-petsc_dt{max_dt:g}_rtol{rtol:g}"))
        rows.append((f"fpm-petsc (h = 3.1 spacings, max_dt {max_dt:g} s, rtol {rtol:g}, "
                     "Krylov)", n, steps, wall, cpu, rms, None))
    if pysph_runs.installed():
        timed = pysph_runs.dam_break(scheme="wcsph", tf=END_TIME)
        fronts = pysph_runs.dam_break(scheme="wcsph", tf=END_TIME,
                                      output_dir=os.path.join(args.output, "pysph"))
        rows.append(("PySPH 1.0b2 WCSPH (dam_break_2d)", timed["particles"], timed["steps"],
                     timed["wall_seconds"], timed["cpu_seconds"], fronts["front_rms_bulk"],
                     fronts["front_rms"]))
    else:
        print("PySPH is not installed (scripts/peers/install_pysph.sh): fpm-petsc only")
    lines = [f"Dam break, water column 1 m x 2 m, spacing 0.03 m, to t = {END_TIME} s, one core "
             "each:", "",
             "| code | fluid particles | steps | wall s | CPU s | front RMS vs Martin & Moyce "
             "(T <= 3), bulk front | the same, x.max() |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, n, steps, wall, cpu, bulk, extreme in rows:
        lines.append(f"| {name} | {n} | {steps} | {wall:.1f} | {cpu:.1f} | "
                     f"{'-' if bulk is None else f'{bulk:.3f}'} | "
                     f"{'-' if extreme is None else f'{extreme:.3f}'} |")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(args.output, "comparison.md"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
