"""The compiled kernels alone: microseconds a row (best of --repeat) on a jittered lattice of N
points in the unit square (each point moved by up to --jitter spacings), h = 3 spacings, the
dam break's alpha; one core, no MPI.

    .venv/bin/python scripts/bench_kernels.py --points 1e5

Rows: the neighbour search within h, the weights, the derivative rows (exact min_eig, and
capped at the fallback threshold 2e-4 as the step asks), the Poisson rows, the quality rows,
the free-surface test of every point, and the volume's triangles: the Delaunay stars (on the
neighbours within h = 3 spacings, twice their 1.5 spacings) against scipy's (Qhull's)
triangulation of every point.
"""
import argparse
import time

import numpy as np
from scipy.spatial import Delaunay

from fpm_petsc.kernels import get as kernels

ALPHA, CAP, H_SPACINGS = 6.25, 2e-4, 3.0


def best_us(call, repeat, rows):
    """The fastest of `repeat` calls in microseconds a row, and the call's result."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = call()
        times.append(time.perf_counter() - start)
    return 1e6 * min(times) / rows, result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=float, default=1e5)
    parser.add_argument("--jitter", type=float, default=0.2)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    k = kernels("compiled")
    side = int(round(np.sqrt(args.points)))
    spacing = 1.0 / side
    lattice = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    rng = np.random.default_rng(args.seed)
    x = (lattice + rng.uniform(-args.jitter, args.jitter, lattice.shape)) * spacing
    n, h = len(x), H_SPACINGS * spacing
    rows = {}
    rows["neighbours within h"], (ptr, idx) = best_us(lambda: k.neighbours(x, n, h),
                                                      args.repeat, n)
    rows["weights"], w = best_us(lambda: k.neighbour_weights(x, ptr, idx, n, h, ALPHA),
                                 args.repeat, n)
    for name, cap in (("derivative rows, exact min_eig", np.inf),
                      (f"derivative rows, min_eig capped at {CAP:g}", CAP)):
        rows[name], _ = best_us(lambda: k.wls_derivatives(x, ptr, idx, n, h, ALPHA, 1e-7,
                                                          weights=w, eig_cap=cap),
                                args.repeat, n)
    normal, kind = np.zeros_like(x), np.zeros(n, np.int8)
    rows["Poisson rows"], _ = best_us(lambda: k.wls_poisson(x, ptr, idx, n, h, ALPHA, normal,
                                                            kind, weights=w), args.repeat, n)
    rows["quality rows, exact"], _ = best_us(lambda: k.wls_quality(x, ptr, idx, n, h, ALPHA,
                                                                   weights=w), args.repeat, n)
    rows["free-surface test"], _ = best_us(
        lambda: k.free_surface(x, np.arange(n), ptr, idx, np.zeros(n, np.int8), normal, h),
        args.repeat, n)
    radius = 1.5 * spacing  # the stars need the neighbours within 2 radius: those within h
    rows["Delaunay stars (circumradius <= 1.5 spacings)"], _ = best_us(
        lambda: k.delaunay_stars(x, ptr, idx, n, n, radius, radius), args.repeat, n)
    rows["Qhull's triangulation of every point"], _ = best_us(lambda: Delaunay(x).simplices,
                                                              args.repeat, n)
    print(f"{n} points (a {side} x {side} lattice, jitter {args.jitter} spacings), h = "
          f"{H_SPACINGS:g} spacings, {int(np.diff(ptr).mean())} neighbours a row on average; "
          f"best of {args.repeat}\n")
    print("| kernel | us a row |\n| --- | --- |")
    for name, us in rows.items():
        print(f"| {name} | {us:.3f} |")


if __name__ == "__main__":
    main()
