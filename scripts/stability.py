#!/usr/bin/env python3
"""Stability of the hard cases (issue 10): run each scene of cases/hard/ on 2 ranks and judge it.

Each case runs into a fresh directory (`mpirun -n 2 --oversubscribe .venv/bin/fpm-petsc run
cases/hard/NAME.toml --output OUT/NAME --quiet`), after `fpm-petsc check`; a scene that check
refuses must be refused by run too (exit status 2, the same one line), and then that refusal is
its outcome. A run that fails is one failed check and nothing of an earlier run is scored. The
checks come from diagnostics.csv, summary.json and the snapshots; the report (a table per case:
the outcome, each check with its value and target, the fallbacks that fired, the smallest dt,
the steps and the wall time; the command and the machine) goes to docs/stability.md.

    .venv/bin/python scripts/stability.py [--cases NAME ...] [--fast] [--output out/stability]
                                          [--report docs/stability.md] [--no-run] [--report-only]
    .venv/bin/python scripts/stability.py --scene FILE [FILE ...] --output OUT [--ranks N]

With --cases only those run; the report judges them with the other cases' runs already in
the output folder. --no-run judges the runs there without running. Exit status 1 when a check
fails (0 with --report-only, which still runs the cases). With --scene the scenes of your own
run instead (each into OUT/<its file name>) and take the checks every hard case takes: the run
ends or the scene is refused up front by check and run alike, no NaN, no particle behind a wall,
the volume within 2%, the momenta where nothing outside acts, the energy never above its first
value (an inviscid scene's over the whole run: the script knows no impacts of yours); the
report goes to OUT/stability.md.
"""
import argparse
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time

import numpy as np

import fpm_petsc  # noqa: F401
from fpm_petsc.geometry import FLUID, body_id_starts, nearest_wall
from fpm_petsc.io.results import read_diagnostics, read_snapshot, snapshot_paths
from fpm_petsc.scene import load
from fpm_petsc.study.measures import equivalent_radius

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HARD = os.path.join(ROOT, "cases", "hard")
PROGRAM = os.path.join(os.path.dirname(sys.executable), "fpm-petsc")
RUN_RECORD = "stability_run.json"  # each case's record of its run, in its output folder
DIAGNOSIS = "## Diagnosis"  # the hand-written section of the report, kept from run to run

VOLUME, MOMENTUM, ANGULAR, ENERGY, INVISCID, SHARE = 0.02, 0.01, 0.02, 0.01, 0.01, 0.02
COLAGROSSI_CENTRE = -0.147343  # p / (rho omega^2 L^2) at the centre of the rotating square


def impulse_share(l, w, terms=20000):
    """The share of the kinetic energy a block of length l (along the impact) and width w loses
    when it hits a rigid free-slip wall (or its mirror image) at U, by pressure-impulse theory:
    (8 w / (pi^3 l)) sum_{n odd} tanh(n pi l / w) / n^3."""
    n = np.arange(1, 2 * terms, 2)
    return 8 * w / (math.pi ** 3 * l) * float(np.sum(np.tanh(n * math.pi * l / w) / n ** 3))


def colagrossi_pressure(x, y, side=1.0, omega=1.0, rho=1.0, terms=200):
    """The initial pressure of a square of side L in rigid rotation (centre at the origin), p = 0
    on its sides: p = rho sum_{m,n odd} -32 omega^2 / (m n pi^2 [(m pi / L)^2 + (n pi / L)^2])
    sin(m pi x' / L) sin(n pi y' / L), x' = x + L/2, y' = y + L/2 (Colagrossi 2005)."""
    m = np.arange(1, 2 * terms, 2, dtype=np.float64)
    k = m * math.pi / side
    sx = np.sin(np.outer(np.asarray(x) + side / 2, k))  # (points, m)
    sy = np.sin(np.outer(np.asarray(y) + side / 2, k))
    coefficient = -32 * omega ** 2 / (np.outer(m, m) * math.pi ** 2 * (k[:, None] ** 2
                                                                       + k[None, :] ** 2))
    return rho * np.einsum("pm,mn,pn->p", sx, coefficient, sy)


class Case:
    """What the script knows of a case beyond its scene: whether it is in the fast subset, its
    impacts (time windows in which an inviscid flow may lose energy), its own checks, and
    whether its first step is run alone too (output/first_step, for the rotating patch's
    initial pressure)."""

    def __init__(self, fast=False, impacts=None, checks=None, first_step=False):
        self.fast, self.impacts, self.checks = fast, impacts, checks
        self.first_step = first_step


def block_impact(gap, closing, share, fast=True):
    """An impact of blocks whose faces start `gap` apart (a block and a wall: the face's distance
    from the wall) and close at `closing` (in the fast subset where `fast`): the stencils
    couple them once they are h apart, they touch a spacing apart at t_c = (gap - dx) / closing,
    and the window closes as long after t_c as it opened before: [(gap - h) / closing,
    t_c + (h - dx) / closing]. The energy share lost is measured at the window's end."""

    def window(scene, d):
        dx, h = scene.particles["spacing"], scene.particles["smoothing_length"]
        t_c = (gap - dx) / closing
        return [(max(0.0, (gap - h) / closing), t_c + (h - dx) / closing)]

    return Case(fast=fast, impacts=window, checks=lambda *a: block_checks(share, window, *a))


def front_at_wall(x_wall):
    """The impact of a dam-break front on the far wall: from the first row whose x_max is
    within h + a spacing of it to the end of the run."""

    def window(scene, d):
        reach = scene.particles["smoothing_length"] + scene.particles["spacing"]
        hit = np.flatnonzero(d["x_max"] >= x_wall - reach)
        return [(float(d["time"][hit[0]]) if len(hit) else np.inf, np.inf)]

    return window


CASES = {  # the fast ones first, the costliest last
    "blocks_square": block_impact(0.3, 2.0, impulse_share(1.0, 1.0)),
    "blocks_long": block_impact(0.3, 2.0, impulse_share(2.0, 1.0)),
    "block_wall": block_impact(0.2, 1.0, impulse_share(1.0, 1.0)),
    "square_capillary": Case(fast=True),
    "cloud_displaced": Case(fast=True),
    "cloud_wedge": Case(fast=True),
    "cloud_filament": Case(fast=True),
    "rotating_patch": Case(checks=lambda *a: patch_checks(*a), first_step=True),
    "dam_h30": Case(), "dam_h20": Case(), "dam_h25": Case(), "dam_h35": Case(),
    "dam_lattice": Case(), "dam_jittered": Case(),
    "dam_inviscid": Case(impacts=front_at_wall(0.6)),
    "cloud_wall": Case(), "cloud_displaced_dam": Case(),
    "dam_water_h25": Case(), "dam_water_h25_every6": Case(), "dam_water_h31": Case(),
    "square_sigma10": Case(), "square_mu001": Case(), "square_mu001_h304": Case(),
    "collision_we500": Case(), "collision_b025": Case(), "collision_b050": Case(),
    "collision_b075": Case(), "collision_unequal": Case(), "collision_random": Case(),
    "blocks_square_fine": block_impact(0.3, 2.0, impulse_share(1.0, 1.0), fast=False),
    "cloud_wedge_fine": Case(),
    "dam_4x": Case(),
    "rotating_patch_fine": Case(checks=lambda *a: patch_checks(*a), first_step=True),
    "drop_rest": Case(checks=lambda *a: rest_checks(*a)),
    "block_wall_fine": block_impact(0.2, 1.0, impulse_share(1.0, 1.0), fast=False),
    "dam_16x": Case(),
    "collision_random_fine": Case(), "collision_we500_fine": Case(),
}


# --- running ---------------------------------------------------------------------------------

def _environment():
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")


def scene_path(name):
    """The scene file of a hard case."""
    return os.path.join(HARD, f"{name}.toml")


def _command(path, output, ranks, end_time=None, program=PROGRAM):
    command = [program, "run", path, "--output", output, "--quiet"]
    if end_time is not None:
        command += ["--end-time", repr(end_time)]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks), "--oversubscribe"] + command
    return command


def run_case(name, output, ranks, program=PROGRAM, scene_file=None):
    """`fpm-petsc check`, then the run, into a fresh `output` (an earlier run's files are
    removed first); a case with `first_step` (the rotating patches) also takes its first step
    alone (output/first_step). Writes output/stability_run.json: the statuses, stderr's last
    lines, the wall time. `scene_file`: a scene of the user's own (`--scene`), judged by the
    checks every case takes, instead of the hard case `name`."""
    path = scene_file or scene_path(name)
    shutil.rmtree(output, ignore_errors=True)
    os.makedirs(output)
    env = _environment()
    check = subprocess.run([program, "check", path], env=env, capture_output=True, text=True,
                           check=False)
    print(f"running {name} on {ranks} ranks ...", flush=True)
    start = time.perf_counter()
    run = subprocess.run(_command(path, output, ranks, program=program), env=env,
                         capture_output=True, text=True, check=False)
    record = {"check_status": check.returncode, "check_error": _last_line(check.stderr),
              "status": run.returncode, "error": _last_line(run.stderr),
              "elapsed": time.perf_counter() - start,
              "command": " ".join(_command(path, output, ranks)).replace(ROOT + os.sep, "")}
    if case_of(name, scene_file).first_step and run.returncode != 2:
        first = subprocess.run(_command(path, os.path.join(output, "first_step"), ranks, 1e-3,
                                        program), env=env, capture_output=True, text=True,
                               check=False)
        record["first_step_status"] = first.returncode
    with open(os.path.join(output, RUN_RECORD), "w") as f:
        json.dump(record, f, indent=1)
    return record


def _last_line(text):
    """The program's own last line of stderr (fpm-petsc's one-line errors start with
    "fpm-petsc:"; mpirun adds its banners after them), else the last non-empty line."""
    lines = [line for line in (text or "").splitlines() if line.strip()]
    own = [line for line in lines if line.startswith("fpm-petsc:")]
    return (own or lines or [""])[-1]


# --- judging ---------------------------------------------------------------------------------

def case_of(name, scene_file=None, impacts=None):
    """What the script knows of a case: the hard case's own, or for a scene of the user's own
    (`scene_file`) nothing beyond its scene and the impacts' time windows given ([(lo, hi), ...];
    none: an inviscid scene keeps its energy over the whole run): the checks every case takes."""
    if scene_file is None:
        return CASES[name]
    windows = [tuple(w) for w in impacts or []]
    return Case(impacts=lambda scene, d: windows)


def evaluate(name, directory, scene_file=None, impacts=None):
    """The case's results (the hard case `name`, or the user's `scene_file` with its `impacts`,
    case_of): the outcome and its checks (a list of (what, value, target, passed)), the
    fallbacks, steps, smallest dt and wall time; a run that failed is one failed check."""
    with open(os.path.join(directory, RUN_RECORD)) as f:
        record = json.load(f)
    result = {"record": record, "checks": [], "fallbacks": None, "summary": None}
    if record["check_status"] == 2 or record["status"] == 2:
        refused = record["check_status"] == record["status"] == 2 and \
            record["check_error"] == record["error"]
        result["outcome"] = f"refused: {record['error'] or record['check_error']}"
        result["checks"].append(("refused by check and by run alike", f"check "
                                 f"{record['check_status']}, run {record['status']}",
                                 "both 2, one line", refused))
        return result
    path = os.path.join(directory, "summary.json")
    if not os.path.exists(path):
        result["outcome"] = f"no summary.json (exit status {record['status']})"
        result["checks"].append(("run ends", f"status {record['status']}: {record['error']}",
                                 "completed", False))
        return result
    with open(path) as f:
        summary = json.load(f)
    case = case_of(name, scene_file, impacts)
    scene = load(scene_file or scene_path(name))
    d = read_diagnostics(directory)
    result.update(summary=summary, outcome=summary["end"], diagnostics=d,
                  fallbacks=fallbacks(d, summary))
    snaps = [read_snapshot(p) for p in snapshot_paths(directory)]
    result["checks"] = common_checks(scene, d, snaps, summary, record, case.impacts)
    if case.checks is not None:
        result["checks"] += case.checks(scene, d, snaps, summary, directory)
    result["onset"] = onset(scene, d, snaps, summary, result["checks"])
    return result


def _pct(x, sign=True):
    """x as a percentage, three decimals, or three digits when it is huge."""
    value = 100 * float(x)
    text = f"{value:+.3f}" if abs(value) < 1e4 else f"{value:+.3g}"
    return (text if sign else text.lstrip("+")) + "%"


def common_checks(scene, d, snaps, summary, record, impacts=None):
    """The checks every case takes (item 3 of issue 10): the run ends, no NaN, no particle
    through a wall, the volume, the momenta where nothing outside acts, the energy."""
    checks = [("run ends", summary["end"], "completed", summary["end"] == "completed"
               and record["status"] == 0)]
    finite = all(np.isfinite(d[k]).all() for k in d if k != "front_x") and all(
        np.isfinite(s[k]).all() for s in snaps for k in ("position", "velocity", "pressure")
        if k in s)
    checks.append(("no NaN or infinity (diagnostics, snapshots)", "none" if finite else "found",
                   "none", finite))
    if scene.walls:
        checks.append(_through_walls(scene, snaps))
    change = d["volume"] / d["volume"][0] - 1
    worst = int(np.argmax(np.abs(change)))
    checks.append(("volume change (largest)", f"{100 * change[worst]:+.2f}% at t = "
                   f"{d['time'][worst]:.4g}", f"< {100 * VOLUME:g}%",
                   abs(change[worst]) < VOLUME))
    if free_system(scene):
        checks += momentum_checks(scene, d, snaps)
    checks += energy_checks(scene, d, impacts)
    return checks


def free_system(scene):
    """No walls, inflow, outflow or gravity: the momenta must be kept."""
    return not scene.walls and not scene.boundaries and not any(scene.fluid["gravity"])


def _through_walls(scene, snaps):
    """Fluid particles on the wrong side of a wall's polyline (the side of its nearest segment),
    the most in one snapshot."""
    worst, when = 0, None
    for s in snaps:
        fluid = s["kind"] == FLUID
        behind, _, _ = nearest_wall(scene.walls, s["position"][fluid])
        count = int((behind > 0).sum())
        if count > worst:
            worst, when = count, s["time"]
    value = "0" if worst == 0 else f"{worst} (t = {when:.4g})"
    return (f"fluid particles behind a wall (most in one of {len(snaps)} snapshots)", value, "0",
            worst == 0)


def reference_momentum(scene, d, snaps):
    """P_ref: the largest momentum of one body at t = 0 (each particle rho V / N of the first
    row's volume), or, where that is zero (bodies at rest, a drop that oscillates), the momentum
    of half the fluid moving against the other half with the run's largest kinetic energy,
    sqrt(M K_max / 2)."""
    rho = scene.fluid["density"]
    mass = rho * d["volume"][0]
    largest = 0.0
    if snaps:
        s = snaps[0]
        fluid = s["kind"] == FLUID
        ids, v = s["id"][fluid], s["velocity"][fluid, :2]
        each = mass / max(fluid.sum(), 1)
        starts = body_id_starts(scene)
        for lo, hi in zip(starts[:-1], starts[1:]):
            mine = (ids >= lo) & (ids < hi)
            largest = max(largest, float(np.linalg.norm(each * v[mine].sum(axis=0))))
    return max(largest, math.sqrt(mass * float(np.max(d["kinetic_energy"])) / 2))


def momentum_checks(scene, d, snaps):
    """|P - P_0| <= 1% of P_ref and |L - L_0| <= 2% of L_ref, L_ref = max(|L_0|, P_ref R) with
    R = sqrt(V_0 / pi) the radius of a disk of the fluid's area."""
    p_ref = reference_momentum(scene, d, snaps)
    dp = np.hypot(d["momentum_x"] - d["momentum_x"][0], d["momentum_y"] - d["momentum_y"][0])
    k = int(np.argmax(dp))
    l0 = d["angular_momentum"][0]
    l_ref = max(abs(l0), p_ref * math.sqrt(d["volume"][0] / math.pi))
    dl = np.abs(d["angular_momentum"] - l0)
    j = int(np.argmax(dl))
    return [
        ("momentum change / P_ref", f"{_pct(dp[k] / p_ref, False)} at t = {d['time'][k]:.4g} "
         f"(P_ref {p_ref:.4g})", f"< {100 * MOMENTUM:g}%", dp[k] <= MOMENTUM * p_ref),
        ("angular momentum change / L_ref", f"{_pct(dl[j] / l_ref, False)} at t = "
         f"{d['time'][j]:.4g} (L_0 {l0:.4g}, L_ref {l_ref:.4g})", f"< {100 * ANGULAR:g}%",
         dl[j] <= ANGULAR * l_ref),
    ]


def energy_checks(scene, d, impacts=None):
    """E = K + U + S never above E_0 by more than 1% of E_0; nor E + D (D the dissipation
    integral of 2 mu D : D), since viscosity and impacts only take energy away; an inviscid flow
    keeps E within 1% of its value at the start of each stretch between `impacts` (a function
    of the scene and the rows: the impacts' time windows; None: no impact). E + W (W the
    kinetic energy the viscous steps took, viscous_work) is reported, not judged: the two
    measures of the viscous loss differ by 5-7% of E_0 in the hard cases, D 40% ahead of W in a
    merging collision, W ahead of D where the viscous normal stress works through the surface
    pressure (docs/design-notes.md, "The viscous step's own loss"). With surface tension the
    largest change of E + D from one row to the next is reported too: the flow moves energy
    between K and S = sigma L smoothly, but L, measured through the free-surface particles,
    jumps where their flags or normals change and where two surfaces meet (design-notes.md,
    "The merge distance")."""
    e, budget = d["total_energy"], d["total_energy"] + d["dissipated_energy"]
    e0 = e[0]
    volume = 100 * (d["volume"] / d["volume"][0] - 1)  # the masses are the measured volumes
    scale = abs(e0) if e0 != 0 else float(np.max(d["kinetic_energy"]))
    checks = []
    for label, series, judged in (("total energy E", e, True), ("E + dissipated", budget, True),
                                  ("E + viscous work", e + d["viscous_work"], False)):
        rise = series - series[0]
        k = int(np.argmax(rise))
        checks.append((f"{label}: largest rise / E_0", f"{_pct(rise[k] / scale)} at "
                       f"t = {d['time'][k]:.4g} (E_0 {e0:.4g}; volume then {volume[k]:+.2f}%)",
                       f"< {100 * ENERGY:g}%" if judged else "reported",
                       rise[k] <= ENERGY * scale or not judged))
    if scene.fluid["surface_tension"] > 0 and len(e) > 1:  # the surface measure's own noise
        jump = np.abs(np.diff(budget))
        k = int(np.argmax(jump))
        checks.append(("E + dissipated from row to row: largest change / E_0",
                       f"{_pct(jump[k] / scale, sign=False)} at t = {d['time'][k + 1]:.4g} "
                       f"(S {d['surface_energy'][k]:.4g} -> {d['surface_energy'][k + 1]:.4g})",
                       "reported", True))
    if scene.fluid["viscosity"] == 0:
        for lo, hi in stretches(d, impacts(scene, d) if impacts else []):
            inside = (d["time"] >= lo) & (d["time"] <= hi)
            if inside.sum() < 2:
                continue
            first = np.flatnonzero(inside)[0]
            change = (e[inside] - e[first]) / abs(e[first])
            k = int(np.argmax(np.abs(change)))
            at = np.flatnonzero(inside)[k]
            checks.append((f"inviscid: E kept for t in [{lo:.4g}, {min(hi, d['time'][-1]):.4g}]",
                           f"{_pct(change[k])} at t = {d['time'][at]:.4g} (volume then "
                           f"{volume[at] - volume[first]:+.2f}%)", f"within {100 * INVISCID:g}%",
                           abs(change[k]) <= INVISCID))
    return checks


def stretches(d, windows):
    """The time intervals between a case's impacts, windows [(lo, hi), ...] (the whole run
    without any)."""
    edges, start = [], float(d["time"][0])
    for lo, hi in sorted(windows):
        edges.append((start, lo))
        start = hi
    edges.append((start, np.inf))
    return [(lo, hi) for lo, hi in edges if hi > lo and lo <= d["time"][-1]]


def block_checks(share, window, scene, d, snaps, summary, directory):
    """The share of the kinetic energy the impact takes, 1 - K(window end) / K_0 (K_0 the
    first row's), against pressure-impulse theory within 0.02."""
    (lo, hi), = window(scene, d)
    after = np.flatnonzero(d["time"] >= hi)
    if not len(after):
        return [("impact over (t >= %.4g)" % hi, f"t = {d['time'][-1]:.4g}", "reached", False)]
    lost = 1 - d["kinetic_energy"][after[0]] / d["kinetic_energy"][0]
    return [(f"kinetic energy the impact takes (K at t = {d['time'][after[0]]:.4g} vs the first "
             "row's)", f"{lost:.4f} (theory {share:.4f})", f"+-{SHARE:g}",
             abs(lost - share) <= SHARE)]


def patch_checks(scene, d, snaps, summary, directory):
    """The first step's pressure (the run of one step, directory/first_step) against the
    series: the centre value (the particle nearest the centre) within 2% and the RMS error over
    the patch within 2% of the centre value."""
    first = snapshot_paths(os.path.join(directory, "first_step"))
    if not first:
        return [("first step's pressure", "no first-step run", "a snapshot", False)]
    s = read_snapshot(first[-1])
    fluid = s["kind"] == FLUID
    x, p = s["position"][fluid], s["pressure"][fluid]
    body = scene.bodies[0]
    omega, rho = body.angular_velocity, scene.fluid["density"]
    side = body.params["max"][0] - body.params["min"][0]
    centre = np.mean([body.params["min"], body.params["max"]], axis=0)
    # The first step turned the patch by omega dt: the series in the patch's own frame.
    angle = -omega * s["time"]
    r = x - centre
    xr = r[:, 0] * math.cos(angle) - r[:, 1] * math.sin(angle)
    yr = r[:, 0] * math.sin(angle) + r[:, 1] * math.cos(angle)
    exact = colagrossi_pressure(xr, yr, side, omega, rho)
    scale = rho * omega ** 2 * side ** 2
    k = int(np.argmin(np.hypot(xr, yr)))
    centre_value = p[k] / scale
    rms = float(np.sqrt(np.mean((p - exact) ** 2))) / abs(COLAGROSSI_CENTRE * scale)
    return [
        ("first step's pressure at the centre / (rho omega^2 L^2)",
         f"{centre_value:.6f} (series {exact[k] / scale:.6f}; -0.147343 at the centre itself)",
         "within 2%", abs(centre_value / COLAGROSSI_CENTRE - 1) < 0.02),
        ("first step's pressure: RMS error over the patch / |p_centre|", f"{100 * rms:.3f}%",
         "< 2%", rms < 0.02),
    ]


def rest_checks(scene, d, snaps, summary, directory):
    """A drop at rest: the mean pressure within 1% of sigma / R at every step (R from the
    scene's area: the measured volume counts the surface particles' skin), the spurious
    currents not growing (the largest speed of the last 1,000 steps below that of the first
    1,000), and the free-surface count steady (it changes on fewer than 1% of the steps, by at
    most 2 particles from its first value)."""
    sigma = scene.fluid["surface_tension"]
    radius = equivalent_radius(scene)
    dev = np.abs(d["mean_pressure"] / (sigma / radius) - 1)
    k = int(np.argmax(dev))
    drift = d["mean_pressure"][-1] - d["mean_pressure"][0]
    n = min(1000, len(d["time"]) // 2)
    early, late = float(np.max(d["max_speed"][:n])), float(np.max(d["max_speed"][-n:]))
    count = d["n_free_surface"]
    changes = int(np.sum(count[1:] != count[:-1]))
    spread = int(np.max(np.abs(count - count[0])))
    return [
        ("mean pressure / (sigma / R), largest deviation", f"{100 * dev[k]:.3f}% at t = "
         f"{d['time'][k]:.4g} (drift over the run {drift / (sigma / radius) * 100:+.3f}%)",
         "< 1%", dev[k] < 0.01),
        (f"spurious currents: max speed, last {n} steps vs first {n}", f"{late:.3g} vs "
         f"{early:.3g}", "not growing", late <= early),
        ("free-surface count: steps on which it changes, largest change",
         f"{changes} of {len(count)} steps, {spread} (first {int(count[0])})",
         "< 1% of steps, <= 2", changes < 0.01 * len(count) and spread <= 2),
    ]


def fallbacks(d, summary):
    """The fallbacks that fired, totals and the most in one step: linear-fallback stencil rows,
    thin-fluid Dirichlet rows, pressure rows that extrapolated, particles clamped at walls,
    holes filled, pairs merged; the filter's largest and mean share of sum |v|^2."""
    out = {}
    for column, label in (("fallback_rows", "fallback rows"), ("thin_rows", "thin rows"),
                          ("extrapolating_rows", "extrapolating rows"),
                          ("particles_clamped", "clamped"), ("particles_added", "filled"),
                          ("particles_removed", "merged")):
        if column in d:  # a run of the code before the column
            out[label] = (int(d[column].sum()), int(d[column].max()))
    out["filter"] = (float(d["filter_damping"].max()), float(d["filter_damping"].mean()))
    return out


def onset(scene, d, snaps, summary, checks):
    """Where a failure starts, for the report: the first row at which the volume, the energy,
    the momenta (in a free system) crossed their targets or the max speed doubled, and the signs
    around it (max speed, fallback rows,
    clamped, filled, merged, filter, pressure iterations, mean pressure; the fastest particle
    of the first snapshot after it). None when every check passed."""
    if all(ok for *_, ok in checks):
        return None
    t = d["time"]
    crossings = []
    change = np.abs(d["volume"] / d["volume"][0] - 1)
    e = d["total_energy"]
    scale = abs(e[0]) if e[0] != 0 else float(np.max(d["kinetic_energy"]))
    budget = e + d["dissipated_energy"]
    for label, series, limit in (
            ("volume change above 2%", change, VOLUME),
            ("E above E_0 by 1%", (e - e[0]) / scale, ENERGY),
            ("E + D above E_0 + D_0 by 1%", (budget - budget[0]) / scale, ENERGY),
            ("E + D above E_0 + D_0 by 0.1%", (budget - budget[0]) / scale, 0.1 * ENERGY)):
        above = np.flatnonzero(series > limit)
        if len(above):
            crossings.append((label, int(above[0])))
    if free_system(scene):
        p_ref = reference_momentum(scene, d, snaps)
        dp = np.hypot(d["momentum_x"] - d["momentum_x"][0], d["momentum_y"] - d["momentum_y"][0])
        l_ref = max(abs(d["angular_momentum"][0]), p_ref * math.sqrt(d["volume"][0] / math.pi))
        dl = np.abs(d["angular_momentum"] - d["angular_momentum"][0])
        for label, series in (("momentum change above 1% of P_ref", dp / (MOMENTUM * p_ref)),
                              ("angular momentum change above 2% of L_ref",
                               dl / (ANGULAR * l_ref))):
            above = np.flatnonzero(series > 1)
            if len(above):
                crossings.append((label, int(above[0])))
    speed = d["max_speed"]
    growth = np.flatnonzero(speed > 2 * np.maximum.accumulate(
        np.concatenate([[speed[0]], speed[:-1]])))
    growth = growth[growth >= max(10, len(t) // 20)]  # not the start of a flow from rest
    if len(growth):
        crossings.append(("max speed doubled in a step", int(growth[0])))
    rows = []
    for label, k in sorted(crossings, key=lambda c: c[1]):
        rows.append(dict(what=label, step=int(d["step"][k]), time=float(t[k]),
                         **_signs(d, k), fastest=_fastest_after(snaps, t[k])))
    return {"end": summary["end"], "rows": rows}


def _signs(d, k):
    """The row's indicators, with their median over the run for comparison."""
    out = {}
    for column in ("max_speed", "fallback_rows", "particles_clamped", "particles_added",
                   "particles_removed", "filter_damping", "pressure_iterations",
                   "mean_pressure", "dt"):
        out[column] = (float(d[column][k]), float(np.median(d[column])))
    return out


def _fastest_after(snaps, time):
    """'id at (x, y), speed s, p' of the fastest fluid particle in the first snapshot at or
    after `time` (the last one if none is)."""
    after = [s for s in snaps if s["time"] >= time - 1e-12] or snaps[-1:]
    if not after or "velocity" not in after[0]:
        return "-"
    s = after[0]
    fluid = np.flatnonzero(s["kind"] == FLUID)
    speed = np.linalg.norm(s["velocity"][fluid, :2], axis=1)
    k = fluid[int(np.argmax(speed))]
    x = s["position"][k]
    p = f", p {s['pressure'][k]:.3g}" if "pressure" in s else ""
    return (f"snapshot t = {s['time']:.4g}: particle {int(s['id'][k])} at ({x[0]:.4g}, "
            f"{x[1]:.4g}), speed {speed.max():.3g}{p}")


# --- the report ------------------------------------------------------------------------------

def machine():
    """The machine in one line: the CPU model, the cores, the load average, the system."""
    model = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f
                         if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{model}, {os.cpu_count()} cores, load average {load} (1, 5, 15 min) when the "
            f"report was written; {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}")


def case_table(name, r):
    """The markdown lines of one case."""
    rec = r["record"]
    lines = [f"### {name}", "", f"Outcome: **{r['outcome']}**", "",
             "| check | value | target | pass |", "| --- | --- | --- | --- |"]
    lines += [f"| {w} | {v} | {t} | {'yes' if ok else '**NO**'} |" for w, v, t, ok in
              r["checks"]]
    s = r["summary"]
    if s is not None:
        fb = r["fallbacks"]
        lines += ["", "| fallback | total | most in a step |", "| --- | --- | --- |"]
        lines += [f"| {k} | {v[0]} | {v[1]} |" for k, v in fb.items() if k != "filter"]
        lines.append(f"| filter (share of sum v^2) | mean {fb['filter'][1]:.2e} | "
                     f"{fb['filter'][0]:.2e} |")
        inv = s["invariants"]
        lines += ["", f"Steps {s['steps']}, t = {s['time']:.4g}, smallest dt "
                      f"{inv['smallest_dt']:.3g}, wall time {s['wall_seconds']:.1f} s "
                      f"({rec['elapsed']:.1f} s with the start), fluid particles "
                      f"{int(r['diagnostics']['n_fluid'][0])} -> {s['particles']['fluid']}."]
    if r.get("onset"):
        lines += ["", f"Where it starts (end: {r['onset']['end']}):", "",
                  "| first | step | t | max speed | fallback rows | clamped | filled | merged "
                  "| filter | p iterations | mean p | dt | fastest particle |",
                  "| --- " * 13 + "|"]
        for row in r["onset"]["rows"]:
            cells = [f"{row[c][0]:.3g} (median {row[c][1]:.3g})" for c in
                     ("max_speed", "fallback_rows", "particles_clamped", "particles_added",
                      "particles_removed", "filter_damping", "pressure_iterations",
                      "mean_pressure", "dt")]
            lines.append(f"| {row['what']} | {row['step']} | {row['time']:.4g} | "
                         + " | ".join(cells) + f" | {row['fastest']} |")
    lines += ["", f"`{rec['command']}`", ""]
    return lines


def report(results, args, command, started):
    """docs/stability.md: the summary table, a table per case, the command and the machine;
    the hand-written diagnosis of an earlier report is kept."""
    failed = [n for n, r in results.items() if not all(ok for *_, ok in r["checks"])]
    if args.scene:
        impacts = ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in args.impact or []) or "none"
        what = ["# Stability of your scenes", "",
                f"Written by `scripts/stability.py --scene`: each scene run on {args.ranks} "
                f"rank{'s' if args.ranks > 1 else ''} and judged by the checks every hard case "
                "takes; an inviscid scene's energy is held to 1% between the impacts given "
                f"with --impact (here: {impacts}). Command:"]
    else:
        what = ["# Stability of the hard cases", "",
                "Written by `scripts/stability.py` (`make stability`): every scene of "
                f"`cases/hard/` run on {args.ranks} ranks (Krylov pressure solver) and judged by "
                "the checks of issue 10. Each case file says what makes it hard and what is "
                "checked. Command:"]
    lines = what + ["",
             f"    {command}", "", f"Run {started}; machine: {machine()}.", "",
             f"{len(results) - len(failed)} of {len(results)} {'scenes' if args.scene else 'cases'}"
             " pass every check; failing: "
             f"{', '.join(failed) or 'none'}.", "", "## Summary", "",
             "| case | outcome | checks failed | steps | smallest dt | wall s |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, r in results.items():
        bad = [w for w, _, _, ok in r["checks"] if not ok]
        s = r["summary"]
        steps = s["steps"] if s else "-"
        dt = f"{s['invariants']['smallest_dt']:.3g}" if s else "-"
        wall = f"{s['wall_seconds']:.1f}" if s else f"{r['record']['elapsed']:.1f}"
        lines.append(f"| {name} | {r['outcome']} | {'; '.join(bad) or '-'} | {steps} | {dt} | "
                     f"{wall} |")
    lines += ["", "## The checks", "", CHECKS_TEXT, "", "## The cases", ""]
    for name, r in results.items():
        lines += case_table(name, r)
    kept = _kept_diagnosis(args.report)
    return "\n".join(lines + ([kept] if kept else [])) + "\n"


CHECKS_TEXT = """\
- **run ends**: `summary.json` says `completed` and the run exits with status 0; or the scene is
  refused up front by `fpm-petsc check` and by `run` alike (exit status 2, the same one line
  naming the limit it breaks).
- **no NaN**: every diagnostics column finite (but `front_x`), and the snapshots' positions,
  velocities and pressures.
- **behind a wall**: fluid particles on the wrong side (the side of the nearest segment) of a
  wall's polyline, in every snapshot.
- **volume**: the largest `|V / V_0 - 1|` of `diagnostics.csv` (the measured Delaunay volume
  with the surface particles' skin, docs/scenes.md) below 2%.
- **momentum** (no walls, inflow, outflow or gravity): the largest `|P - P_0|` below 1% of
  `P_ref`, the largest momentum of one body at t = 0 (or, where that is 0, `sqrt(M K_max / 2)`:
  half the fluid against the other half with the largest kinetic energy of the run); **angular
  momentum**: the largest `|L - L_0|` below 2% of `L_ref = max(|L_0|, P_ref R)`, `R = sqrt(V_0 /
  pi)`.
- **energy**: the total energy `E = K + U + S` (kinetic, potential with zero at y = 0, surface)
  never above `E_0` by more than 1% of `E_0`; the same for `E + D` with `D` the dissipated
  energy, the integral of `2 mu D : D` (viscosity and impacts only take energy away). `E + W`,
  with `W` the kinetic energy the viscous steps took (`viscous_work`), is reported, not judged:
  the two measures of the viscous loss differ by 5-7% of `E_0` in the hard cases, each way
  (design-notes.md, "The viscous step's own loss"). With surface tension the largest change
  of `E + D` from one row to the next is reported too: the flow trades `K` and `S` smoothly,
  but the surface's length, measured through its particles, jumps where their flags or normals
  change and where two surfaces meet (design-notes.md, "The merge distance"). An inviscid
  flow keeps `E` within 1% of its value at the start of each stretch between impacts (the
  blocks: the impact window of `block_impact`, from the time the faces are h apart to as long
  after the contact; the inviscid dam break: from the first row whose front is within h + a
  spacing of the far wall).
- **blocks**: the share of the kinetic energy the impact takes, `1 - K(window end) / K_0`,
  against pressure-impulse theory `(8 w / (pi^3 l)) sum_{n odd} tanh(n pi l / w) / n^3`
  (0.2704 for square blocks, 0.1357 for l = 2 w) within 0.02.
- **rotating patch**: the first step's pressure (a one-step run, `--end-time 1e-3`) against
  Colagrossi's series in the patch's frame: the particle nearest the centre within 2% of
  -0.147343 rho omega^2 L^2, the RMS error over the patch below 2% of it.
- **drop at rest**: the mean pressure within 1% of sigma / R at every step, the largest speed
  of the last 1,000 steps not above that of the first 1,000, the free-surface count changing on
  fewer than 1% of the steps and by at most 2.
- **fallbacks** (reported, not judged): stencil rows on the linear fallback, particles clamped
  at a wall (pushed back to a quarter spacing), holes filled, pairs merged (totals and the most
  in one step), the velocity filter's share of sum v^2 (mean and largest).
- **where it starts** (failed cases): the first row at which the volume, the energy (1% and
  0.1%), the momenta crossed their targets or the max speed doubled in a step, with that row's fallback
  counts against their medians and the fastest particle of the first snapshot after it."""


def _kept_diagnosis(path):
    """The hand-written diagnosis section of the report at `path`, if any."""
    if not os.path.exists(path):
        return ""
    with open(path) as f:
        text = f.read()
    at = text.find("\n" + DIAGNOSIS)
    return text[at + 1:].rstrip() if at >= 0 else ""


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="out/stability")
    parser.add_argument("--report", help="the report (docs/stability.md; with --scene, "
                        "OUTPUT/stability.md)")
    parser.add_argument("--cases", nargs="+", choices=list(CASES))
    parser.add_argument("--fast", action="store_true", help="only the fast cases")
    parser.add_argument("--scene", nargs="+", metavar="FILE",
                        help="scenes of your own instead of the hard cases, judged by the checks "
                        "every case takes; each runs into OUTPUT/<file name>")
    parser.add_argument("--impact", nargs=2, type=float, action="append", metavar=("FROM", "TO"),
                        help="with --scene: a time window in which an inviscid scene may lose "
                        "energy (repeat for more)")
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--no-run", action="store_true", help="judge the runs already in --output")
    parser.add_argument("--report-only", action="store_true", help="exit 0 even when a check fails")
    args = parser.parse_args(argv)
    if args.scene and (args.cases or args.fast):
        parser.error("--scene judges your scenes instead of the hard cases: not with --cases "
                     "or --fast")
    if args.impact and not args.scene:
        parser.error("--impact goes with --scene (the hard cases know their impacts)")
    if args.report is None:
        args.report = os.path.join(args.output, "stability.md") if args.scene else \
            os.path.join(ROOT, "docs", "stability.md")
    unlisted = sorted(set(f[:-5] for f in os.listdir(HARD) if f.endswith(".toml")) - set(CASES))
    if unlisted:
        parser.error(f"cases/hard/ has scenes the script does not know: {', '.join(unlisted)}")
    paths = {}  # the user's scenes by their file names
    for path in args.scene or []:
        name = os.path.splitext(os.path.basename(path))[0]
        if name in paths:
            parser.error(f"--scene: two scenes named {name} ({paths[name]}, {path})")
        if not os.path.isfile(path):
            parser.error(f"--scene: no such file: {path}")
        paths[name] = os.path.abspath(path)
    if args.scene:
        names = list(paths)
    elif args.cases:  # the report keeps the other cases' runs already in --output, judged again
        names = [n for n in CASES if n in args.cases or os.path.exists(
            os.path.join(args.output, n, RUN_RECORD))]
    else:
        names = [n for n in CASES if CASES[n].fast or not args.fast]
    started = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    results = {}
    for name in names:
        directory = os.path.join(args.output, name)
        if not args.no_run and (not args.cases or name in args.cases):
            run_case(name, directory, args.ranks, scene_file=paths.get(name))
        try:
            results[name] = evaluate(name, directory, paths.get(name), args.impact)
        except (OSError, ValueError, KeyError) as error:  # a failed check, never a lost suite
            results[name] = {"record": {"elapsed": 0.0, "command": "-"}, "summary": None,
                             "outcome": f"not judged ({error})", "fallbacks": None,
                             "checks": [("results readable", str(error), "yes", False)]}
        print(f"  {name}: {results[name]['outcome']}, "
              f"{sum(not ok for *_, ok in results[name]['checks'])} check(s) failed", flush=True)
    command = " ".join([".venv/bin/python scripts/stability.py"] + (argv if argv is not None
                                                                      else sys.argv[1:]))
    text = report(results, args, command, started)
    with open(args.report, "w") as f:
        f.write(text)
    failed = sum(not ok for r in results.values() for *_, ok in r["checks"])
    print(f"report: {args.report}; runs in {args.output}/; {failed} check(s) not met")
    return 1 if failed and not args.report_only else 0


if __name__ == "__main__":
    sys.exit(main())
