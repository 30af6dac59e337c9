#!/usr/bin/env python3
"""Validation against the paper's six cases (Tiwari & Kuhnert section 6; issue targets).

Runs each case in cases/ on 2 ranks (`mpirun -n 2 .venv/bin/fpm-petsc run ...`) with the chosen
pressure solver, checks its diagnostics and snapshots against the targets, and writes
validation.md with PNG figures (dam-break front against Martin & Moyce 1952, drop pressures
against sigma / R_eq, particle snapshots) into --output.

    .venv/bin/python scripts/validate.py --output out/validation [--solver local] [--cases dam_break]
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np

import fpm_petsc  # noqa: F401
from fpm_petsc.effects import PARTS
from fpm_petsc.io.results import read_diagnostics, read_snapshot, snapshot_paths
from fpm_petsc.plotting import plot_particles
from fpm_petsc.simulation import LOOP_STAGES
from fpm_petsc.study.measures import parabola_fit
from fpm_petsc.stepper import stage_order

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The project's shared reference data, or the copy kept beside this script.
DATA = next(d for d in (os.path.join(ROOT, "..", "shared", "data"),
                        os.path.join(ROOT, "scripts", "reference"))
            if os.path.exists(os.path.join(d, "martin_moyce_1952_front_n2.csv")))
CASES = ("dam_break", "drop_circle", "drop_octagon", "drop_square", "collision_head_on",
         "collision_off_centre", "channel_poiseuille")
G, A = 9.81, 0.1  # dam break: gravity, column width
STAGES = stage_order(PARTS) + list(LOOP_STAGES)  # the stages of any step, in order


PROGRAM = os.path.join(os.path.dirname(sys.executable), "fpm-petsc")


def run_case(name, solver, output, ranks, program=PROGRAM):
    """Run the case into a fresh `output` directory (an earlier run's files are removed first);
    returns the exit status."""
    shutil.rmtree(output, ignore_errors=True)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    command = [program, "run", os.path.join(ROOT, "cases", f"{name}.toml"), "--output", output,
               "--solver", solver, "--quiet"]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks), "--oversubscribe"] + command
    print(f"running {name} on {ranks} ranks ({solver}) ...", flush=True)
    return subprocess.run(command, env=env, check=False).returncode


def evaluate(name, directory, status=0):
    """The case's results: its checks against the targets (a run that exited with an error or
    left no summary is one failed check, and nothing else is scored), diagnostics, snapshots
    and summary."""
    path = os.path.join(directory, "summary.json")
    if status != 0 or not os.path.exists(path):
        end = "no summary.json"
        if os.path.exists(path):
            with open(path) as f:
                end = json.load(f).get("end", end)
        return {"checks": [("run exits with status 0", f"{status} ({end})", "0", False)],
                "diagnostics": None, "snapshots": [], "summary": None}
    with open(path) as f:
        summary = json.load(f)
    d, snaps = read_diagnostics(directory), snapshots(directory)
    return {"diagnostics": d, "snapshots": snaps, "summary": summary,
            "checks": check(name, d, snaps, summary)}


def snapshots(directory):
    return [read_snapshot(p) for p in snapshot_paths(directory)]


def _at(snaps, t):
    return min(snaps, key=lambda s: abs(s["time"] - t))


def _fluid(s):
    return s["position"][s["kind"] == 0], s


def roundness(s):
    """max / min distance of the free-surface particles from the fluid's centroid."""
    x = s["position"][s["kind"] == 0]
    surface = s["free_surface"][s["kind"] == 0].astype(bool)
    r = np.linalg.norm(x[surface] - x.mean(axis=0), axis=1)
    return float(r.max() / r.min())


def components(x, radius):
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(radius, output_type="ndarray")
    import scipy.sparse as sp

    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(x),) * 2)
    return connected_components(graph, directed=False)[0]


def check(name, d, snaps, summary):
    """(checks: list of (what, value, target, passed), extra figures data)."""
    checks = []

    def add(what, value, target, ok):
        checks.append((what, value, target, bool(ok)))

    finite = all(np.isfinite(d[k]).all() for k in d if k != "front_x")
    add("run ends", summary["end"], "completed", summary["end"] == "completed")
    add("no NaN or infinity", "yes" if finite else "no", "yes", finite)
    if not {"inflow", "outflow"} & set(summary["effects"]):  # an open channel's volume is not
        change = d["volume"] / d["volume"][0] - 1           # the fluid's: fluid passes through
        worst = int(np.argmax(np.abs(change)))
        add("largest volume change", f"{100 * change[worst]:+.2f}% (t = {d['time'][worst]:.3g})",
            "< 2%", abs(change[worst]) < 0.02)
    particles = summary.get("particles", {})
    add("particles added / removed", f"{particles.get('added', 0)} / "
        f"{particles.get('removed', 0)}", "-", True)
    if name == "dam_break":
        ref = np.loadtxt(os.path.join(DATA, "martin_moyce_1952_front_n2.csv"), delimiter=",",
                         comments="#", skiprows=3)
        T = d["time"] * math.sqrt(2 * G / A)
        ref = ref[ref[:, 0] <= 3.0]
        Z = np.interp(ref[:, 0], T, d["front_x"] / A)
        rms = float(np.sqrt(np.mean((Z - ref[:, 1]) ** 2)))
        add("front RMS vs Martin & Moyce (T <= 3)", f"{rms:.3f}", "<= 0.15", rms <= 0.15)
        add("reaches T = 3.5", f"T = {T[-1]:.2f}", ">= 3.5", T[-1] >= 3.5 - 1e-6)
        t3 = np.interp(3.0, T, d["wall_seconds"])
        add("wall time to T = 3", f"{t3:.1f} s", "< 30 s", t3 < 30)
    elif name == "drop_circle":
        window = (d["time"] >= 0.002) & (d["time"] <= 1.0)
        worst = float(np.abs(d["mean_pressure"][window] - 1.0).max())
        add("mean pressure vs sigma/R = 1, t in [0.002, 1]", f"max dev {100 * worst:.3f}%",
            "< 1%", worst < 0.01)
        peak, last = d["max_speed"].max(), d["max_speed"][-1]
        add("spurious currents: largest max speed", f"{peak:.2e}", "< 0.05", peak < 0.05)
        add("max speed at t = 1", f"{last:.2e}", "< 1e-3 (decaying)", last < 1e-3)
    elif name in ("drop_octagon", "drop_square"):
        expected = 1 / math.sqrt(2 * math.sqrt(2) / math.pi) if name == "drop_octagon" else 1.7725
        p = d["mean_pressure"][-1]
        add("mean pressure at t = 5 vs sigma/R_eq", f"{p:.4f} ({expected:.4f})", "within 2%",
            abs(p / expected - 1) < 0.02)
        limit = 1e-3 if name == "drop_octagon" else 5e-3
        add("max speed at t = 5", f"{d['max_speed'][-1]:.2e}", f"< {limit:g}",
            d["max_speed"][-1] < limit)
        if name == "drop_octagon" and snaps:
            ratio = roundness(snaps[-1])
            add("outline max/min radius at t = 5", f"{ratio:.4f}", "< 1.05", ratio < 1.05)
        if wall := summary.get("wall_seconds"):
            add("wall time to t = 5", f"{wall:.1f} s", "< 60 s", wall < 60)
    elif name == "collision_head_on":
        if snaps:
            s3 = _at(snaps, 3.0)
            x3 = s3["position"][s3["kind"] == 0]
            n = components(x3, 0.31)
            add("connected drops at t = 3", n, "1", n == 1)
        expected = 1 / math.sqrt(2)
        p = d["mean_pressure"][-1]
        add("mean pressure at t = 5 vs sigma/R_eq", f"{p:.4f} ({expected:.4f})", "within 3%",
            abs(p / expected - 1) < 0.03)
        drop_momentum = 4.0 * d["volume"][0] / 2  # rho = 1, speed 4
        drift = float(np.abs(np.hypot(d["momentum_x"], d["momentum_y"])).max()) / drop_momentum
        add("total momentum / one drop's", f"{100 * drift:.2f}%", "< 1%", drift < 0.01)
    elif name == "collision_off_centre":
        L0, L5 = d["angular_momentum"][0], d["angular_momentum"][-1]
        add("angular momentum at t = 5 / initial", f"{L5 / L0:.3f}", "within 10%",
            abs(L5 / L0 - 1) < 0.1)
    elif name == "channel_poiseuille":
        checks += channel_checks(d, snaps)
    return checks


def parabola_amplitude(snap, lo, hi, height=1.0):
    """a of the least-squares fit u = a y (H - y) to the fluid particles with lo < x < hi."""
    return parabola_fit(snap, lo, hi, 0.0, height)[0]


def channel_checks(d, snaps, steady=0.75, spacing=0.1, speed=1.0):
    """Plane Poiseuille flow in cases/channel_poiseuille.toml (H = 1, L = 3, inflow U = 1)."""
    inflow = speed * (1.0 - spacing)  # its rows lie a spacing apart, from a spacing off a wall
    late = d["time"] >= steady
    if late.sum() < 2:
        return [("steady window t >= 0.75 reached", "no", "yes", False)]
    entered = np.polyfit(d["time"][late], np.cumsum(d["particles_entered"])[late], 1)[0]
    left = np.polyfit(d["time"][late], np.cumsum(d["particles_left"])[late], 1)[0]
    snaps = [s for s in snaps if s["time"] >= steady]
    amplitude = np.array([parabola_amplitude(s, 1.0, 2.0) for s in snaps]) / (6 * inflow)
    carried = np.mean([parabola_amplitude(s, 2.4, 2.9) / 6 for s in snaps])
    n = d["n_fluid"]
    return [
        ("inflow rate (particles entering x spacing^2)", f"{entered * spacing ** 2:.4f} "
         f"({inflow:.4f})", "within 2%", abs(entered * spacing ** 2 / inflow - 1) < 0.02),
        ("outflow rate (particles leaving), t >= 0.75", f"{left * spacing ** 2:.4f}", "within 2%",
         abs(left / entered - 1) < 0.02),
        ("flux of the profile at x = 2.4-2.9 / inflow", f"{carried / inflow:.4f}", "within 2%",
         abs(carried / inflow - 1) < 0.02),
        ("parabola amplitude at x = 1-2 / Poiseuille's", f"{amplitude.min():.4f} - "
         f"{amplitude.max():.4f}", "within 3%", np.abs(amplitude - 1).max() < 0.03),
        ("fluid particles (min - max) / initial", f"{n.min() / n[0]:.3f} - {n.max() / n[0]:.3f}",
         "bounded", n.max() < 1.1 * n[0] and n.min() > 0.9 * n[0]),
    ]


def figures(results, output):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    results = {name: r for name, r in results.items() if r["summary"]}  # the runs that ran
    if "dam_break" in results:
        d = results["dam_break"]["diagnostics"]
        ref = np.loadtxt(os.path.join(DATA, "martin_moyce_1952_front_n2.csv"), delimiter=",",
                         comments="#", skiprows=3)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        T = d["time"] * math.sqrt(2 * G / A)
        ax.plot(T, d["front_x"] / A, label="fpm-petsc (bulk front)")
        ax.plot(T, d["x_max"] / A, ":", label="fpm-petsc (raw x_max)")
        ax.plot(ref[:, 0], ref[:, 1], "ko", label="Martin & Moyce (1952)")
        ax.set_xlabel("T = t sqrt(2g/a)")
        ax.set_ylabel("Z = x / a")
        ax.set_xlim(0, 3.6)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths["dam_break_front"] = _save(fig, output, "dam_break_front.png")
    drops = [n for n in ("drop_circle", "drop_octagon", "drop_square", "collision_head_on")
             if n in results]
    if drops:
        expected = {"drop_circle": 1.0, "drop_octagon": 1 / math.sqrt(2 * math.sqrt(2) / math.pi),
                    "drop_square": 1.7725, "collision_head_on": 1 / math.sqrt(2)}
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for n in drops:
            d = results[n]["diagnostics"]
            line, = ax.plot(d["time"], d["mean_pressure"] / expected[n], label=n)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_ylim(0.8, 1.2)
        ax.set_xlabel("t")
        ax.set_ylabel("mean pressure / (sigma / R_eq)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths["drop_pressure"] = _save(fig, output, "drop_pressure.png")
    for n, r in results.items():
        snaps = r["snapshots"]
        if snaps:
            picks = [snaps[int(k)] for k in np.linspace(0, len(snaps) - 1, 4)]
            plot_particles(picks, "pressure", os.path.join(output, f"{n}_particles.png"), n)
            paths[f"{n}_particles"] = f"{n}_particles.png"
    return paths


def _save(fig, output, name):
    import matplotlib.pyplot as plt

    path = os.path.join(output, name)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return name


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/validation")
    parser.add_argument("--solver", choices=("krylov", "local"), default="krylov")
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--no-run", action="store_true", help="check existing results only")
    parser.add_argument("--report-only", action="store_true",
                        help="exit 0 even when a check fails (the demonstration)")
    args = parser.parse_args()
    os.makedirs(args.output, exist_ok=True)
    results = {}
    for name in args.cases:
        directory = os.path.join(args.output, name)
        status = 0 if args.no_run else run_case(name, args.solver, directory, args.ranks)
        results[name] = evaluate(name, directory, status)
    solvers = sorted({r["summary"]["solver"]["name"] for r in results.values() if r["summary"]})
    paths = figures(results, args.output)
    lines = [f"# Validation ({', '.join(solvers) or 'no'} pressure solver, {args.ranks} ranks)",
             "",
             "| case | check | value | target | pass |", "| --- | --- | --- | --- | --- |"]
    for name, r in results.items():
        for what, value, target, ok in r["checks"]:
            lines.append(f"| {name} | {what} | {value} | {target} | {'yes' if ok else 'NO'} |")
    lines += ["", "Wall seconds per stage (slowest rank):", "",
              "| case | steps | wall s | " + " | ".join(
                  STAGES) + " |", "| --- " * (3 + len(STAGES)) + "|"]
    for name, r in results.items():
        s = r["summary"]
        if s is None:
            continue
        stages = s["stages"]
        lines.append(f"| {name} | {s['steps']} | {s['wall_seconds']:.1f} | " + " | ".join(
            f"{stages[k]:.2f}" if k in stages else "-" for k in STAGES) + " |")
    lines += [""] + [f"![{k}]({v})" for k, v in paths.items()]
    with open(os.path.join(args.output, "validation.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines[:4 + sum(len(r["checks"]) for r in results.values())]))
    print(f"\nvalidation report: {os.path.join(args.output, 'validation.md')}; figures and the "
          f"runs (diagnostics.csv, summary.json, snapshots/) in {args.output}/")
    failed = sum(not ok for r in results.values() for *_, ok in r["checks"])
    if failed:
        print(f"{failed} check(s) not met")
    return 1 if failed and not args.report_only else 0


if __name__ == "__main__":
    sys.exit(main())
