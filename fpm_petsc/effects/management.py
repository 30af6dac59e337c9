"""Particle management: holes filled, crowded pairs merged (docs/method.md, "Particle
management"; docs/design-notes.md: without it the drop collisions blew up).

The smoothing length stays as the scene gave it, so the cloud is kept at about its spacing dx:

- *fill*: over the Delaunay triangles of the fluid and boundary particles with every edge below
  `fill_edge` dx and at least one fluid corner that is not on the free surface, the candidate
  point is the circumcentre (acute triangles) or the middle of the longest edge (obtuse ones,
  whose circumcentre lies outside them). Where its nearest particle is farther than `fill_gap` dx
  (and a wall or open boundary line farther than half a spacing, on the fluid side) a fluid
  particle is added, the largest gaps first and none within `fill_gap` dx of another new one
  nor in a triangle with a corner that merges now. Its v and p are the weighted linear
  least-squares fit of its fluid neighbours within h (the first-order WLS fit); its mass M,
  FILL_SHARE of its corners' together, the corners give in the proportions of the point's
  barycentric coordinates w_c in their triangle, m_c -= w_c M, so that the mass moved keeps its
  centre of mass (sum_c w_c x_c = q; among the corners that have mass, none giving more than
  MAX_GIVEN of its own: _mass_shares).
- *merge*: fluid pairs closer than `merge_distance` dx become one particle with their mass at
  their centre of mass, with the velocity that keeps their momentum and their mean pressure,
  the closest pairs first, each particle in one pair at most.

The total mass and its centre stay as they are; a merge keeps the momentum, a fill changes it
by M (v_fit(q) - sum_c w_c v_c), the fit against the corners' own linear interpolation (second
order in the spacing in a smooth flow), and the kinetic energy by as little (docs/design-notes.md,
"Fills that keep the centre of mass").

Each rank proposes the candidates it owns (a triangle belongs to the owner of its lowest-id
corner, a pair to the owner of its lower id) and decides them with the ranks around it only
(parallel.ordered: the greedy rule in one global order, in rounds with the peers), so 1 and N
ranks add and remove the same particles with the same new permanent ids (state.next_id
onwards: a new particle's id is its place among all new ones in the order of the choice).
"""
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..domain import image_shifts
from ..geometry import FLUID, nearest_wall
from ..kernels import get as kernels
from ..kernels.taylor import value_weights
from ..parallel import global_count
from ..parallel.ordered import TAKEN, decide_in_order, peer_candidates, positions_in_order
from ..surface import SURFACE_TOLERANCE, beyond_surface
from ..view import circumcircles
from .base import Part

FILL_SHARE = 0.25  # of its corners' mass together goes to the particle that fills a hole
MAX_GIVEN = 0.5  # the most of its mass a corner gives


class Hole(NamedTuple):
    """A hole this rank found: where its particle goes, its gap (the distance to the nearest
    particle), its triangle's corner ids in increasing order and the point's barycentric
    coordinates in that order."""

    point: np.ndarray
    gap: float
    corners: tuple
    weights: np.ndarray


class Fill(NamedTuple):
    """A hole chosen to be filled, the rank that found it (it makes the new particle), and the
    new particle's place among all chosen fills (its id; -1 for a peer's)."""

    hole: Hole
    rank: int
    order: int


@dataclass(frozen=True)
class Thresholds:
    """The thresholds, in spacings, and how often (steps) the cloud is managed."""

    every: int
    fill_gap: float
    fill_edge: float
    merge_distance: float


class Management(Part):
    """Every `every` steps (and before the first), before the particles move."""

    name = "management"
    physical = False
    stages = {"before_move": "management"}

    def __init__(self, comm, thresholds, physics, lines):
        self.comm = comm
        self.thresholds = thresholds
        self.physics = physics
        self.lines = lines  # walls and open boundaries: no new particle near or behind them

    @classmethod
    def from_scene(cls, scene, setup):
        m = scene.management
        if not m["enabled"]:
            return None
        thresholds = Thresholds(every=m["every"], fill_gap=m["fill_gap"],
                                fill_edge=m["fill_edge"], merge_distance=m["merge_distance"])
        return cls(setup.comm, thresholds, setup.physics, scene.walls + scene.boundaries)

    def halo_width(self):
        """How far ghosts must reach for the triangles and gaps of an owned particle."""
        return (self.thresholds.fill_edge + self.thresholds.fill_gap) * self.physics.spacing

    def before_move(self, state, views):
        if state.step % self.thresholds.every:
            return {}
        changes = self.apply(state, views.current(state))
        views.forget()
        return {"particles_added": changes.added, "particles_removed": changes.removed}

    def apply(self, state, view):
        """Fill the holes and merge the crowded pairs of `state` now (collective); `view` is
        the view of the positions as they are. Returns the Changes."""
        return manage(self.comm, state, view, self.thresholds, self.physics, self.lines)


@dataclass
class Changes:
    added: int = 0
    removed: int = 0


def manage(comm, state, local, settings, physics, walls):
    """Fill the holes and merge the crowded pairs of `state` in place (collective); `local` is
    the view (ghosts, neighbours) of the positions the state has now; `walls`: the walls and
    open boundaries no new particle may be near or behind. Returns the Changes."""
    dx = physics.spacing
    x_l = local.x
    ids_l = local.ids
    fluid_l = local.fluid_l
    surface_l = local.extend(state["free_surface"])
    normal_l = local.extend(state["normal"])
    v_l, p_l = local.extend(state["v"]), local.extend(state["p"])

    domain = physics.domain
    m_l = local.extend(state["mass"])
    peers = local.peers(peer_distance(settings) * dx)
    pair_reach, fill_reach = (r * dx for r in send_distances(settings))
    pairs, where = _merge_candidates(x_l, ids_l, fluid_l, state.n, settings.merge_distance * dx)
    lows = x_l[[where[c[1:]][0] for c in pairs]].reshape(-1, x_l.shape[1])
    pairs = _choose_pairs(comm, peers, pairs,
                          {q: np.flatnonzero(local.near_box(lows, q, pair_reach)) for q in peers})
    merging = {i for pair in pairs for i in pair}
    # a hole's point is farther than fill_gap dx from its corners: its circumradius is larger
    large = local.large_triangles(settings.fill_gap * dx)
    holes = _fill_candidates(x_l, large, ids_l, fluid_l, surface_l, normal_l, state.n, settings,
                             dx, walls, domain)
    points = np.array([hole.point for hole in holes], dtype=np.float64).reshape(-1, x_l.shape[1])
    fills, added = _choose_fills(
        comm, peers, holes, {q: np.flatnonzero(local.near_box(points, q, fill_reach))
                             for q in peers},
        settings.fill_gap * dx, widest_gap(settings) * dx, merging, domain)

    arrays = state.arrays
    # each id's first local index: the owned particle where this rank owns it
    local_index = {int(i): k for k, i in reversed(list(enumerate(ids_l)))} if pairs or fills \
        else {}
    for pair in pairs:
        if pair in where:  # the lower id is owned here: it becomes the pair
            a, b = where[pair]  # b: the local copy (a ghost, maybe an image) next to a
            _merge_into(arrays, a, b, x_l, v_l, p_l, m_l, surface_l)
    if domain is not None:  # a merged centre with an image beyond the seam
        arrays["x"] = domain.wrap(arrays["x"])
    gone = np.isin(state["ids"], np.array([high for _, high in pairs], dtype=np.int64))
    removed = global_count(comm, gone)

    new_mass = {}  # order -> the mass of this rank's new particles
    for fill in fills:  # the corners give the new particle its mass
        corners = fill.hole.corners
        owned = [0 <= local_index.get(corner, -1) < state.n for corner in corners]
        if not any(owned) and fill.rank != comm.rank:
            continue  # neither a corner nor the fill is this rank's
        # the fill's other corners are local here: within fill_edge of an owned one
        shares = _mass_shares(fill.hole, m_l, local_index)
        for corner, share, own in zip(corners, shares, owned):
            if own:
                arrays["mass"][local_index[corner]] -= share
        if fill.rank == comm.rank:
            new_mass[fill.order] = shares.sum()
    mine = sorted((f for f in fills if f.rank == comm.rank), key=lambda f: f.order)
    new_x = np.array([f.hole.point for f in mine], dtype=np.float64).reshape(-1, 2)
    new_ids = np.array([state.next_id + f.order for f in mine], dtype=np.int64)
    new_v, new_p = _interpolate(new_x, x_l, fluid_l, v_l, p_l, physics)
    new_m = np.array([new_mass[f.order] for f in mine])
    if domain is not None:  # a hole beside the seam, found among the images
        new_x = domain.wrap(new_x)
    n_new = len(new_x)
    extra = {"x": new_x, "v": new_v, "p": new_p, "ids": new_ids, "mass": new_m.reshape(n_new),
             "kind": np.full(n_new, FLUID, dtype=arrays["kind"].dtype),
             "normal": np.zeros((n_new, 2)), "free_surface": np.zeros(n_new, dtype=bool),
             "curvature": np.zeros(n_new)}
    state.keep(~gone)
    state.append(extra)
    state.next_id += added
    return Changes(added=added, removed=removed)


def _mass_shares(hole, m_l, local_index):
    """The masses the corners of a Hole give its new particle: FILL_SHARE of theirs together, M,
    in the proportions of the point's barycentric coordinates w_c (so that the mass given is
    centred on the point, sum_c share_c x_c = M q) among the corners that have mass (a wall
    corner has none: the others' w_c are scaled to sum to 1), and none more than MAX_GIVEN of
    its own (a light corner gives that much, and the new particle is lighter by the rest)."""
    m = np.array([m_l[local_index[c]] for c in hole.corners])
    w = np.where(m > 0, hole.weights, 0.0)
    if not w.sum() > 0:  # the point lies on the edge of massless corners
        return FILL_SHARE * m
    return np.minimum(w / w.sum() * FILL_SHARE * m.sum(), MAX_GIVEN * m)


def widest_gap(settings):
    """In spacings, the largest gap a fill's point can have: it lies within fill_edge / sqrt(3)
    of each corner of its triangle (the circumradius of an acute triangle is at most its longest
    edge over sqrt(3); an obtuse one's point is the middle of its longest edge)."""
    return settings.fill_edge / np.sqrt(3.0)


def send_distances(settings):
    """In spacings, (pairs, fills): how near a rank's box another's candidates must lie to bear
    on its own or its particles. A rank's fills' points lie within widest_gap of its box; two
    points conflict within fill_gap, and a fill takes mass from its corners (within widest_gap
    of its point). A pair, placed at its owned particle, bears on another through a shared
    particle (2 merge_distance), removes its other particle (merge_distance) and holds back a
    fill with a merging corner (fill_edge + merge_distance)."""
    t = settings
    return (max(2 * t.merge_distance, t.fill_edge + t.merge_distance) * (1 + 1e-9),
            (widest_gap(t) + t.fill_gap) * (1 + 1e-9))


def peer_distance(settings):
    """In spacings, how near the boxes of the ranks whose candidates can bear on this rank's
    come: a pair's owned particle lies in its owner's box, a fill's point within widest_gap of
    it (send_distances)."""
    pairs, fills = send_distances(settings)
    return max(pairs, fills + widest_gap(settings))


def _merge_into(arrays, a, b, x_l, v_l, p_l, m_l, surface_l):
    """Particle a (owned) becomes the pair (a, b): their mass, their centre of mass and the
    velocity that keeps their momentum, their mean pressure."""
    mass = m_l[a] + m_l[b]
    wa, wb = (m_l[a] / mass, m_l[b] / mass) if mass > 0 else (0.5, 0.5)
    arrays["x"][a] = wa * x_l[a] + wb * x_l[b]
    arrays["v"][a] = wa * v_l[a] + wb * v_l[b]
    arrays["p"][a] = 0.5 * (p_l[a] + p_l[b])
    arrays["mass"][a] = mass
    arrays["free_surface"][a] |= surface_l[b]


def _fill_candidates(x_l, triangles, ids_l, fluid_l, surface_l, normal_l, n_owned, settings, dx,
                     walls, domain=None):
    """The Holes this rank owns. A point
    beyond the tangent line of a free-surface corner, (q - x_s) . n_s > SURFACE_TOLERANCE dx,
    is outside the fluid (the cusps where two drops meet) and is no hole."""
    if fluid_l.sum() < 3 or not len(triangles):
        return []
    # Corners in id order, so every rank computes the same numbers for the same triangle.
    order = np.argsort(ids_l[triangles], axis=1)
    triangles = np.take_along_axis(triangles, order, axis=1)
    owned = triangles[:, 0] < n_owned  # the lowest-id corner is owned here
    bulk = fluid_l[triangles] & ~surface_l[triangles]
    useful = owned & bulk.any(axis=1)
    triangles = triangles[useful]
    c = x_l[triangles]
    edges = np.stack([np.linalg.norm(c[:, b] - c[:, a], axis=1)
                      for a, b in ((1, 2), (2, 0), (0, 1))], axis=1)
    short = (edges < settings.fill_edge * dx).all(axis=1)
    triangles, c, edges = triangles[short], c[short], edges[short]
    if not len(triangles):
        return []
    points, _ = circumcircles(c)
    squared = edges ** 2
    longest = np.argmax(edges, axis=1)
    obtuse = 2 * squared.max(axis=1) > squared.sum(axis=1)
    rows = np.arange(len(c))
    middle = 0.5 * (c[rows, (longest + 1) % 3] + c[rows, (longest + 2) % 3])
    points = np.where(obtuse[:, None], middle, points)
    # a point's gap is at most its distance to a corner: the others can be no hole
    far = np.linalg.norm(c - points[:, None, :], axis=2).min(axis=1) > settings.fill_gap * dx
    triangles, c, points = triangles[far], c[far], points[far]
    inside = ~beyond_surface(points, c, surface_l[triangles] & fluid_l[triangles],
                             normal_l[triangles], SURFACE_TOLERANCE * dx)
    gap, _ = cKDTree(x_l).query(points)
    hole = inside & (gap > settings.fill_gap * dx)
    if walls and hole.any():
        side, distance, _ = nearest_wall(walls, points, domain)
        hole &= (side < 0) & (distance > 0.5 * dx)
    keys = ids_l[triangles]
    hole = np.flatnonzero(hole)
    weights = barycentric(points[hole], c[hole])
    return [Hole(points[k], float(gap[k]), tuple(int(i) for i in keys[k]), w)
            for k, w in zip(hole, weights)]


def barycentric(points, corners):
    """(t, 3) barycentric coordinates of `points` (t, 2) in their triangles (t, 3, 2): q =
    sum_c w_c x_c, sum_c w_c = 1 (clipped to [0, 1] against round-off: the points lie in or on
    their triangles)."""
    a, b = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    r = points - corners[:, 0]
    det = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    l1 = (r[:, 0] * b[:, 1] - r[:, 1] * b[:, 0]) / det
    l2 = (a[:, 0] * r[:, 1] - a[:, 1] * r[:, 0]) / det
    w = np.clip(np.stack([1 - l1 - l2, l1, l2], axis=1), 0.0, 1.0)
    return w / w.sum(axis=1, keepdims=True)


def _choose_fills(comm, peers, candidates, wanted, separation, widest_gap, merging=(),
                  domain=None):
    """(the Fills chosen among this rank's candidate Holes and those its peers sent, the number
    chosen on all ranks) (collective).
    The rule, the same on every rank count: the largest gaps first (ties by key, then by rank and
    index), none within `separation` of one chosen before (the nearest periodic image's distance
    in a periodic domain), none with a corner in a pair that merges now (the next pass fills
    it); `order`, a chosen fill's place among all chosen ones (-1 for a peer's), makes its id.
    Each rank decides its own with its peers' (parallel.ordered; wanted[q]: the indices of its
    own that peer q may need); the gaps lie in (separation, widest_gap]."""
    own = (np.array([c.point for c in candidates], dtype=np.float64).reshape(-1, 2),
           np.array([c.gap for c in candidates], dtype=np.float64),
           np.array([c.corners for c in candidates], dtype=np.int64).reshape(-1, 3),
           np.array([c.weights for c in candidates], dtype=np.float64).reshape(-1, 3))
    theirs = peer_candidates(comm, peers, own, wanted)
    n_own = len(own[1])
    parts = [(comm.rank, own, np.arange(n_own))] + [(q, *theirs[q]) for q in peers]
    points, gaps, keys, weights = (np.concatenate([part[k] for _, part, _ in parts])
                                   for k in range(4))
    ranks, index, received = _provenance(parts)
    rounded = np.array([round(float(g), 12) for g in gaps])
    place = np.empty(len(gaps), dtype=np.int64)
    place[np.lexsort((index, ranks, keys[:, 2], keys[:, 1], keys[:, 0], -rounded))] = \
        np.arange(len(gaps))
    close = _close_pairs(points, separation, domain)
    close = np.concatenate([close, close[:, ::-1]])  # (i, j) both ways
    before = close[(close[:, 0] < n_own) & (place[close[:, 1]] < place[close[:, 0]])]
    before = before[np.argsort(before[:, 0], kind="stable")]
    earlier = np.split(before[:, 1], np.searchsorted(before[:, 0], np.arange(1, n_own)))
    blocked = np.isin(keys[:n_own], np.fromiter(merging, np.int64, len(merging))).any(axis=1)
    status = decide_in_order(comm, np.argsort(place[:n_own]), earlier, blocked, wanted, received)
    chosen = np.flatnonzero(status == TAKEN)
    mine = chosen[chosen < n_own]
    order, added = positions_in_order(
        comm, [-rounded[mine], keys[mine, 0], keys[mine, 1], keys[mine, 2]], -widest_gap,
        -separation)
    orders = dict(zip(mine.tolist(), order.tolist()))
    return [Fill(Hole(points[k], float(gaps[k]), tuple(int(i) for i in keys[k]), weights[k]),
                 int(ranks[k]), orders.get(int(k), -1)) for k in chosen], added


def _provenance(parts):
    """(owner rank, index at the owner, {peer: indices among the known}) of the known
    candidates, the parts [(rank, arrays, indices at the rank)] concatenated in order."""
    ranks = np.concatenate([np.full(len(at), q, dtype=np.int64) for q, _, at in parts])
    index = np.concatenate([np.asarray(at, dtype=np.int64) for _, _, at in parts])
    ends = np.cumsum([len(at) for _, _, at in parts])
    received = {q: np.arange(end - len(at), end) for (q, _, at), end in zip(parts[1:], ends[1:])}
    return ranks, index, received


def _close_pairs(points, separation, domain=None):
    """(pairs, 2) of the indices i < j of the points closer than `separation` (the nearest
    periodic image's distance in a periodic domain), each pair once."""
    if len(points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tree = cKDTree(points)
    reach = separation * (1 + 1e-9)  # a superset; the distances are taken again below
    found = [tree.query_pairs(reach, output_type="ndarray").astype(np.int64)]
    for shift in image_shifts(domain, 2)[1:]:
        near = tree.query_ball_point(points + shift, reach)
        i = np.repeat(np.arange(len(points)), [len(n) for n in near])
        found.append(np.stack([i, np.concatenate([np.asarray(n, np.int64) for n in near])], 1))
    pairs = np.unique(np.sort(np.concatenate(found), axis=1), axis=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    offset = (lambda d: d) if domain is None else domain.nearest_image
    d = offset(points[pairs[:, 1]] - points[pairs[:, 0]])
    return pairs[np.hypot(d[:, 0], d[:, 1]) < separation]


def _merge_candidates(x_l, ids_l, fluid_l, n_owned, distance):
    """([(distance, low id, high id)], {(low id, high id): (a, b)}) of the fluid pairs closer
    than `distance` whose lower id is owned here, with the local indices of the owned particle
    a and of its partner b (in a periodic domain the partner's image beside a)."""
    fluid = np.flatnonzero(fluid_l)
    if len(fluid) < 2:
        return [], {}
    pairs = cKDTree(x_l[fluid]).query_pairs(distance, output_type="ndarray")
    if not len(pairs):
        return [], {}
    a, b = fluid[pairs[:, 0]], fluid[pairs[:, 1]]
    swap = ids_l[a] > ids_l[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    owned = a < n_owned
    d = np.linalg.norm(x_l[a] - x_l[b], axis=1)
    mine = np.flatnonzero(owned)
    where = {(int(ids_l[a[k]]), int(ids_l[b[k]])): (int(a[k]), int(b[k])) for k in mine}
    return [(float(d[k]), int(ids_l[a[k]]), int(ids_l[b[k]])) for k in mine], where


def _choose_pairs(comm, peers, candidates, wanted):
    """[(low id, high id)] of the pairs chosen among this rank's candidates [(distance, low id,
    high id)] and those its peers sent (wanted[q]: the indices of its own that peer q may need)
    (collective): the closest first (ties by ids), each particle in one pair at most, the same on
    every rank count (parallel.ordered)."""
    own = (np.array([c[0] for c in candidates], dtype=np.float64),
           np.array([c[1:] for c in candidates], dtype=np.int64).reshape(-1, 2))
    theirs = peer_candidates(comm, peers, own, wanted)
    parts = [(comm.rank, own, np.arange(len(candidates)))] + [(q, *theirs[q]) for q in peers]
    known = [(float(d), int(low), int(high)) for _, (ds, lh), _ in parts
             for d, (low, high) in zip(ds, lh)]
    _, _, received = _provenance(parts)
    place = {k: n for n, k in enumerate(sorted(range(len(known)), key=lambda k: known[k]))}
    holding = {}  # particle id -> the known pairs that hold it
    for k, (_, low, high) in enumerate(known):
        holding.setdefault(low, []).append(k)
        holding.setdefault(high, []).append(k)
    n_own = len(candidates)
    earlier = [np.array([j for i in known[k][1:] for j in holding[i] if place[j] < place[k]],
                        dtype=np.int64) for k in range(n_own)]
    sequence = sorted(range(n_own), key=lambda k: place[k])
    status = decide_in_order(comm, sequence, earlier, np.zeros(n_own, dtype=bool), wanted,
                             received)
    return [known[k][1:] for k in np.flatnonzero(status == TAKEN)]


def _interpolate(points, x_l, fluid_l, v_l, p_l, physics):
    """v and p at `points` by the weighted linear least-squares fit f(y) = f0 + g.(y - x) of the
    fluid particles within h (the weighted mean of them where the fit is degenerate), all points
    at once (taylor.value_weights)."""
    n = len(points)
    fluid = np.flatnonzero(fluid_l)
    ptr, idx = kernels().neighbours_of(x_l[fluid], points.reshape(-1, 2), physics.h)
    owner = np.repeat(np.arange(n), np.diff(ptr))
    neighbour = fluid[idx]
    d = (x_l[neighbour] - points[owner]) / physics.h
    c = value_weights(d, owner, n, physics.alpha, physics.fallback_eigenvalue)
    value = np.zeros((n, 3))
    np.add.at(value, owner, c[:, None] * np.column_stack([v_l[neighbour], p_l[neighbour]]))
    return value[:, :2], value[:, 2]
