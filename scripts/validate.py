#!/usr/bin/env python3
"""Validation against the paper's six cases (Tiwari & Kuhnert section 6; issue targets), the
Taylor-Green vortex and Monaghan's elliptical drop.

Runs each case in cases/ on 2 ranks (`mpirun -n 2 .venv/bin/fpm-petsc run ...`) with the chosen
pressure solver, checks its diagnostics and snapshots against the targets, and writes
validation.md with PNG figures (dam-break front against Martin & Moyce 1952, drop pressures
against sigma / R_eq, the vortex's decay, the drop's semi-axis, particle snapshots) into
--output. The Taylor-Green vortex also runs at 25 and 100 particles across (--across) for the
observed order of its error.

    .venv/bin/python scripts/validate.py --output out/validation [--solver local] [--cases dam_break]
    .venv/bin/python scripts/validate.py --cases taylor_green elliptical_drop --ranks 1
"""
import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np

import fpm_petsc  # noqa: F401
from fpm_petsc.effects import PARTS
from fpm_petsc.io.results import read_diagnostics, read_snapshot, snapshot_paths
from fpm_petsc.plotting import plot_particles
from fpm_petsc.simulation import LOOP_STAGES
from fpm_petsc.study.measures import parabola_fit, taylor_green_error, taylor_green_velocity
from fpm_petsc.stepper import stage_order

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The project's shared reference data, or the copy kept beside this script.
DATA = next(d for d in (os.path.join(ROOT, "..", "shared", "data"),
                        os.path.join(ROOT, "scripts", "reference"))
            if os.path.exists(os.path.join(d, "martin_moyce_1952_front_n2.csv")))
CASES = ("dam_break", "drop_circle", "drop_octagon", "drop_square", "collision_head_on",
         "collision_off_centre", "channel_poiseuille", "taylor_green", "elliptical_drop")
G, A = 9.81, 0.1  # dam break: gravity, column width
STAGES = stage_order(PARTS) + list(LOOP_STAGES)  # the stages of any step, in order


RE = 100.0  # the Taylor-Green vortex's Reynolds number U L / nu
TGV_ACROSS = (25, 50, 100)  # particles across its box; 50 is cases/taylor_green.toml itself
TGV_H = 3.1  # its smoothing length in spacings
DROP_TIMES = (0.002, 0.004, 0.006, 0.0076)  # Monaghan's semi-axis b at these times


PROGRAM = os.path.join(os.path.dirname(sys.executable), "fpm-petsc")


def scene_path(name, output):
    """The scene file of a case; for taylor_green_N (N particles across, e.g. taylor_green_25)
    the vortex's scene with spacing 1 / N and h = 3.1 / N, written beside the run's output."""
    match = re.fullmatch(r"taylor_green_(\d+)", name)
    path = os.path.join(ROOT, "cases", f"{(name if not match else 'taylor_green')}.toml")
    if not match:
        return path
    n = int(match.group(1))
    with open(path) as f:
        text = f.read()
    text = re.sub(r"(?m)^spacing = \S+", f"spacing = {1.0 / n!r}", text)
    text = re.sub(r"(?m)^smoothing_length = \S+", f"smoothing_length = {TGV_H / n!r}", text)
    text = re.sub(r'(?m)^name = "taylor_green"', f'name = "{name}"', text)
    variant = output.rstrip("/") + ".toml"
    os.makedirs(os.path.dirname(variant) or ".", exist_ok=True)
    with open(variant, "w") as f:
        f.write(text)
    return variant


def run_case(name, solver, output, ranks, program=PROGRAM):
    """Run the case into a fresh `output` directory (an earlier run's files are removed first);
    returns the exit status."""
    shutil.rmtree(output, ignore_errors=True)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    command = [program, "run", scene_path(name, output), "--output", output,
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
    elif name.startswith("taylor_green"):
        checks += taylor_green_checks(name, snaps, summary)
    elif name == "elliptical_drop":
        checks += elliptical_drop_checks(d, snaps)
    return checks


def taylor_green_mode(x):
    """The vortex's velocity at t = 0 for U = 1: (-cos 2 pi x sin 2 pi y, sin 2 pi x cos 2 pi y);
    at time t it is this times exp(-8 pi^2 t / Re)."""
    return taylor_green_velocity(x, 0.0, 0.0, 1.0, 1.0)


def taylor_green_errors(snap):
    """(relative L1 velocity error, relative L1 speed error, amplitude) of a snapshot against
    the exact vortex v_e at the particles: sum_i |v_i - v_e(x_i)| / sum_i |v_e(x_i)| with |.|
    the Euclidean norm of the vector difference (the error we check), the same with the
    difference of the speeds | |v_i| - |v_e(x_i)| | (PySPH's taylor_green example compares
    speed magnitudes), and the least-squares amplitude sum v . m / sum m . m of the mode m."""
    fluid = snap["kind"] == 0
    x, v = snap["position"][fluid], snap["velocity"][fluid, :2]
    vector, exact = taylor_green_error(x, v, snap["time"], 1.0 / RE, 1.0, 1.0)
    speed = np.linalg.norm(exact, axis=1)
    magnitude = np.abs(np.linalg.norm(v, axis=1) - speed).sum() / speed.sum()
    mode = taylor_green_mode(x)
    return vector, float(magnitude), float((v * mode).sum() / (mode * mode).sum())


def taylor_green_decay(snaps):
    """The decay rate -d ln(amplitude) / dt, least squares over the snapshots."""
    t = np.array([s["time"] for s in snaps])
    amplitude = np.array([taylor_green_errors(s)[2] for s in snaps])
    return float(-np.polyfit(t, np.log(amplitude), 1)[0])


def taylor_green_checks(name, snaps, summary):
    """At t = 2: the relative L1 velocity error (target 0.5% at 50 across), the speeds' error,
    the decay rate against 8 pi^2 / Re, the wall time (15 s on one rank at 50 across)."""
    if not snaps:
        return [("snapshots", "none", "some", False)]
    across = int(name.rsplit("_", 1)[1]) if name != "taylor_green" else 50
    vector, magnitude, _ = taylor_green_errors(snaps[-1])
    rate, exact = taylor_green_decay(snaps), 8 * math.pi ** 2 / RE
    main = across == 50
    wall, ranks = summary["wall_seconds"], summary["ranks"]
    return [
        (f"relative L1 velocity error at t = {snaps[-1]['time']:.3g} ({across} across)",
         f"{100 * vector:.3f}%", "<= 0.5%" if main else "-", vector <= 0.005 or not main),
        ("relative L1 speed error (PySPH's measure)", f"{100 * magnitude:.3f}%", "-", True),
        ("decay rate / 8 pi^2 / Re", f"{rate:.4f} / {exact:.4f} ({100 * (rate / exact - 1):+.2f}%)",
         "-", True),
        (f"wall time ({ranks} rank{'s' if ranks > 1 else ''})", f"{wall:.1f} s",
         "<= 15 s" if main and ranks == 1 else "-", wall <= 15 or not (main and ranks == 1)),
    ]


def taylor_green_order(results):
    """The observed order of the L1 velocity error over the resolutions that ran: the slope of
    log error against log spacing (target 1.8 from 25 to 100 across)."""
    runs = {50 if n == "taylor_green" else int(n.rsplit("_", 1)[1]): r for n, r in results.items()
            if n.startswith("taylor_green") and r["snapshots"]}
    if len(runs) < 2:
        return []
    across = sorted(runs)
    errors = [taylor_green_errors(runs[n]["snapshots"][-1])[0] for n in across]
    order = -float(np.polyfit(np.log(across), np.log(errors), 1)[0])  # spacing = 1 / across
    complete = across[0] <= 25 and across[-1] >= 100
    return [("observed order, L1 velocity error at " + ", ".join(map(str, across)) + " across",
             f"{order:.2f} (" + ", ".join(f"{100 * e:.3f}%" for e in errors) + ")",
             ">= 1.8" if complete else "-", order >= 1.8 or not complete)]


def drop_semi_axis(times):
    """Monaghan's b(t) = 1 / a(t): dA/dt = A^2 (a^4 - 1) / (a^4 + 1), da/dt = -a A, A(0) = 100,
    a(0) = 1."""
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, y: [y[0] ** 2 * (y[1] ** 4 - 1) / (y[1] ** 4 + 1), -y[1] * y[0]],
                    (0.0, max(times)), [100.0, 1.0], rtol=1e-12, atol=1e-12, dense_output=True)
    return 1.0 / sol.sol(np.asarray(times))[1]


def elliptical_drop_checks(d, snaps):
    """The semi-axis b(t) = y_max(t) / y_max(0) (the linear map stretches every y by b; the
    top particle lies within 1e-4 of the axis) against the ODE at the four times (target 0.5%
    at t = 0.0076), and the kinetic energy's largest change over the run (target 1%)."""
    if not snaps:
        return [("snapshots", "none", "some", False)]
    first = snaps[0]
    top = first["position"][first["kind"] == 0, 1].max()
    b = np.interp(DROP_TIMES, d["time"], d["y_max"]) / top
    exact = drop_semi_axis(DROP_TIMES)
    checks = []
    for t, value, ode in zip(DROP_TIMES, b, exact):
        last = t == DROP_TIMES[-1]
        error = value / ode - 1
        checks.append((f"semi-axis b at t = {t:g} vs the ODE", f"{value:.4f} ({ode:.4f}, "
                       f"{100 * error:+.2f}%)", "within 0.5%" if last else "-",
                       abs(error) <= 0.005 or not last))
    energy = d["kinetic_energy"] / d["kinetic_energy"][0] - 1
    worst = int(np.argmax(np.abs(energy)))
    checks.append(("kinetic energy: largest change", f"{100 * energy[worst]:+.2f}% (t = "
                   f"{d['time'][worst]:.3g})", "within 1%", abs(energy[worst]) <= 0.01))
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
    vortices = [n for n in results if n.startswith("taylor_green")]
    if vortices:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for n in sorted(vortices, key=lambda n: 50 if n == "taylor_green" else int(n[13:])):
            t = np.array([s["time"] for s in results[n]["snapshots"]])
            a = [taylor_green_errors(s)[2] for s in results[n]["snapshots"]]
            ax.semilogy(t, a, "o-", ms=3, label=n if n != "taylor_green" else "taylor_green (50)")
        t = np.linspace(0, 2, 50)
        ax.semilogy(t, np.exp(-8 * np.pi ** 2 * t / RE), "k-", lw=0.8, label="exp(-8 pi^2 t / Re)")
        ax.set_xlabel("t")
        ax.set_ylabel("amplitude of the vortex")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths["taylor_green_decay"] = _save(fig, output, "taylor_green_decay.png")
    if "elliptical_drop" in results:
        d = results["elliptical_drop"]["diagnostics"]
        first = results["elliptical_drop"]["snapshots"][0]
        top = first["position"][first["kind"] == 0, 1].max()
        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.plot(d["time"], d["y_max"] / top, label="fpm-petsc: y_max(t) / y_max(0)")
        t = np.linspace(1e-6, d["time"][-1], 100)
        ax.plot(t, drop_semi_axis(t), "k--", lw=0.8, label="Monaghan's ODE")
        ax.plot(DROP_TIMES, drop_semi_axis(DROP_TIMES), "ko")
        ax.set_xlabel("t")
        ax.set_ylabel("semi-axis b")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        paths["elliptical_drop_axis"] = _save(fig, output, "elliptical_drop_axis.png")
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
    parser.add_argument("--across", type=int, nargs="+", default=list(TGV_ACROSS),
                        help="particles across the Taylor-Green box (its order of accuracy)")
    parser.add_argument("--no-run", action="store_true", help="check existing results only")
    parser.add_argument("--report-only", action="store_true",
                        help="exit 0 even when a check fails (the demonstration)")
    args = parser.parse_args()
    os.makedirs(args.output, exist_ok=True)
    results = {}
    names = [v for name in args.cases for v in ([name] if name != "taylor_green" else
             [f"taylor_green_{n}" if n != 50 else name for n in sorted(args.across)])]
    for name in names:
        directory = os.path.join(args.output, name)
        status = 0 if args.no_run else run_case(name, args.solver, directory, args.ranks)
        results[name] = evaluate(name, directory, status)
    if "taylor_green" in results:
        results["taylor_green"]["checks"] += taylor_green_order(results)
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
