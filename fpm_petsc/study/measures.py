"""The error measures of a study: each computes one number from a run's own outputs
(diagnostics.csv, snapshots, summary.json) and the run's settings, against a known answer.

A measure is registered by name with its options (declared once, like scene fields), a check
that a variant suits it (`needs(settings, options)`: None, or what is missing) and the function
`compute(run, options) -> Result`. Every error is relative (dimensionless) unless said.
"""
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from ..diagnostics import COLUMNS
from ..geometry import FLUID
from ..io.results import read_diagnostics, read_snapshot, snapshot_paths
from ..scene import Field

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# The project's shared reference data, or the copy kept in the checkout (as scripts/validate.py).
REFERENCE_DIRS = (os.path.join(_ROOT, "..", "shared", "data"),
                  os.path.join(_ROOT, "scripts", "reference"))
MARTIN_MOYCE = "martin_moyce_1952_front_n2.csv"
OSCILLATION_FLOOR = 0.1  # zero crossings count while the swing exceeds this share of the first


class MeasureError(ValueError):
    """A run whose outputs do not give the error: what is missing, in one line."""


@dataclass(frozen=True)
class Run:
    """A variant's outputs: its directory and its settings (a Scene, or the manufactured
    problem's sections); `reference` is the Run compared against (measure `self` only)."""

    directory: str
    settings: object
    reference: object = None


@dataclass(frozen=True)
class Result:
    """A measured error and a line saying what it compared."""

    error: float
    detail: str


@dataclass(frozen=True)
class Measure:
    """An error measure: compute(run, options) -> Result, needs(settings, options) -> None or
    what the variant lacks, its options (scene-style Fields) and a one-line description."""

    name: str
    compute: object
    needs: object
    options: tuple = ()
    help: str = ""
    target: str = "scene"  # "scene" or "problem": what the variants are


# -- geometry and physics of a scene ------------------------------------------------------------

def body_area(body):
    """The area of one [[body]] (the shoelace formula for the polygonal ones)."""
    if body.shape == "disk":
        return math.pi * body.params["radius"] ** 2
    v = body.polygon()
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def equivalent_radius(scene):
    """R_eq = sqrt(A / pi), A the fluid's area (all bodies): the circle it settles to."""
    return math.sqrt(sum(body_area(b) for b in scene.bodies) / math.pi)


def laplace_pressure(scene):
    """p0 + sigma / R_eq: the pressure inside the drop at rest (2D Laplace law)."""
    return scene.fluid["ambient_pressure"] + scene.fluid["surface_tension"] / equivalent_radius(
        scene)


def _free_drop(scene, options):
    """Laplace's law holds for a drop with surface tension and nothing else acting."""
    if scene.fluid["surface_tension"] <= 0:
        return "needs fluid.surface_tension > 0"
    if any(scene.fluid["gravity"]) or scene.walls or scene.boundaries:
        return "needs a free drop: no gravity, no walls, no boundaries"
    return None


def _diagnostics(run, *columns):
    """The run's diagnostics.csv, which must have the given columns."""
    d = read_diagnostics(run.directory)
    missing = [c for c in columns if c not in d]
    if missing:
        raise MeasureError(f"diagnostics.csv has no column {missing[0]!r}")
    return d


# -- the measures -------------------------------------------------------------------------------

def laplace(run, options):
    """|p_mean(end) - (p0 + sigma / R_eq)| / (sigma / R_eq): the final mean pressure against
    Laplace's law for the circle of the fluid's area."""
    d = _diagnostics(run, "mean_pressure")
    expected = laplace_pressure(run.settings)
    scale = expected - run.settings.fluid["ambient_pressure"]
    p = float(d["mean_pressure"][-1])
    return Result(abs(p - expected) / scale, f"mean pressure {p:.8g} at t = {d['time'][-1]:.4g}, "
                                             f"sigma/R_eq {expected:.8g}")


def circle_pressure(run, options):
    """max over t >= after of |p_mean(t) - (p0 + sigma / R_eq)| / (sigma / R_eq): the worst
    deviation from Laplace's law over the run (a drop that starts circular)."""
    d = _diagnostics(run, "mean_pressure")
    window = d["time"] >= options["after"]
    if not window.any():
        raise MeasureError(f"no diagnostics row at t >= {options['after']:g}")
    expected = laplace_pressure(run.settings)
    deviation = np.abs(d["mean_pressure"][window] - expected)
    worst = int(np.argmax(deviation))
    scale = expected - run.settings.fluid["ambient_pressure"]
    return Result(float(deviation[worst]) / scale,
                  f"worst mean pressure {d['mean_pressure'][window][worst]:.8g} at "
                  f"t = {d['time'][window][worst]:.4g}, sigma/R_eq {expected:.8g}")


def rayleigh_period(scene):
    """2 pi / omega_2 with omega_2^2 = 6 sigma / (rho R^3): Rayleigh's mode-2 period of a 2D
    inviscid drop (n (n^2 - 1) = 6), R = R_eq."""
    radius = equivalent_radius(scene)
    omega = math.sqrt(6 * scene.fluid["surface_tension"]
                      / (scene.fluid["density"] * radius ** 3))
    return 2 * math.pi / omega


def zero_crossings(t, s):
    """Times where s changes sign (linear interpolation; samples exactly zero are skipped),
    while the swing between crossings stays above OSCILLATION_FLOOR of the first one (later
    ones are noise)."""
    t, s = t[s != 0], s[s != 0]
    k = np.flatnonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)
    crossings = t[k] - s[k] * (t[k + 1] - t[k]) / (s[k + 1] - s[k])
    if not len(k):
        return crossings
    swings = [np.abs(s[:k[0] + 1]).max()] + [np.abs(s[a + 1:b + 1]).max()
                                             for a, b in zip(k[:-1], k[1:])]
    keep = np.cumprod(np.array(swings) >= OSCILLATION_FLOOR * swings[0]).astype(bool)
    return crossings[keep]


def oscillating_drop(run, options):
    """|T / T_Rayleigh - 1| with T the period of the mode-2 deformation
    s = (x_max - x_min) - (y_max - y_min): twice the mean time between its zero crossings."""
    d = _diagnostics(run, "x_min", "x_max", "y_min", "y_max")
    s = (d["x_max"] - d["x_min"]) - (d["y_max"] - d["y_min"])
    crossings = zero_crossings(d["time"], s)
    if len(crossings) < 2:
        raise MeasureError(f"the deformation (x extent - y extent) crosses zero "
                           f"{len(crossings)} time(s) by t = {d['time'][-1]:.4g}; a period "
                           "needs 2")
    period = 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    expected = rayleigh_period(run.settings)
    return Result(abs(period / expected - 1), f"period {period:.5g} from {len(crossings)} zero "
                                              f"crossings, Rayleigh {expected:.5g}")


def _reference_csv(name):
    """The rows of a reference data file (its 3 comment lines and header skipped)."""
    for directory in REFERENCE_DIRS:
        path = os.path.join(directory, name)
        if os.path.exists(path):
            return np.loadtxt(path, delimiter=",", comments="#", skiprows=3)
    raise MeasureError(f"reference data {name} not found in {' or '.join(REFERENCE_DIRS)}")


def _column(scene):
    """(a, g): the dam-break column's width (the first body, a box) and |gravity|."""
    p = scene.bodies[0].params
    return p["max"][0] - p["min"][0], math.hypot(*scene.fluid["gravity"])


def dam_break_front(run, options):
    """sqrt(mean (Z - Z_MM)^2) over Martin & Moyce's (1952, n^2 = 2) points with T <= until:
    the bulk front Z = front_x / a against theirs, T = t sqrt(2 g / a)."""
    d = _diagnostics(run, "front_x")
    a, g = _column(run.settings)
    T = d["time"] * math.sqrt(2 * g / a)
    ref = _reference_csv(MARTIN_MOYCE)
    ref = ref[ref[:, 0] <= options["until"]]
    if T[-1] < ref[-1, 0]:
        raise MeasureError(f"the run ends at T = {T[-1]:.3g}, before the reference's "
                           f"T = {ref[-1, 0]:.3g}")
    known = np.isfinite(d["front_x"])
    Z = np.interp(ref[:, 0], T[known], d["front_x"][known] / a)
    rms = float(np.sqrt(np.mean((Z - ref[:, 1]) ** 2)))
    return Result(rms, f"front RMS {rms:.4f} over {len(ref)} points, T <= {ref[-1, 0]:.3g}")


def _dam_break_needs(scene, options):
    """The column of Martin & Moyce's n^2 = 2 experiment, under gravity."""
    if not any(scene.fluid["gravity"]):
        return "needs gravity"
    if scene.bodies[0].shape != "box":
        return "needs the first [[body]] to be a box (the column)"
    p = scene.bodies[0].params
    aspect = (p["max"][1] - p["min"][1]) / (p["max"][0] - p["min"][0])
    if abs(aspect - 2) > 1e-6:
        return f"compares with Martin & Moyce's n^2 = 2: the column must be twice as high as " \
               f"wide, not {aspect:.4g}"
    return None


def _channel(scene):
    """(x0, y0, L, H, U, Q): the channel box (first body), the inflow speed and the flux
    Q = U (H - spacing) the inflow rows carry (a spacing apart from a spacing off each wall)."""
    (x0, y0), (x1, y1) = scene.bodies[0].params["min"], scene.bodies[0].params["max"]
    inflow = next(b for b in scene.boundaries if b.kind == "inflow")
    U, H = inflow.velocity[0], y1 - y0
    return x0, y0, x1 - x0, H, U, U * (H - scene.particles["spacing"])


def poiseuille(run, options):
    """Worst over the snapshots at t >= steady of max(|Q_fit / Q - 1|, RMS(u - u_exact) / u_max)
    in the middle third of the channel: u_exact = 6 Q eta (H - eta) / H^3 (eta = y - y0) is
    plane Poiseuille flow, Q_fit = a H^3 / 6 the flux of the least-squares fit u = a eta (H -
    eta) to the particles' velocities, u_max = 1.5 Q / H."""
    x0, y0, L, H, U, Q = _channel(run.settings)
    steady = options["steady"] if options["steady"] is not None else \
        0.5 * run.settings.scene["end_time"]
    worst, detail = -1.0, ""
    for path in snapshot_paths(run.directory):
        snap = read_snapshot(path)
        if snap["time"] < steady:
            continue
        flux, profile = _profile_errors(snap, x0 + L / 3, x0 + 2 * L / 3, y0, H, Q)
        if max(flux, profile) > worst:
            worst = max(flux, profile)
            detail = (f"worst at t = {snap['time']:.4g}: flux {100 * flux:.2f}%, profile RMS "
                      f"{100 * profile:.2f}% of u_max (Q = {Q:.4g})")
    if worst < 0:
        raise MeasureError(f"no snapshot at t >= steady = {steady:g}")
    return Result(worst, detail)


def parabola_fit(snap, lo, hi, y0, H):
    """(a, eta, u): the least-squares fit u = a eta (H - eta), eta = y - y0, to the x-velocities
    u of a snapshot's fluid particles with lo < x < hi (one place for the channel's checks)."""
    fluid = snap["kind"] == FLUID
    x, u = snap["position"][fluid], snap["velocity"][fluid, 0]
    inside = (x[:, 0] > lo) & (x[:, 0] < hi)
    if inside.sum() < 3:
        raise MeasureError(f"fewer than 3 fluid particles in {lo:g} < x < {hi:g} at "
                           f"t = {snap['time']:.4g}")
    eta = x[inside, 1] - y0
    phi = eta * (H - eta)
    return float(u[inside] @ phi / (phi @ phi)), eta, u[inside]


def _profile_errors(snap, lo, hi, y0, H, Q):
    """(flux error, profile error) of the fluid particles with lo < x < hi."""
    a, eta, u = parabola_fit(snap, lo, hi, y0, H)
    exact = 6 * Q * eta * (H - eta) / H ** 3
    rms = float(np.sqrt(np.mean((u - exact) ** 2)))
    return abs(a * H ** 3 / 6 / Q - 1), rms / (1.5 * Q / H)


def _poiseuille_needs(scene, options):
    """A box channel along x fed by an inflow."""
    inflows = [b for b in scene.boundaries if b.kind == "inflow"]
    if not inflows or scene.bodies[0].shape != "box":
        return "needs a box of fluid (the first [[body]]) fed by an inflow [[boundary]]"
    if inflows[0].velocity[1] != 0 or inflows[0].velocity[0] <= 0:
        return "needs the inflow velocity along +x (a channel along x)"
    return None


def hydrostatic(run, options):
    """max |p - (p0 + rho g (H - y))| / (rho g depth) over the fluid particles of every snapshot
    after t = 0, H the top of the fluid bodies and depth = H - their bottom."""
    scene = run.settings
    rho, g = scene.fluid["density"], -scene.fluid["gravity"][1]
    top, bottom = _fluid_heights(scene)
    worst, detail = -1.0, ""
    for path in snapshot_paths(run.directory):
        snap = read_snapshot(path)
        if snap["time"] <= 0:
            continue
        fluid = snap["kind"] == FLUID
        y, p = snap["position"][fluid, 1], snap["pressure"][fluid]
        deviation = np.abs(p - scene.fluid["ambient_pressure"] - rho * g * (top - y))
        error = float(deviation.max()) / (rho * g * (top - bottom))
        if error > worst:
            worst, detail = error, (f"worst |p - rho g (H - y)| {deviation.max():.4g} at "
                                    f"t = {snap['time']:.4g} (rho g depth "
                                    f"{rho * g * (top - bottom):.4g})")
    if worst < 0:
        raise MeasureError("no snapshot after t = 0")
    return Result(worst, detail)


def _fluid_heights(scene):
    """(top, bottom) y of the fluid bodies as given."""
    tops, bottoms = [], []
    for body in scene.bodies:
        if body.shape == "disk":
            y, r = body.params["center"][1], body.params["radius"]
            tops.append(y + r)
            bottoms.append(y - r)
        else:
            y = body.polygon()[:, 1]
            tops.append(y.max())
            bottoms.append(y.min())
    return max(tops), min(bottoms)


def _hydrostatic_needs(scene, options):
    """A tank under gravity along -y whose snapshots hold the pressure."""
    g = scene.fluid["gravity"]
    if g[0] != 0 or g[1] >= 0:
        return "needs gravity along -y"
    if not scene.walls:
        return "needs walls (a tank)"
    if "pressure" not in scene.output["fields"]:
        return "needs \"pressure\" in output.fields (it reads the snapshots)"
    return None


def poisson(run, options):
    """The manufactured Poisson problem's max or RMS error |p - p_exact| over all particles
    (from its summary.json)."""
    with open(os.path.join(run.directory, "summary.json")) as f:
        summary = json.load(f)
    errors = summary["errors"]
    return Result(errors[options["norm"]], f"max error {errors['max']:.3e}, RMS error "
                                           f"{errors['rms']:.3e}, {summary['iterations']} "
                                           "iterations")


def self_reference(run, options):
    """RMS over the reference run's rows (within both runs' times) of s(t) - s_ref(t), divided by
    max |s_ref|: a diagnostics series against the study's finest variant (linear interpolation
    in time; an absolute RMS where s_ref is zero throughout)."""
    series = options["series"]
    d = _diagnostics(run, series)
    ref = _diagnostics(run.reference, series)
    t, s_ref = ref["time"], ref[series]
    common = (t >= d["time"][0]) & (t <= d["time"][-1])
    if not common.any():
        raise MeasureError("no time in common with the reference variant")
    s = np.interp(t[common], d["time"], d[series])
    rms = float(np.sqrt(np.mean((s - s_ref[common]) ** 2)))
    scale = float(np.abs(s_ref[common]).max()) or 1.0
    return Result(rms / scale, f"RMS of {series} against the reference {rms:.4g} over "
                               f"{int(common.sum())} rows (scale {scale:.4g})")


def taylor_green_velocity(x, t, nu, period, speed):
    """The decaying Taylor-Green vortex in a periodic square of side L: u = -U e^(-8 pi^2 nu t /
    L^2) cos(2 pi x / L) sin(2 pi y / L), v = U e^(...) sin(2 pi x / L) cos(2 pi y / L)."""
    k = 2.0 * np.pi / period
    c, s = np.cos(k * x), np.sin(k * x)
    decay = speed * math.exp(-2.0 * k * k * nu * t)
    return decay * np.stack([-c[:, 0] * s[:, 1], s[:, 0] * c[:, 1]], axis=1)


def taylor_green_error(x, v, t, nu, period, speed):
    """(error, exact): the relative L1 error sum_i |v_i - v_e(x_i)| / sum_i |v_e(x_i)| of the
    velocities v at the positions x (the Euclidean norm of the vector difference) against the
    decaying vortex v_e at time t, and v_e(x)."""
    exact = taylor_green_velocity(x, t, nu, period, speed)
    return float(np.linalg.norm(v - exact, axis=1).sum()
                 / np.linalg.norm(exact, axis=1).sum()), exact


def taylor_green(run, options):
    """sum_i |v_i - v_e(x_i)| / sum_i |v_e(x_i)| at the last snapshot: the relative L1 error of
    the velocity (the Euclidean norm of the vector difference) against the decaying vortex,
    nu = mu / rho, L the periodic box's side, U = options["speed"]."""
    scene = run.settings
    paths = snapshot_paths(run.directory)
    if not paths:
        raise MeasureError("no snapshot")
    snap = read_snapshot(paths[-1])
    fluid = snap["kind"] == FLUID
    x, v = snap["position"][fluid, :2], snap["velocity"][fluid, :2]
    lo, hi = scene.domain["min"], scene.domain["max"]
    error, _ = taylor_green_error(x - np.array(lo), v, snap["time"],
                                  scene.fluid["viscosity"] / scene.fluid["density"],
                                  hi[0] - lo[0], options["speed"])
    return Result(error, f"relative L1 velocity error {100 * error:.3f}% at t = "
                         f"{snap['time']:.4g} ({int(fluid.sum())} particles)")


def _taylor_green_needs(scene, options):
    """A square box periodic in x and y whose snapshots hold the velocity."""
    domain = scene.domain
    if sorted(domain["periodic"] or ()) != ["x", "y"]:
        return "needs a domain periodic in x and y"
    if not math.isclose(domain["max"][0] - domain["min"][0], domain["max"][1] - domain["min"][1]):
        return "needs a square periodic box"
    if "velocity" not in scene.output["fields"]:
        return "needs \"velocity\" in output.fields (it reads the snapshots)"
    return None


def _always(settings, options):
    """Any variant suits."""
    return None


MEASURES = {m.name: m for m in (
    Measure("laplace", laplace, _free_drop,
            help="final mean pressure against sigma / R_eq (R_eq from the fluid's area)"),
    Measure("circle_pressure", circle_pressure, _free_drop,
            (Field("after", "float", 0.0, low=0.0, help="s: rows before it do not count"),),
            help="worst deviation of the mean pressure from sigma / R_eq over the run"),
    Measure("oscillating_drop", oscillating_drop, _free_drop,
            help="mode-2 period against Rayleigh's omega^2 = 6 sigma / (rho R^3)"),
    Measure("dam_break_front", dam_break_front, _dam_break_needs,
            (Field("until", "float", 3.0, low=0.0, low_open=True,
                   help="last T = t sqrt(2g/a) of the reference points"),),
            help="RMS of the bulk front against Martin & Moyce (1952) for T <= until"),
    Measure("poiseuille", poiseuille, _poiseuille_needs,
            (Field("steady", "float", None, low=0.0,
                   help="s from which the flow is steady (default: half the end time)"),),
            help="flux and profile in the middle third against the Poiseuille parabola"),
    Measure("hydrostatic", hydrostatic, _hydrostatic_needs,
            help="worst pressure deviation from p0 + rho g (H - y)"),
    Measure("poisson", poisson, _always,
            (Field("norm", "str", "max", choices=("max", "rms")),),
            help="the manufactured Poisson problem's error", target="problem"),
    Measure("taylor_green", taylor_green, _taylor_green_needs,
            (Field("speed", "float", 1.0, low=0.0, low_open=True, help="U, the vortex's speed"),),
            help="relative L1 velocity error of the last snapshot against the decaying vortex"),
    Measure("self", self_reference, _always,
            (Field("series", "str", "mean_pressure", choices=COLUMNS,
                   help="a diagnostics.csv column"),
             Field("variant", "str", None, help="the reference variant (default: the finest)")),
            help="a diagnostics series against the study's finest variant"),
)}
