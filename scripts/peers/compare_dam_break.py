#!/usr/bin/env python3
"""PySPH's dam break side by side: fpm-petsc and PySPH's dam_break_2d (WCSPH) on the same
physical set-up (water column 1 m x 2 m in a 4 m tank, rho = 1000, mu = 1e-3, g = 9.81,
spacing 0.03 m on a lattice, about 2,200 fluid particles, to t = 0.7 s), each on one core
(taskset -c 0 where present), one after the other in one run.

    .venv/bin/python scripts/peers/compare_dam_break.py [--output out/peers/dam_break]
                                                        [--variants 1e-3:1e-8 1e-2:1e-6:0 ...]
                                                        [--repeat 3]

fpm-petsc runs cases/hard/dam_water_h31.toml (h = 3.1 spacings) with end_time 0.7 and each
variant MAX_DT:RTOL[:STRAIN_FACTOR] given (time.max_dt, the CFL, viscous and strain limits
still applying, pressure.rtol and, where given, time.strain_factor; the scene's own are 1e-3,
1e-8 and the default 0.04); PySPH runs with
`--scheme wcsph --tf 0.7 --disable-output` for its time and once more with output for its front.
Both fronts are compared with Martin & Moyce (1952) for T = t sqrt(2 g / a) <= 3 (a = 1 m) by
the same interpolation (pysph_runs.front_rms); fpm-petsc's front is diagnostics.csv's front_x
(the fluid particles with at least 5 fluid neighbours), PySPH's the example's x.max() and the
same bulk measure. PySPH's times are those of its solver loop (its set-up and one-time
compilation left out); fpm-petsc's are given for the whole process and for its run loop (after
reading the scene, seeding and the first stencils), and the ratio is of the run loops. With
--repeat N the fpm-petsc variants and PySPH's timing run take turns N
times (the development machine's speed wanders by 30% within minutes) and the table gives the
median of each and the range of the ratio of each fpm-petsc run to the PySPH run of its round.
Prints a markdown table and writes it to OUTPUT/comparison.md. PySPH must
be installed first (scripts/peers/install_pysph.sh); without it only fpm-petsc runs.
"""
import argparse
import json
import math
import os
import re
import shutil
import sys
from collections import namedtuple

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)

import pysph_runs  # noqa: E402
from compare_taylor_green import timed_run  # noqa: E402

SCENE = os.path.join(ROOT, "cases", "hard", "dam_water_h31.toml")
END_TIME = 0.7


def scene_text(max_dt, rtol, strain_factor=None):
    """The metre-scale dam break to t = 0.7 with time.max_dt = max_dt, pressure.rtol = rtol and
    time.strain_factor (where not None), no snapshots but the first and last."""
    with open(SCENE) as f:
        text = f.read()
    if strain_factor is not None:
        text = re.sub(r"(?m)^\[time\]$", f"[time]\nstrain_factor = {strain_factor!r}", text)
    text = re.sub(r"(?m)^end_time = \S+", f"end_time = {END_TIME!r}", text)
    text = re.sub(r"(?m)^max_dt = \S+", f"max_dt = {max_dt!r}", text)
    text = re.sub(r"(?m)^rtol = \S+", f"rtol = {rtol!r}", text)
    return re.sub(r"(?m)^every = \S+", f"every = {END_TIME!r}", text)


Run = namedtuple("Run", "wall cpu steps particles rms loop")


def fpm_petsc_run(max_dt, rtol, strain_factor, output):
    """The Run of one fpm-petsc run on one rank: the process's wall and CPU seconds, the steps,
    the fluid particles, the front RMS and the run loop's wall seconds (summary.json: after the
    set-up, like PySPH's "Run took")."""
    shutil.rmtree(output, ignore_errors=True)
    os.makedirs(output)
    scene = os.path.join(output, "scene.toml")
    with open(scene, "w") as f:
        f.write(scene_text(max_dt, rtol, strain_factor))
    wall, cpu = timed_run(scene, output)
    d = np.genfromtxt(os.path.join(output, "diagnostics.csv"), delimiter=",", names=True)
    T = d["time"] * math.sqrt(2 * pysph_runs.G / pysph_runs.COLUMN_WIDTH)
    rms = pysph_runs.front_rms(list(T), list(d["front_x"] / pysph_runs.COLUMN_WIDTH))
    with open(os.path.join(output, "summary.json")) as f:
        loop = json.load(f)["wall_seconds"]
    return Run(wall, cpu, len(d), int(d["n_fluid"][0]), rms, loop)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/peers/dam_break")
    parser.add_argument("--variants", nargs="+", default=["1e-3:1e-8", "1e-2:1e-6"],
                        help="MAX_DT:RTOL[:STRAIN_FACTOR] of each fpm-petsc run")
    parser.add_argument("--repeat", type=int, default=1,
                        help="rounds of all runs, timed in turn (medians reported)")
    args = parser.parse_args()
    os.makedirs(args.output, exist_ok=True)
    variants = [(tuple(float(v) for v in variant.split(":")) + (None,))[:3]
                for variant in args.variants]
    have_pysph = pysph_runs.installed()
    if not have_pysph:
        print("PySPH is not installed (scripts/peers/install_pysph.sh): fpm-petsc only")
    runs = {variant: [] for variant in variants}  # a Run per round
    pysph = []  # the timing runs' results, per round
    for _ in range(args.repeat):
        for max_dt, rtol, strain in variants:
            name = (f"fpm-petsc_dt{max_dt:g}_rtol{rtol:g}"
                    + ("" if strain is None else f"_strain{strain:g}"))
            runs[(max_dt, rtol, strain)].append(fpm_petsc_run(
                max_dt, rtol, strain, os.path.join(args.output, name)))
        if have_pysph:
            pysph.append(pysph_runs.dam_break(scheme="wcsph", tf=END_TIME))
    pysph_walls = [timed["wall_seconds"] for timed in pysph]
    rows = []
    for (max_dt, rtol, strain), results in runs.items():
        walls, loops = [r.wall for r in results], [r.loop for r in results]
        ratios = [w / p for w, p in zip(loops, pysph_walls)]
        strain_text = "" if strain is None else f", strain_factor {strain:g}"
        rows.append((f"fpm-petsc (h = 3.1 spacings, max_dt {max_dt:g} s, rtol {rtol:g}"
                     f"{strain_text}, Krylov)", results[0].particles, results[0].steps, walls,
                     loops, float(np.median([r.cpu for r in results])), results[0].rms, None,
                     ratios))
    if have_pysph:
        fronts = pysph_runs.dam_break(scheme="wcsph", tf=END_TIME,
                                      output_dir=os.path.join(args.output, "pysph"))
        rows.append(("PySPH 1.0b2 WCSPH (dam_break_2d)", pysph[0]["particles"],
                     pysph[0]["steps"], None, pysph_walls,
                     float(np.median([timed["cpu_seconds"] for timed in pysph])),
                     fronts["front_rms_bulk"], fronts["front_rms"], []))
    lines = [f"Dam break, water column 1 m x 2 m, spacing 0.03 m, to t = {END_TIME} s, one core "
             f"each, {args.repeat} round(s) (medians; each round's in brackets):", "",
             "| code | fluid particles | steps | process wall s | run loop wall s | CPU s "
             "| run loop / PySPH's (each round) | front RMS vs Martin & Moyce (T <= 3), bulk "
             "front | the same, x.max() |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def each(values):
        return "-" if not values else \
            f"{np.median(values):.1f} ({', '.join(f'{v:.1f}' for v in values)})"

    for name, n, steps, walls, loops, cpu, bulk, extreme, ratios in rows:
        ratio = ", ".join(f"{r:.2f}" for r in ratios) if ratios else "-"
        lines.append(f"| {name} | {n} | {steps} | {each(walls)} | {each(loops)} | {cpu:.1f} | "
                     f"{ratio} | {'-' if bulk is None else f'{bulk:.3f}'} | "
                     f"{'-' if extreme is None else f'{extreme:.3f}'} |")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(args.output, "comparison.md"), "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
