"""Scene files (TOML) -> frozen, validated settings. Every check and message lives here.

The format is the public contract of docs/scenes.md (SCENES.md's, kept working). Each section declares its fields once (name,
type, default, bounds, description); the reader, `fpm-petsc check` and the error messages come
from those declarations. Every error is one line: "FILE: FIELD: what is wrong".
"""
import math
import os
import tomllib
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .expressions import Expression, ExpressionError


class SceneError(ValueError):
    """A scene that cannot run: the file, the field and what is wrong, in one line."""

    def __init__(self, path, where, message):
        self.path, self.where, self.message = path, where, message
        super().__init__(f"{path}: {where}: {message}" if where else f"{path}: {message}")


@dataclass(frozen=True)
class Field:
    """One setting: its TOML name, kind ("float", "int", "str", "bool", "vector", "table",
    "points", "str_list", "expression": a number or an expression string, "expression_vector":
    2 of them), default (None: required), bounds and allowed values."""

    name: str
    kind: str
    default: object = None
    low: float = None
    high: float = None
    low_open: bool = False
    choices: tuple = None
    help: str = ""
    required: bool = False


def _f(name, kind, default=None, help="", **kw):
    return Field(name, kind, default, help=help, **kw)


# steps between the Delaunay measures of the diagnostics' volume: they took 34% of the
# Taylor-Green vortex's run measured every step (docs/benchmark.md)
GEOMETRY_EVERY = 10
SECTIONS = {
    "scene": [
        _f("name", "str", required=True, help="name of the run"),
        _f("dimension", "int", required=True, choices=(2,), help="2 (3 is reserved)"),
        _f("end_time", "float", required=True, low=0.0, low_open=True, help="s of simulated time"),
    ],
    "fluid": [
        _f("density", "float", 1.0, low=0.0, low_open=True, help="rho, kg/m^3"),
        _f("viscosity", "float", 0.0, low=0.0, help="dynamic viscosity mu; 0 switches it off"),
        _f("surface_tension", "float", 0.0, low=0.0, help="sigma, N/m; 0 switches it off"),
        _f("gravity", "vector", (0.0, 0.0), help="m/s^2; absent or zero switches it off"),
        _f("ambient_pressure", "float", 0.0, help="p0 on the free surface, Pa"),
    ],
    "particles": [
        _f("spacing", "float", required=True, low=0.0, low_open=True, help="initial distance"),
        _f("smoothing_length", "float", required=True, low=0.0, low_open=True,
           help="h: neighbour radius of the WLS stencils"),
        _f("layout", "str", "jittered", choices=("lattice", "jittered", "random")),
        _f("seed", "int", 1, low=0, help="for jittered and random layouts"),
        _f("jitter", "float", 0.2, low=0.0, high=0.45, help="jittered layout: shift / spacing"),
        _f("outline_jitter", "float", 0.0, low=0.0, high=0.3,
           help="the outline particles of disks and polygons shifted along their normal by up "
                "to this many spacings, at random (0: on the outline)"),
        _f("displaced_fraction", "float", 0.0, low=0.0, high=1.0,
           help="this share of each body's particles, picked at random, shifted by "
                "`displacement` spacings in a random direction (0: none)"),
        _f("displacement", "float", 0.5, low=0.0, high=1.0,
           help="the shift of the displaced particles, in spacings"),
        _f("wall_clearance", "float", 0.9, low=0.0, high=1.0,
           help="fluid particles closer than this many spacings to a wall or boundary are "
                "left out"),
        _f("alpha", "float", 6.0, low=0.0, low_open=True, help="Gaussian weight exp(-alpha r^2/h^2)"),
        _f("surface_circle", "float", 0.75, low=0.5, high=1.0,
           help="beta: empty-circle radius / h for free-surface detection"),
        _f("detect_every", "int", 10, low=1, help="steps between full free-surface searches"),
        _f("fallback_eigenvalue", "float", 2e-4, low=0.0,
           help="below it a stencil falls back to a linear gradient and no Laplacian"),
        _f("momentum_correction", "bool", True,
           help="in a fluid with no walls or open boundaries, take out the net force and torque "
                "the WLS stencils' truncation error adds each step"),
        _f("velocity_filter", "float", 0.05, low=0.0, high=0.5,
           help="each step removes this fraction of the fluid velocity's deviation from its "
                "quadratic WLS fit through the fluid neighbours (0: off)"),
    ],
    "pressure": [
        _f("solver", "str", "krylov", choices=("krylov", "local")),
        _f("rtol", "float", 1e-6, low=0.0, low_open=True, high=1.0,
           help="1e-6: no flow measured changed beyond it (docs/accuracy-cost.md)"),
        _f("max_iterations", "int", 10000, low=1),
        _f("stopping", "str", "residual", choices=("residual", "paper"),
           help="local iteration: the true residual or the paper's change test"),
        _f("sweep", "str", "jacobi", choices=("jacobi", "gauss-seidel"),
           help="local iteration: every particle from the last sweep (the paper's) or from "
                "the newest values"),
        _f("relaxation", "float", 1.0, low=0.0, low_open=True, high=1.99,
           help="local iteration: p += omega (fit - p); the paper's is 1; above 1 (SOR) only "
                "with the gauss-seidel sweep"),
        _f("petsc_options", "table", {}, help="options for the PETSc KSP (prefix fpm_pressure_)"),
        _f("projection", "str", "euler", choices=("euler", "midpoint"),
           help="euler: the paper's step (move with v^n, project at the new positions); "
                "midpoint: project at the half step and reflect, second order in time "
                "(scenes without walls, open boundaries or gravity)"),
        _f("volume_correction", "float", 0.005, low=0.0, high=0.01,
           help="every volume_correction_every steps the fluid particles away from walls are "
                "displaced to give back the measured volume's change from its first value, at "
                "most this share of it at a time (0: off)"),
        _f("volume_correction_every", "int", 5, low=1,
           help="steps between the volume corrections (each measures the volume)"),
    ],
    "time": [
        _f("cfl", "float", 0.25, low=0.0, low_open=True, high=1.0, help="dt <= cfl h / max speed"),
        _f("max_dt", "float", 1e-3, low=0.0, low_open=True),
        _f("dt", "float", None, low=0.0, low_open=True, help="a fixed step (still checked)"),
        _f("viscous_factor", "float", 0.5, low=0.0, low_open=True,
           help="dt <= factor / (nu max |Laplacian diagonal|) (explicit viscosity)"),
        _f("strain_factor", "float", 0.04, low=0.0,
           help="dt <= factor / max |D| over the free surface away from walls (D the strain "
                "rate of the velocity the step moves with; 0: off)"),
        _f("viscosity", "str", "explicit", choices=("explicit", "implicit"),
           help="explicit: v* += dt nu Lap v under the viscous limit; implicit: v* from "
                "(I - dt nu Lap) v* = v, one sparse solve a step and no viscous limit"),
        _f("capillary_factor", "float", None, low=0.0, low_open=True,
           help="dt <= factor sqrt(rho h^3 / (2 pi sigma)); by default the largest allowed "
                "(largest_capillary_factor: 0.2, or 0.1 where the capillary waves are "
                "underdamped)"),
        _f("min_dt", "float", 1e-9, low=0.0, low_open=True, help="a run forced below it stops"),
    ],
    "output": [
        _f("directory", "str", None, help="relative to the working directory"),
        _f("every", "float", None, low=0.0, low_open=True, help="s between particle snapshots"),
        _f("fields", "str_list", ("velocity", "pressure", "free_surface", "normal", "curvature"),
           help="fields in the snapshots, besides position, kind, id and rank"),
        _f("geometry_every", "int", GEOMETRY_EVERY, low=1,
           help="steps between the Delaunay measures of the volume, held in between; also at "
                "the first row, each snapshot and the end"),
    ],
    "management": [
        _f("enabled", "bool", True, help="fill holes and merge crowded pairs"),
        _f("every", "int", 5, low=1, help="steps between management passes"),
        _f("fill_gap", "float", 1.0, low=0.5, high=2.0,
           help="a point of a Delaunay triangle farther than this many spacings from every "
                "particle gets a new one"),
        _f("fill_edge", "float", 2.5, low=1.5, high=3.0,
           help="only triangles with every edge below this many spacings are holes"),
        _f("merge_distance", "float", 0.3, low=0.0, high=0.5,
           help="fluid pairs closer than this many spacings merge (0: never)"),
    ],
    "domain": [
        _f("periodic", "str_list", (), help='directions in which the domain is periodic: '
                                            '"x", "y" or both'),
        _f("min", "vector", None, help="the periodic box's lower corner (with periodic)"),
        _f("max", "vector", None, help="the periodic box's upper corner (with periodic)"),
    ],
    "checkpoint": [
        _f("every_steps", "int", None, low=1),
        _f("every_minutes", "float", None, low=0.0, low_open=True),
        _f("keep", "int", 3, low=1),
    ],
}

PERIODIC_AXES = ("x", "y")
PERIOD_IN_H = 4.0  # the shortest period, in smoothing lengths

# h below this many spacings is refused: the hard cases' dam break ran away at 2 (dt below
# min_dt by t = 0.045) and passed every check at the paper's 2.38 (h = 0.01 at spacing 0.0042)
# and at 2.5 (scripts/stability.py, docs/stability.md)
MIN_H_SPACINGS = 2.35
# a capillary factor above this is refused where there is surface tension: the square drop at
# mu = 0.01 (cases/hard/square_capillary.toml, cfl 0.25) scattered with every larger factor
# measured (0.25, 0.3, 0.5, 0.7 and 1, by t = 2.1 at the latest) and the paper's drops and
# collisions pass at 0.2; at mu = 0.01 even 0.2 scattered, at t = 4.2 of 5, and on the code of
# 2026-12-24 evening 0.15 and 0.2 gain 13% to 600% of E + D where 0.1 holds (docs/stability.md,
# "The capillary step of the underdamped drop"). Brackbill's limit on the spacing,
# sqrt(rho dx^3 / (2 pi sigma)), is 0.18 of the formula's on h at h = 3.1 spacings.
MAX_CAPILLARY_FACTOR = 0.2
# ... and this one below UNDERDAMPED_OH, the particle scale's Ohnesorge number mu / sqrt(rho
# sigma h) under which its capillary waves ring: the square drop at mu = 0.01 (Oh_h = 0.025) held
# at 0.1 and gained 13-600% of its energy at 0.15 and 0.2; at mu = 0.03 (0.076) it held at 0.2
# and 0.3; the paper's drops are at 0.18-0.25, its collisions at 1.8 (docs/stability.md, "The
# capillary step and the damping")
UNDERDAMPED_OH = 0.05
MAX_UNDERDAMPED_CAPILLARY_FACTOR = 0.1
SNAPSHOT_FIELDS = ("velocity", "pressure", "free_surface", "normal", "curvature")

BODY_FIELDS = {
    "box": [_f("min", "vector", required=True), _f("max", "vector", required=True)],
    "disk": [_f("center", "vector", required=True),
             _f("radius", "float", required=True, low=0.0, low_open=True)],
    "polygon": [_f("vertices", "points", required=True)],
    "regular_polygon": [_f("center", "vector", required=True),
                        _f("circumradius", "float", required=True, low=0.0, low_open=True),
                        _f("sides", "int", required=True, low=3),
                        _f("rotation", "float", 0.0, help="degrees")],
}
BODY_COMMON = [_f("shape", "str", required=True, choices=tuple(BODY_FIELDS)),
               _f("velocity", "expression_vector", (0.0, 0.0),
                  help="[u, v]: numbers or expressions in x, y, cx, cy (the centroid)"),
               _f("angular_velocity", "float", 0.0, help="rad/s about the body's centroid"),
               _f("pressure", "expression", None,
                  help="initial pressure, a number or an expression (default: ambient)")]
WALL_FIELDS = [_f("condition", "str", "no-slip", choices=("no-slip", "free-slip")),
               _f("polyline", "points", required=True)]
BOUNDARY_FIELDS = [_f("kind", "str", required=True, choices=("inflow", "outflow")),
                   _f("polyline", "points", required=True),
                   _f("velocity", "vector", None), _f("pressure", "float", None)]


@dataclass(frozen=True)
class Body:
    """A fluid body: velocity holds 2 floats or Expressions; pressure is a float, an Expression
    or None (the ambient pressure)."""

    shape: str
    velocity: tuple
    angular_velocity: float
    params: dict
    pressure: object = None

    def polygon(self):
        """Vertices (counter-clockwise) of a polygonal body or a box, None for a disk."""
        p = self.params
        if self.shape == "polygon":
            return np.array(p["vertices"], dtype=np.float64)
        if self.shape == "regular_polygon":
            angle = np.radians(p["rotation"]) + 2 * np.pi * np.arange(p["sides"]) / p["sides"]
            return np.array(p["center"]) + p["circumradius"] * np.stack([np.cos(angle),
                                                                         np.sin(angle)], axis=1)
        if self.shape == "box":
            (x0, y0), (x1, y1) = p["min"], p["max"]
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        return None

    def extent(self):
        """(lower, upper) corners of the body's bounding box."""
        if self.shape == "disk":
            c, r = np.array(self.params["center"]), self.params["radius"]
            return c - r, c + r
        vertices = self.polygon()
        return vertices.min(axis=0), vertices.max(axis=0)

    def spans(self, lo, hi, periodic):
        """Per axis: whether the body is a box from lo to hi (to 1e-9 of hi - lo) in a
        periodic direction (periodic: a bool per axis)."""
        if self.shape != "box":
            return tuple(False for _ in periodic)
        low, high = self.extent()
        tolerance = 1e-9 * (np.asarray(hi) - np.asarray(lo))
        return tuple(bool(p and abs(low[a] - lo[a]) <= tolerance[a]
                          and abs(high[a] - hi[a]) <= tolerance[a])
                     for a, p in enumerate(periodic))

    def expressions(self):
        """(field, Expression) of the fields given as expressions, e.g. ("velocity[1]", ...)."""
        fields = [(f"velocity[{k}]", v) for k, v in enumerate(self.velocity)]
        fields.append(("pressure", self.pressure))
        return [(name, value) for name, value in fields if isinstance(value, Expression)]


@dataclass(frozen=True)
class Wall:
    condition: str
    polyline: tuple


@dataclass(frozen=True)
class Boundary:
    kind: str
    polyline: tuple
    velocity: tuple
    pressure: float


@dataclass(frozen=True)
class Scene:
    """A validated scene. Sections are read-only mappings of their settings (name -> value)."""

    path: str
    scene: dict
    fluid: dict
    particles: dict
    pressure: dict
    time: dict
    output: dict
    checkpoint: dict
    management: dict
    domain: dict
    bodies: tuple = field(default_factory=tuple)
    walls: tuple = field(default_factory=tuple)
    boundaries: tuple = field(default_factory=tuple)

    @property
    def name(self):
        return self.scene["name"]


def _convert(path, where, spec, value):
    kind = spec.kind
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(path, where, f"must be a number, not {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise SceneError(path, where, f"must be finite, not {value!r}")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(path, where, f"must be an integer, not {value!r}")
    elif kind == "str":
        if not isinstance(value, str):
            raise SceneError(path, where, f"must be a string, not {value!r}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise SceneError(path, where, f"must be true or false, not {value!r}")
    elif kind == "vector":
        if (not isinstance(value, list) or len(value) != 2
                or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in value)):
            raise SceneError(path, where, f"must be a list of 2 numbers, not {value!r}")
        if not all(math.isfinite(c) for c in value):
            raise SceneError(path, where, "must have finite components")
        value = tuple(float(c) for c in value)
    elif kind == "expression":
        value = _expression(path, where, value)
    elif kind == "expression_vector":
        if not isinstance(value, list) or len(value) != 2:
            raise SceneError(path, where, f"must be a list of 2 numbers or expressions, "
                                          f"not {value!r}")
        value = tuple(_expression(path, f"{where}[{k}]", c) for k, c in enumerate(value))
    elif kind == "points":
        if not isinstance(value, list) or len(value) < 2:
            raise SceneError(path, where, "must be a list of at least 2 points [x, y]")
        points = []
        for k, point in enumerate(value):
            points.append(_convert(path, f"{where}[{k}]", Field(spec.name, "vector"), point))
        value = tuple(points)
    elif kind == "table":
        if not isinstance(value, dict):
            raise SceneError(path, where, "must be a table")
        for key, item in value.items():
            if not isinstance(item, (str, int, float, bool)):
                raise SceneError(path, f"{where}.{key}", "must be a string, number or boolean")
        value = dict(value)
    elif kind == "str_list":
        if not isinstance(value, list) or any(not isinstance(v, str) for v in value):
            raise SceneError(path, where, "must be a list of strings")
        value = tuple(value)
    if spec.choices is not None and value not in spec.choices:
        raise SceneError(path, where, f"must be one of {', '.join(map(repr, spec.choices))}, "
                                      f"not {value!r}")
    if spec.low is not None and (value < spec.low or (spec.low_open and value == spec.low)):
        raise SceneError(path, where, f"must be {'>' if spec.low_open else '>='} {spec.low:g}, "
                                      f"not {value!r}")
    if spec.high is not None and value > spec.high:
        raise SceneError(path, where, f"must be <= {spec.high:g}, not {value!r}")
    return value


def _expression(path, where, value):
    """A number (as float) or an expression string (as a checked Expression)."""
    if isinstance(value, str):
        try:
            return Expression(value)
        except ExpressionError as error:
            raise SceneError(path, where, str(error)) from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(path, where, f"must be a number or an expression string, not {value!r}")
    return _convert(path, where, Field(where, "float"), value)


def _table(path, where, specs, raw):
    if not isinstance(raw, dict):
        raise SceneError(path, where, "must be a table")
    known = {s.name for s in specs}
    for key in raw:
        if key not in known:
            raise SceneError(path, f"{where}.{key}" if where else key,
                             f"unknown field (known: {', '.join(sorted(known))})")
    out = {}
    for spec in specs:
        name = f"{where}.{spec.name}"
        if spec.name in raw:
            out[spec.name] = _convert(path, name, spec, raw[spec.name])
        elif spec.required:
            raise SceneError(path, name, "is required")
        else:
            out[spec.name] = spec.default
    return out


def _body(path, where, raw):
    if not isinstance(raw, dict):
        raise SceneError(path, where, "must be a table")
    shape = _convert(path, f"{where}.shape", BODY_COMMON[0], raw.get("shape", None)) \
        if "shape" in raw else None
    if shape is None:
        raise SceneError(path, f"{where}.shape", "is required")
    values = _table(path, where, BODY_COMMON + BODY_FIELDS[shape], raw)
    if shape == "box" and not all(lo < hi for lo, hi in zip(values["min"], values["max"])):
        raise SceneError(path, f"{where}.max", "must exceed min in every direction "
                                               "(an empty body)")
    if shape == "polygon":
        vertices = np.array(values["vertices"])
        if len(vertices) < 3:
            raise SceneError(path, f"{where}.vertices", "needs at least 3 vertices")
        area = 0.5 * np.sum(vertices[:, 0] * np.roll(vertices[:, 1], -1)
                            - np.roll(vertices[:, 0], -1) * vertices[:, 1])
        if area <= 0:
            raise SceneError(path, f"{where}.vertices",
                             "must be counter-clockwise and enclose an area")
    common = {spec.name for spec in BODY_COMMON}
    params = {k: v for k, v in values.items() if k not in common}
    return Body(shape=shape, velocity=values["velocity"], pressure=values["pressure"],
                angular_velocity=values["angular_velocity"], params=params)


def _boundary(path, where, values):
    """An inflow (prescribed velocity, pointing into the fluid) or outflow (prescribed
    pressure) boundary."""
    given, needed = ("velocity", "pressure") if values["kind"] == "inflow" else \
        ("pressure", "velocity")
    if values[given] is None:
        raise SceneError(path, f"{where}.{given}", f"is required for an {values['kind']}")
    if values[needed] is not None:
        raise SceneError(path, f"{where}.{needed}", f"is not a setting of an {values['kind']}")
    line = np.array(values["polyline"])
    edges = np.diff(line, axis=0)
    if (np.linalg.norm(edges, axis=1) == 0).any():
        raise SceneError(path, f"{where}.polyline", "has repeated points")
    if values["kind"] == "inflow":
        outward = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
        if (outward @ np.array(values["velocity"]) >= 0).any():
            raise SceneError(path, f"{where}.velocity", "must point into the fluid, which lies "
                                                        "on the left walking along the polyline")
    return Boundary(**values)


def _list_of_tables(path, name, raw):
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise SceneError(path, name, "must be an array of tables ([[" + name + "]])")
    return raw


def parse(text, path="<scene>"):
    """The Scene described by the TOML text (raises SceneError)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise SceneError(path, "", f"not valid TOML: {error}") from None
    allowed = set(SECTIONS) | {"body", "wall", "boundary"}
    for key in raw:
        if key not in allowed:
            raise SceneError(path, key, f"unknown section (known: {', '.join(sorted(allowed))})")
    for section in ("scene", "particles"):
        if section not in raw:
            raise SceneError(path, section, "section is required")
    sections = {name: _table(path, name, specs, raw.get(name, {}))
                for name, specs in SECTIONS.items()}
    bodies = [_body(path, f"body[{k}]", b) for k, b in enumerate(_list_of_tables(path, "body",
                                                                              raw.get("body")))]
    if not bodies:
        raise SceneError(path, "body", "at least one [[body]] of fluid is required")
    walls = [Wall(**_table(path, f"wall[{k}]", WALL_FIELDS, w))
             for k, w in enumerate(_list_of_tables(path, "wall", raw.get("wall")))]
    boundaries = []
    for k, b in enumerate(_list_of_tables(path, "boundary", raw.get("boundary"))):
        values = _table(path, f"boundary[{k}]", BOUNDARY_FIELDS, b)
        boundaries.append(_boundary(path, f"boundary[{k}]", values))
    unknown = set(sections["output"]["fields"]) - set(SNAPSHOT_FIELDS)
    if unknown:
        raise SceneError(path, "output.fields", f"unknown field {sorted(unknown)[0]!r} (known: "
                                                f"{', '.join(SNAPSHOT_FIELDS)})")
    particles = sections["particles"]
    if particles["smoothing_length"] < MIN_H_SPACINGS * particles["spacing"] * (1 - 1e-9):
        raise SceneError(path, "particles.smoothing_length",
                         f"h = {particles['smoothing_length']:g} is below {MIN_H_SPACINGS:g} "
                         f"spacings ({MIN_H_SPACINGS * particles['spacing']:g}): the smallest "
                         "ratio the hard cases show stable (docs/stability.md)")
    _check_capillary_factor(path, sections["time"], sections["fluid"], particles)
    pressure = sections["pressure"]
    if pressure["sweep"] == "jacobi" and pressure["relaxation"] > 1.0:
        raise SceneError(path, "pressure.relaxation",
                         f"{pressure['relaxation']:g} > 1 needs sweep = \"gauss-seidel\" (Jacobi "
                         "sweeps diverge over-relaxed)")
    if pressure["projection"] == "midpoint" and (walls or boundaries
                                                 or any(sections["fluid"]["gravity"])):
        raise SceneError(path, "pressure.projection",
                         '"midpoint" is for scenes without walls, open boundaries or gravity '
                         "(their parts act on whole steps)")
    _check_domain(path, sections["domain"], bodies, walls, boundaries, particles)
    if sections["output"]["directory"] is None:
        sections["output"]["directory"] = os.path.join("out", sections["scene"]["name"])
    if sections["output"]["every"] is None:
        sections["output"]["every"] = sections["scene"]["end_time"] / 50
    frozen = {name: MappingProxyType(values) for name, values in sections.items()}
    return Scene(path=path, bodies=tuple(bodies), walls=tuple(walls), boundaries=tuple(boundaries),
                 **frozen)


def ohnesorge(fluid, h):
    """The particle scale's Ohnesorge number Oh_h = mu / sqrt(rho sigma h): the damping of a
    capillary wave of wavelength ~h over its period (inf without surface tension)."""
    sigma = fluid["surface_tension"]
    return fluid["viscosity"] / math.sqrt(fluid["density"] * sigma * h) if sigma > 0 else math.inf


def largest_capillary_factor(fluid, h):
    """The largest time.capillary_factor the hard cases show stable: MAX_CAPILLARY_FACTOR, or
    MAX_UNDERDAMPED_CAPILLARY_FACTOR where Oh_h < UNDERDAMPED_OH."""
    if ohnesorge(fluid, h) < UNDERDAMPED_OH:
        return MAX_UNDERDAMPED_CAPILLARY_FACTOR
    return MAX_CAPILLARY_FACTOR


def _check_capillary_factor(path, time, fluid, particles):
    """The factor given, or the largest allowed where none is; one above that is refused where
    there is surface tension (time is the section's dict, filled in here)."""
    h = particles["smoothing_length"]
    largest = largest_capillary_factor(fluid, h)
    if time["capillary_factor"] is None:
        time["capillary_factor"] = largest
    factor = time["capillary_factor"]
    if fluid["surface_tension"] > 0 and factor > largest * (1 + 1e-9):
        where = (f" where the particle scale's Ohnesorge number mu / sqrt(rho sigma h) = "
                 f"{ohnesorge(fluid, h):.3g} is below {UNDERDAMPED_OH:g}"
                 if largest < MAX_CAPILLARY_FACTOR else "")
        raise SceneError(path, "time.capillary_factor",
                         f"{factor:g} is above {largest:g}: the largest capillary step the hard "
                         f"cases show stable{where} (docs/stability.md)")


def _check_domain(path, domain, bodies, walls, boundaries, particles):
    """[domain]: known, distinct directions; min and max with periodic (and only then), min
    below max; each period at least PERIOD_IN_H smoothing lengths; no open boundary; the
    bodies and walls inside the box (_check_inside_domain)."""
    axes = domain["periodic"]
    for name in axes:
        if name not in PERIODIC_AXES or axes.count(name) > 1:
            raise SceneError(path, "domain.periodic", f"must list distinct directions among "
                                                      f"'x', 'y', not {list(axes)!r}")
    given = [k for k in ("min", "max") if domain[k] is not None]
    if not axes:
        if given:
            raise SceneError(path, f"domain.{given[0]}", "has no use without domain.periodic")
        return
    for k in ("min", "max"):
        if domain[k] is None:
            raise SceneError(path, f"domain.{k}", "is required with domain.periodic")
    lo, hi = np.array(domain["min"]), np.array(domain["max"])
    if not (lo < hi).all():
        raise SceneError(path, "domain.max", "must exceed domain.min in every direction")
    h = particles["smoothing_length"]
    periodic = [PERIODIC_AXES.index(name) for name in axes]
    for a in periodic:
        if hi[a] - lo[a] < PERIOD_IN_H * h:
            raise SceneError(path, "domain.max", f"the period {hi[a] - lo[a]:g} in "
                             f"{PERIODIC_AXES[a]} is below {PERIOD_IN_H:g} smoothing lengths "
                             f"({PERIOD_IN_H * h:g}): a neighbourhood would hold a particle's "
                             "periodic images")
    if boundaries:
        raise SceneError(path, "boundary[0]", "inflow and outflow boundaries are not supported "
                                              "in a periodic domain")
    _check_inside_domain(path, lo, hi, periodic, bodies, walls, particles["spacing"])


def _check_inside_domain(path, lo, hi, periodic, bodies, walls, spacing):
    """Bodies and walls within [lo, hi] (to 1e-9 of the period) in the periodic directions; a
    box body from one side to the other of a periodic direction spans a whole number of
    spacings (its rows sit at the middles of the period's cells)."""
    tolerance = 1e-9 * (hi - lo)
    for k, body in enumerate(bodies):
        low, high = body.extent()
        out = [a for a in periodic if low[a] < lo[a] - tolerance[a]
               or high[a] > hi[a] + tolerance[a]]
        if out:
            a = out[0]
            raise SceneError(path, f"body[{k}]", f"reaches outside the periodic domain in "
                                                 f"{PERIODIC_AXES[a]} ([{low[a]:g}, {high[a]:g}] "
                                                 f"beyond [{lo[a]:g}, {hi[a]:g}])")
        spans = body.spans(lo, hi, [a in periodic for a in range(len(lo))])
        for a in periodic:
            cells = (hi[a] - lo[a]) / spacing
            if spans[a] and abs(cells - round(cells)) > 1e-9 * cells:
                raise SceneError(path, f"body[{k}]", f"spans the periodic {PERIODIC_AXES[a]} "
                                 f"direction, whose period {hi[a] - lo[a]:g} is not a whole "
                                 f"number of spacings ({cells:.6g} of {spacing:g})")
    for k, wall in enumerate(walls):
        line = np.array(wall.polyline)
        out = [a for a in periodic if (line[:, a] < lo[a] - tolerance[a]).any()
               or (line[:, a] > hi[a] + tolerance[a]).any()]
        if out:
            raise SceneError(path, f"wall[{k}].polyline", f"reaches outside the periodic domain "
                                                          f"in {PERIODIC_AXES[out[0]]}")


def load(path):
    """The Scene in the file at `path` (raises SceneError)."""
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise SceneError(path, "", f"cannot be read: {error}") from None
    return parse(text, path)
