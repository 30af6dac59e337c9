"""One step's view of the particles on their new positions: the ghosts, the local (owned +
ghost) arrays and the neighbour lists, with what several parts of the step derive from them
(computed once per view)."""
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Delaunay, QhullError

from . import wls
from .domain import image_shifts
from .geometry import FLUID
from .kernels import get as kernels
from .kernels.taylor import weight
from .neighbours import Neighbours, find_neighbours
from .parallel import Halo
from .parallel.decomposition import distance_to_box


JITTER = 1e-6  # of h: id_jitter's largest displacement
# large_triangles(r) keeps the circumradii above LARGE r (the jitter moves a circumradius by far
# less than 1%) and triangulates the rims of empty discs of RIM r (a margin for round-off).
LARGE, RIM = 0.99, 0.98
# triangles() takes the stars' triangles of circumradius below (1 + SLACK) r and triangulates
# the cells reaching beyond (1 - SLACK) r, then splits them at r by one formula (circumcircles)
SLACK = 1e-9


def id_jitter(ids, h):
    """A displacement of at most JITTER h per point that depends on its permanent id alone (the
    same on every rank): ((a, b) / 2^32 - 1/2) JITTER h, a and b the top 32 bits of two
    splitmix64 hashes of the id, so that neighbouring ids move independently (a multiplicative
    hash moved consecutive ids alike to 1e-5 of JITTER h, and four of them on a circle stayed
    on it to round-off)."""
    k = np.asarray(ids).astype(np.uint64)
    with np.errstate(over="ignore"):
        hashes = [_splitmix64(k + np.uint64(stream) * np.uint64(0x9E3779B97F4A7C15))
                  >> np.uint64(32) for stream in (1, 2)]
    return (np.stack(hashes, axis=1) / 2.0 ** 32 - 0.5) * (JITTER * h)


def _splitmix64(z):
    """The splitmix64 finaliser of the uint64 array z (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@dataclass
class LocalView:
    """halo, local positions, kinds, normals and permanent ids (owned first, then ghosts), the
    neighbour lists of the owned particles and which of them take part in the step (`active`:
    boundary particles that no bulk fluid covers do not)."""

    halo: Halo
    x: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    ids: np.ndarray
    neighbours: Neighbours
    active: np.ndarray
    fluid_l: np.ndarray
    decomposition: object  # the distribution it was built on (the ranks' boxes)
    domain: object  # the periodic domain, or None
    _derived: dict = field(default_factory=dict)  # what is computed once per view (derived)

    @classmethod
    def build(cls, comm, decomposition, state, h, width, domain=None):
        """The view of `state` with neighbours within h and ghosts within `width` >= h of an
        owned particle, periodic images among them in a periodic `domain` (collective)."""
        halo = Halo.build(comm, decomposition, state["x"], state["ids"], width, domain=domain)
        x_l = np.concatenate([state["x"], halo.ghost_x])
        kind_l = halo.extend(state["kind"])
        return cls(halo=halo, x=x_l, kind=kind_l, normal=halo.extend(state["normal"]),
                   ids=np.concatenate([state["ids"], halo.ghost_ids]),
                   neighbours=find_neighbours(x_l, state.n, h),
                   active=np.ones(state.n, dtype=bool), fluid_l=kind_l == FLUID,
                   decomposition=decomposition, domain=domain)

    @property
    def n_owned(self):
        return self.neighbours.n_rows

    def extend(self, owned):
        """The owned values followed by the ghosts' (collective)."""
        return self.halo.extend(owned)

    def destroy(self):
        self.halo.destroy()

    def peers(self, distance):
        """The other ranks whose boxes come within `distance` of this rank's (periodic images
        too): every rank that can own a particle that near an owned one (local)."""
        rank = self.halo.comm.rank
        shifts = image_shifts(self.domain, self.decomposition.dim)
        near = self.decomposition.neighbour_ranks(rank, distance, shifts, self.domain)
        return [int(q) for q in near if q != rank]

    def near_box(self, points, rank, distance):
        """Which of `points` (n, dim) lie within `distance` of the box of `rank`, under one of
        the periodic image shifts (local)."""
        box = self.derived("boxes", lambda: self.decomposition.boxes(self.domain))[rank]
        points = np.asarray(points).reshape(-1, self.decomposition.dim)
        return np.logical_or.reduce([distance_to_box(points + s, box) <= distance for s in
                                     image_shifts(self.domain, self.decomposition.dim)])

    def deactivate(self, inactive):
        """The owned particles of the mask `inactive` leave the step: out of every neighbour
        list, not active (collective: exchanges the mask)."""
        self.active = ~inactive
        active_l = self.extend(self.active)
        if not active_l.all():
            self._replace(self.neighbours.among(active_l))

    def leave_out(self, pairs):
        """Remove the neighbour entries marked in `pairs` (a mask over the lists' idx)."""
        if pairs.any():  # most steps: the lists and what derives from them stand
            self._replace(self.neighbours.subset(~pairs))

    def _replace(self, neighbours):
        self.neighbours = neighbours
        for of_the_old_lists in ("fluid_weights", "fluid_fit", "fluid_clear_of_boundaries"):
            self._derived.pop(of_the_old_lists, None)

    def count_neighbours(self, local_mask):
        """How many neighbours of each owned particle are marked in the local mask."""
        return self.neighbours.count_marked(local_mask)

    def fluid_clear_of_boundaries(self):
        """The owned fluid particles with no wall, inflow or outflow particle among their
        neighbours (computed once per view)."""
        return self.derived("fluid_clear_of_boundaries", lambda: self.fluid_l[:self.n_owned]
                            & (self.count_neighbours(~self.fluid_l) == 0))

    def fluid_weights(self, h, alpha):
        """(row, neighbour, weight, row total) of the neighbour entries of the owned boundary
        (not fluid) particles, the weight w(r) for fluid neighbours and 0 for the others,
        computed once per view."""
        def weights():
            nbrs = self.neighbours
            boundary = np.flatnonzero(~self.fluid_l[:self.n_owned])  # their own entries only
            entries, owner = nbrs.entries(boundary)
            rows, idx = boundary[owner], nbrs.idx[entries]
            d = self.x[idx] - self.x[rows]
            w = weight((d * d).sum(axis=1) / h ** 2, alpha) * self.fluid_l[idx]
            return rows, idx, w, np.bincount(rows, weights=w, minlength=nbrs.n_rows)

        return self.derived("fluid_weights", weights)

    def fluid_mean(self, values_l, h, alpha):
        """The weighted mean sum_j w_ij v_j / sum_j w_ij of each owned boundary particle's
        fluid neighbours' local values (n_local, dim); 0 on the fluid particles, which no
        part asks for."""
        rows, idx, w, total = self.fluid_weights(h, alpha)
        return np.stack([np.bincount(rows, weights=w * values_l[idx, a], minlength=len(total))
                         for a in range(values_l.shape[1])], axis=1) / \
            np.maximum(total, 1e-300)[:, None]

    def fluid_neighbours(self, rows=None):
        """The neighbour lists with the fluid particles only (of the given rows only, a mask;
        the others left empty)."""
        nbrs = self.neighbours
        if rows is None:
            return nbrs.among(self.fluid_l)
        return nbrs.subset(nbrs.entries_to(rows, self.fluid_l))

    def fluid_fit(self, h, alpha, stencil_quality, weak):
        """The FluidFit of this view's owned fluid particles (computed once): rows whose fluid
        neighbourhood's quality (the stencils' min_eig where every neighbour is fluid) is below
        `weak` are not good, and only the good rows are fitted."""
        def fit():
            fluid = self.fluid_l[:self.n_owned]
            good = fluid & (stencil_quality >= weak)
            mixed = fluid & ~self.fluid_clear_of_boundaries()
            if mixed.any():  # the quality of the fluid part of the mixed neighbourhoods
                quality = wls.stencil_quality(self.x, self.fluid_neighbours(mixed), h,
                                              alpha=alpha, eig_cap=weak)
                good[mixed] = quality[mixed] >= weak
            values = wls.fit_values(self.x, self.neighbours, h, alpha=alpha, rows=good,
                                    among=self.fluid_l)
            return FluidFit(values=values, good=good)

        return self.derived("fluid_fit", fit)

    def derived(self, key, compute):
        """compute(), the first time `key` is asked of this view; the same value after (the
        volume's geometry, which the diagnostics row and the next step's volume correction
        both measure on the kept view; the triangles, the fluid weights and fit). Collective
        where compute is: every rank asks alike."""
        if key not in self._derived:
            self._derived[key] = compute()
        return self._derived[key]

    def triangles(self, radius):
        """The Delaunay triangles of the local particles with an owned corner (corner indices,
        each in increasing order), computed once: those of circumradius at most `radius` from
        the owned particles' stars (kernels' delaunay_stars over the particles within 2 radius:
        the ghosts must reach that far), the larger ones by triangulating only the particles
        whose Voronoi cell reaches farther (every corner of such a triangle) and keeping the
        triangles with no particle inside their circle. At 1e5 particles the diagnostics'
        stage 1.2 -> 0.6 us a particle a step against Qhull's of every particle
        (docs/benchmark.md). The points are moved by
        id_jitter, so that four cocircular ones (every cell of a lattice) are split the same way
        on every rank: split by Qhull's choice, a lattice box's volume, which counts each
        triangle on the rank of its lowest-id corner, measured 1.21 on 2 ranks against 1.20 on
        one (two triangles counted twice at the ranks' seam)."""
        def triangulated():
            moved, n_owned = self._moved(), self.n_owned
            ptr, idx = kernels().neighbours(moved, len(moved), 2.0 * radius)
            reach, small = kernels().delaunay_stars(moved, ptr, idx, len(moved), n_owned,
                                                    (1.0 + SLACK) * radius,
                                                    (1.0 - SLACK) * radius)
            small = np.sort(small.astype(np.int64), axis=1)
            small = small[circumcircles(moved[small])[1] <= radius]
            rim = np.flatnonzero(reach)
            large = _empty_circles(moved, np.sort(rim[_delaunay(moved[rim])], axis=1), radius,
                                   rim, (1.0 - SLACK) * radius)
            return np.concatenate([small, large[(large < n_owned).any(axis=1)]])

        return self.derived("triangles", triangulated)

    def large_triangles(self, radius):
        """The Delaunay triangles of the local particles whose circumradius exceeds LARGE radius
        (so every one whose circumradius, of the points moved or not, exceeds radius), without
        triangulating every particle: a corner of such a triangle is on the rim of an empty
        disc (its circumdisc), that is, its Voronoi cell reaches farther than that from it, so
        only the particles whose cell reaches farther than RIM radius are triangulated (the
        kernels' delaunay_stars on the neighbours within 2 RIM radius: a cell from some of the
        neighbours holds the true one, so no such particle is missed), and of their triangles
        those with no particle inside the circumcircle are the triangles of all the particles.
        Particle management's holes are such triangles (at 99,150 particles, 0.9 s a pass for
        every triangle)."""
        moved = self._moved()
        n = len(moved)
        if n < 3:
            return np.zeros((0, 3), dtype=np.int64)
        rim_radius = RIM * radius
        ptr, idx = kernels().neighbours(moved, n, 2.0 * rim_radius)
        reach, _ = kernels().delaunay_stars(moved, ptr, idx, n, 0, rim_radius, rim_radius)
        rim = np.flatnonzero(reach)
        return _empty_circles(moved, rim[_delaunay(moved[rim])], LARGE * radius, rim, rim_radius)

    def _moved(self):
        return self.x + id_jitter(self.ids, self.neighbours.radius)


def _empty_circles(points, triangles, radius, rim, reach):
    """Of the Delaunay triangles (corner indices into points) of the points `rim`, those whose
    Voronoi cells reach farther than `reach` (below `radius`; the others' cells lie within
    `reach` of them), the triangles whose circumradius exceeds `radius` and whose circumcircle
    holds none of the points: Delaunay triangles of all of them. Such a circle holds no rim
    point, so it holds a point iff the point nearest its centre is one of the others, whose cell
    holds the centre and lies within `reach`: iff one of the others lies within `reach` of the
    centre. A fixed-radius search of the others (kernels' neighbours_of) in place of the
    nearest point among all of them (a KD-tree of every point: 48-73 ms a call at 1e5
    particles; design-notes.md)."""
    centre, circumradius = circumcircles(points[triangles])
    large = circumradius > radius
    triangles, centre = triangles[large], centre[large]
    if not len(triangles):
        return triangles
    others = np.ones(len(points), dtype=bool)
    others[rim] = False
    ptr, _ = kernels().neighbours_of(points[others], centre, reach)
    return triangles[np.diff(ptr) == 0]


def _delaunay(points):
    """The Delaunay triangles (corner indices) of the points; none where there are fewer than
    three or all lie on a line."""
    try:
        if len(points) >= 3:
            return Delaunay(points).simplices
    except QhullError:
        pass
    return np.zeros((0, 3), dtype=np.int64)


def circumcircles(corners):
    """(centres, radii) of the circles through the triangles' corners (t, 3, 2)."""
    a, b = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    d = 2 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    aa, bb = (a * a).sum(axis=1), (b * b).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.stack([(b[:, 1] * aa - a[:, 1] * bb) / d,
                           (a[:, 0] * bb - b[:, 0] * aa) / d], axis=1)
    return corners[:, 0] + offset, np.hypot(offset[:, 0], offset[:, 1])


@dataclass(frozen=True)
class FluidFit:
    """The second-order WLS fit of each owned fluid particle's value through its fluid
    neighbours: values (n_owned x n_local, wls.fit_values; zero rows where not good) and good
    (the fluid rows whose fluid neighbourhood's moment matrix is not weak)."""

    values: object
    good: np.ndarray
