"""Bodies, walls and boundaries -> the initial particles, each rank making only its share.

Fluid bodies are filled with a lattice of the scene's spacing (kept exactly on a box's sides),
jittered or stratified-random inside if asked, with particles placed along curved and polygonal
outlines at about the spacing and the interior kept half a spacing inside them
(docs/design-notes.md, "Filling bodies and walls": clipped lattices without boundary particles
blew up). Fluid particles closer than
`particles.wall_clearance` (0.9) spacings to a wall or boundary are left out: the first fluid
layer sits a spacing from it. `particles.displaced_fraction` of the particles, picked at random,
are then shifted by `particles.displacement` spacings in a random direction (displace).
Walls, inflow and outflow boundaries are polylines with the fluid on their left; their particles
carry the outward (away from the fluid) unit normal. Candidate k of body b gets the permanent id
offset_b + k, the same on any rank count.
"""
from dataclasses import dataclass

import numpy as np

from .domain import Domain, image_shifts
from .expressions import Expression, ExpressionError
from .kernels import get as kernels
from .scene import SceneError
from .seeding import hashed_uniform, index_share

FLUID, WALL, INFLOW, OUTFLOW = 0, 1, 2, 3
KIND_NAMES = {FLUID: "fluid", WALL: "wall", INFLOW: "inflow", OUTFLOW: "outflow"}
# What a boundary particle costs a step against a fluid particle, for the load balance: the
# kernels go over the rows that take part, and most of a wall does not (on the dam break at
# 1.6e5 particles the busiest of 8 ranks went over 1.025x the mean of those rows' neighbour
# entries with the particles counted alike, 1.006x with this weight; docs/scaling.md)
BOUNDARY_LOAD = 0.1


def load_weights(kind):
    """Each particle's share of a step's work, what the decomposition balances: 1 a fluid
    particle, BOUNDARY_LOAD a wall, inflow or outflow particle."""
    return np.where(np.asarray(kind) == FLUID, 1.0, BOUNDARY_LOAD)


@dataclass
class Particles:
    """Per-particle arrays of one rank's share: position, velocity, pressure, kind, normal,
    permanent id."""

    x: np.ndarray
    v: np.ndarray
    p: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    ids: np.ndarray

    def arrays(self):
        return {k: getattr(self, k) for k in ("x", "v", "p", "kind", "normal", "ids")}

    @classmethod
    def concatenate(cls, parts):
        return cls(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in
                      ("x", "v", "p", "kind", "normal", "ids")})



def _outline_points(body, dx):
    """(points, outward unit normals) along the body's outline at about the spacing (vertices
    included, with the normal halfway between their edges')."""
    if body.shape == "disk":
        n = max(8, int(round(2 * np.pi * body.params["radius"] / dx)))
        angle = 2 * np.pi * np.arange(n) / n
        radial = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        return np.array(body.params["center"]) + body.params["radius"] * radial, radial
    vertices = body.polygon()
    points, normals = [], []
    edges = np.roll(vertices, -1, axis=0) - vertices
    outward = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]
    for k, (a, edge) in enumerate(zip(vertices, edges)):
        n = max(1, int(round(np.linalg.norm(edge) / dx)))
        t = np.arange(n)[:, None] / n
        points.append(a + t * edge)
        corner = outward[k] + outward[k - 1]
        normals.append(np.concatenate([[corner / np.linalg.norm(corner)],
                                       np.tile(outward[k], (n - 1, 1))]))
    return np.concatenate(points), np.concatenate(normals)


def _distance_inside(body, x):
    """Signed distance of points to the body's outline: > 0 inside."""
    if body.shape == "disk":
        return body.params["radius"] - np.linalg.norm(x - np.array(body.params["center"]), axis=1)
    vertices = body.polygon()
    edges = list(zip(vertices, np.roll(vertices, -1, axis=0)))
    distance = np.full(len(x), np.inf)
    for a, b in edges:
        distance = np.minimum(distance, np.linalg.norm(x - segment_foot(x, a, b), axis=1))
    if body.shape == "polygon":
        inside = _winding_inside(vertices, x)
    else:  # boxes and regular polygons are convex: left of every edge
        inside = np.ones(len(x), dtype=bool)
        for a, b in edges:
            inside &= (b[0] - a[0]) * (x[:, 1] - a[1]) - (b[1] - a[1]) * (x[:, 0] - a[0]) >= 0
    return np.where(inside, distance, -distance)


def segment_foot(x, a, b):
    """The point of the segment from a to b nearest to each point x (n, 2)."""
    edge = b - a
    t = np.clip(((x - a) @ edge) / (edge @ edge), 0.0, 1.0)
    return a + t[:, None] * edge


def _winding_inside(vertices, x):
    inside = np.zeros(len(x), dtype=bool)
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0)):
        crosses = (a[1] > x[:, 1]) != (b[1] > x[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[0] + (x[:, 1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        inside ^= crosses & (x[:, 0] < x_cross)
    return inside


def body_candidates(body, dx, spans=(False, False)):
    """(count, generator): the body's candidate count and a function index -> (x, keep) that
    places candidates; the same on every rank. A box that `spans` a periodic direction (a bool
    per axis) has no particle on its sides there: its rows sit at the middles of the period's
    cells, lo + (i + 1/2) L / n, so that the lattice runs on across the seam."""
    lo, hi = body.extent()
    if body.shape == "box":
        n = np.maximum(1, np.round((hi - lo) / dx).astype(np.int64))
        step = (hi - lo) / n
        spans = np.asarray(spans, dtype=bool)
        rows = n + ~spans  # points per axis: n + 1 from side to side, n across a period
        count = int(rows[0] * rows[1])

        def place(k, layout, jitter, seed, outline_jitter=0.0):
            index = np.stack([k % rows[0], k // rows[0]], axis=1)
            x = lo + (index + 0.5 * spans) * step
            inner = (((index > 0) & (index < n)) | spans).all(axis=1)
            x[inner] += _shift(k[inner], layout, jitter, seed, step)
            return x, np.ones(len(k), dtype=bool)

        return count, place
    outline, outline_normal = _outline_points(body, dx)
    n = np.floor((hi - lo) / dx).astype(np.int64) + 1
    lattice = int(n[0] * n[1])

    def place(k, layout, jitter, seed, outline_jitter=0.0):
        on_lattice = k < lattice
        kl = k[on_lattice]
        x = np.empty((len(k), 2))
        x[on_lattice] = lo + dx * np.stack([kl % n[0], kl // n[0]], axis=1) + 0.5 * (
            (hi - lo) - dx * (n - 1))
        x[on_lattice] += _shift(kl, layout, jitter, seed, np.array([dx, dx]))
        ko = k[~on_lattice]
        shift = outline_jitter * dx * (2 * hashed_uniform(seed, ko, 2) - 1)
        x[~on_lattice] = outline[ko - lattice] + shift[:, None] * outline_normal[ko - lattice]
        keep = np.ones(len(k), dtype=bool)
        keep[on_lattice] = _distance_inside(body, x[on_lattice]) >= 0.5 * dx
        return x, keep

    return lattice + len(outline), place


def _shift(k, layout, jitter, seed, step):
    if layout == "lattice" or len(k) == 0:
        return np.zeros((len(k), 2))
    amplitude = jitter if layout == "jittered" else 0.5  # random: uniform in its cell
    u = np.stack([hashed_uniform(seed, k, 0), hashed_uniform(seed, k, 1)], axis=1)
    return amplitude * step * (2 * u - 1)


def displace(x, k, fraction, distance, seed):
    """Candidates k picked with probability `fraction` (u_3(k) < fraction) moved by `distance`
    in the direction of the angle a = 2 pi u_4(k): x_k += distance (cos a, sin a), with u_s the
    counter-based uniform numbers of stream s (the same particles on any number of ranks)."""
    if fraction <= 0.0 or len(k) == 0:
        return x
    picked = hashed_uniform(seed, k, 3) < fraction
    angle = 2 * np.pi * hashed_uniform(seed, k[picked], 4)
    x = x.copy()
    x[picked] += distance * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return x


def wall_points(wall, dx, domain=None):
    """(positions, outward unit normals) of the particles along a wall (or boundary) polyline;
    one that ends one period from its start in a periodic `domain` (a channel's wall across the
    box) is closed across the seam: its last point is its first one's image."""
    line = np.array(wall.polyline, dtype=np.float64)
    points, normals = [], []
    for s, (a, b) in enumerate(zip(line[:-1], line[1:])):
        n = max(1, int(round(np.linalg.norm(b - a) / dx)))
        last = s == len(line) - 2
        t = np.arange(n + (1 if last else 0))[:, None] / n
        points.append(a + t * (b - a))
        tangent = (b - a) / np.linalg.norm(b - a)
        normals.append(np.tile([tangent[1], -tangent[0]], (len(t), 1)))
    points, normals = np.concatenate(points), np.concatenate(normals)
    # At an interior vertex the normal is the mean of its two segments' normals.
    closed = np.allclose(line[0], line[-1]) or domain is not None and \
        np.allclose(domain.nearest_image(line[-1] - line[0]), 0.0)
    starts = np.cumsum([0] + [max(1, int(round(np.linalg.norm(b - a) / dx)))
                              for a, b in zip(line[:-1], line[1:])])
    for s in range(1, len(line) - 1):
        v = starts[s]
        normals[v] = normals[v - 1] + normals[v]
    if closed:
        normals[0] = normals[0] + normals[-1]
        points, normals = points[:-1], normals[:-1]
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return points, normals


def closed_loops(lines, tolerance=1e-9):
    """The closed polygons that polylines (walls and boundaries, as point arrays) make when
    joined end to end (either orientation); lines left open are dropped."""
    pending = [np.asarray(line, dtype=np.float64) for line in lines]
    scale = max((np.abs(line).max() for line in pending), default=1.0)
    same = lambda a, b: np.linalg.norm(a - b) <= tolerance * max(scale, 1.0)
    loops = []
    while pending:
        chain = pending.pop(0)
        grown = True
        while grown and not same(chain[0], chain[-1]):
            grown = False
            for k, line in enumerate(pending):
                for candidate in (line, line[::-1]):
                    if same(chain[-1], candidate[0]):
                        chain = np.concatenate([chain, candidate[1:]])
                        pending.pop(k)
                        grown = True
                        break
                if grown:
                    break
        if len(chain) > 3 and same(chain[0], chain[-1]):
            loops.append(chain)
    return loops


def nearest_wall(walls, x, domain=None, backend="compiled"):
    """(side, distance, normal) of each point's nearest wall segment: the signed distance
    behind it (> 0 means behind the wall, outside the fluid), the distance to it and its outward
    unit normal; -inf, inf and 0 where there are no walls. Of segments at the same distance
    (within 1e-12) the first, in the order of the walls and their polylines, counts; in a
    periodic `domain` the nearest of the walls' periodic images (the first image of a tie)."""
    starts, ends = wall_segments(walls)
    x = np.asarray(x, dtype=np.float64).reshape(-1, 2)
    side, nearest, normal = None, None, None
    for shift in image_shifts(domain, 2):  # the point's image: the wall's image at -shift
        s, d, n = kernels(backend).nearest_segment(x + shift, starts, ends)
        if side is None:
            side, nearest, normal = s, d, n
            continue
        closer = d < nearest - 1e-12
        side, nearest = np.where(closer, s, side), np.where(closer, d, nearest)
        normal = np.where(closer[:, None], n, normal)
    return side, nearest, normal


def wall_segments(walls):
    """(starts, ends) (n_segments, 2) of the segments of the walls' polylines, in order."""
    lines = [np.array(wall.polyline, dtype=np.float64) for wall in walls]
    if not lines:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return (np.concatenate([line[:-1] for line in lines]),
            np.concatenate([line[1:] for line in lines]))


def initial_particles(scene, rank=0, size=1):
    """This rank's share of the scene's fluid, wall, inflow and outflow particles (local; the
    same particles, with the same ids, for any number of ranks). Inflow particles fill a buffer
    of inflow_layers() layers behind the inflow line and carry its velocity; outflow particles
    sit on their line and carry its pressure. Raises SceneError where a body's expression is not
    finite at one of this rank's particles (on this rank only)."""
    settings = scene.particles
    dx = settings["spacing"]
    p0 = scene.fluid["ambient_pressure"]
    domain = Domain.from_scene(scene)
    parts, offset = [], 0
    for b, body in enumerate(scene.bodies):
        count, place = body_candidates(body, dx, periodic_spans(body, domain))
        k = index_share(count, rank, size)
        x, keep = place(k, settings["layout"], settings["jitter"], settings["seed"] + offset,
                        settings["outline_jitter"])
        x = displace(x, k, settings["displaced_fraction"], settings["displacement"] * dx,
                     settings["seed"] + offset)
        if scene.walls or scene.boundaries:
            _, near, _ = nearest_wall(scene.walls + scene.boundaries, x, domain)
            keep &= near >= settings["wall_clearance"] * dx
        x, k = x[keep], k[keep]
        if domain is not None:
            x = domain.wrap(x)
        v, p = _initial_fields(scene, b, x)
        parts.append(Particles(x=x, v=v, p=p,
                               kind=np.full(len(x), FLUID, np.int8), normal=np.zeros_like(x),
                               ids=offset + k))
        offset += count
    for wall in scene.walls:
        points, normals = wall_points(wall, dx, domain)
        if domain is not None:
            points = domain.wrap(points)
        k = index_share(len(points), rank, size)
        parts.append(Particles(x=points[k], v=np.zeros((len(k), 2)), p=np.full(len(k), p0),
                               kind=np.full(len(k), WALL, np.int8), normal=normals[k],
                               ids=offset + k))
        offset += len(points)
    layers = inflow_layers(settings["smoothing_length"], dx)
    for boundary in scene.boundaries:
        points, normals = boundary_points(boundary, scene.walls, dx)
        if boundary.kind == "inflow":  # the buffer behind the line, a layer a spacing apart,
            # every other row half a spacing deeper, so that rows do not all enter at once
            stagger = 0.5 * (np.arange(len(points)) % 2)[:, None]
            points = np.concatenate([points + (k + stagger) * dx * normals
                                     for k in range(layers)])
            normals = np.tile(normals, (layers, 1))
        k = index_share(len(points), rank, size)
        kind = INFLOW if boundary.kind == "inflow" else OUTFLOW
        velocity = boundary.velocity if kind == INFLOW else (0.0, 0.0)
        pressure = boundary.pressure if kind == OUTFLOW else p0
        parts.append(Particles(x=points[k], v=np.tile(np.array(velocity), (len(k), 1)),
                               p=np.full(len(k), pressure), kind=np.full(len(k), kind, np.int8),
                               normal=normals[k], ids=offset + k))
        offset += len(points)
    return Particles.concatenate(parts)


def _initial_fields(scene, b, x):
    """(velocity, pressure) of body b's particles at x: its numbers or expressions (in x, y and
    its centroid cx, cy), the velocity plus its rotation about the centroid."""
    body, centre = scene.bodies[b], _centroid(scene.bodies[b])

    def values(name, given):
        if not isinstance(given, Expression):
            return np.full(len(x), given, dtype=np.float64)
        try:
            return given(x[:, 0], x[:, 1], *centre)
        except ExpressionError as error:
            raise SceneError(scene.path, f"body[{b}].{name}", str(error)) from None

    v = np.stack([values(f"velocity[{k}]", c) for k, c in enumerate(body.velocity)], axis=1)
    if body.angular_velocity:
        r = x - centre
        v += body.angular_velocity * np.stack([-r[:, 1], r[:, 0]], axis=1)
    p0 = scene.fluid["ambient_pressure"]
    return v, values("pressure", p0 if body.pressure is None else body.pressure)


def inflow_layers(h, dx):
    """Layers of the inflow buffer: enough to fill a stencil radius h behind the line."""
    return int(np.ceil(h / dx - 1e-9))


def boundary_points(boundary, walls, dx):
    """(positions, outward unit normals) of an inflow or outflow polyline's particles, without
    those within half a spacing of a wall (the corners a wall already holds)."""
    points, normals = wall_points(boundary, dx)
    if walls:
        _, near, _ = nearest_wall(walls, points)
        points, normals = points[near >= 0.5 * dx], normals[near >= 0.5 * dx]
    return points, normals


def body_id_starts(scene):
    """The first permanent id of each fluid body, and the end of the last one: body b owns the
    ids in [starts[b], starts[b + 1])."""
    domain = Domain.from_scene(scene)
    counts = [body_candidates(body, scene.particles["spacing"], periodic_spans(body, domain))[0]
              for body in scene.bodies]
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def periodic_spans(body, domain):
    """Per axis: whether the body is a box across the whole period of a periodic direction."""
    if domain is None:
        return (False, False)
    return body.spans(domain.lo, domain.hi, domain.periodic)


def wall_id_starts(scene):
    """The first permanent id of each wall, and the end of the last one: wall w owns the ids in
    [starts[w], starts[w + 1]) (wall particles are never made or removed)."""
    domain = Domain.from_scene(scene)
    counts = [len(wall_points(wall, scene.particles["spacing"], domain)[0])
              for wall in scene.walls]
    return body_id_starts(scene)[-1] + np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _centroid(body):
    if body.shape == "disk":
        return np.array(body.params["center"])
    vertices = body.polygon()
    return vertices.mean(axis=0)
