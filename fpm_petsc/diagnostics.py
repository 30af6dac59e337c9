"""The per-step rows of diagnostics.csv (docs/scenes.md), reduced over all ranks.

The volume is the area of the fluid's Delaunay triangles (fluid_triangles), the skin beyond
the free-surface particles (the outer half of each one's cell of a spacing squared) and a spacing
squared for a particle in none (fluid_volume). Each particle carries its mass m_i
(start.weigh: rho times its own first volume, particle_volumes: its Voronoi share of them;
particle management moves mass between particles and keeps the total). With them:

    momentum P = sum m_i v_i, kinetic energy K = sum m_i |v_i|^2 / 2,
    angular momentum L = sum m_i (r_i x v_i), r_i = x_i - (sum m_i x_i) / (sum m_i),
    potential energy U = -sum m_i g . (x_i + dt v_i / 2) (zero at x = 0): the step moves the
    particles with the velocity of the step before, x^{n+1} = x^n + dt v^n, then updates the
    velocity at x^{n+1}: symplectic Euler, whose energy is kept (a free fall's exactly) with the
    potential taken halfway along the next move; at x^{n+1} itself the total energy of a
    collapsing column rose by dt^2 |g|^2 / 2 per unit mass every step (0.2% of a metre-scale
    dam break's by t = 0.4 s at dt = 1 ms, docs/design-notes.md),
    surface energy S = sigma * (length of the free surface through its particles,
    surface_length: every row, no triangulation),
    total energy E = K + U + S; dissipated energy D = int Phi dt with the viscous dissipation
    Phi = sum (m_i / rho) 2 mu D_i : D_i (D the strain rate; the viscosity part gives 2 mu D : D).

Without viscosity, impacts or numerical losses E + D stays at its first value; the run's summary
reports how far it rose above it.
"""
import numpy as np

from .geometry import FLUID
from .parallel import global_maxima, global_sum
from .surface import SURFACE_TOLERANCE, beyond_surface
from .view import circumcircles

COLUMNS = ("step", "time", "dt", "n_fluid", "n_free_surface", "kinetic_energy", "max_speed",
           "mean_pressure", "momentum_x", "momentum_y", "angular_momentum", "x_min", "x_max",
           "y_min", "y_max", "front_x", "volume", "pressure_iterations", "pressure_residual",
           "viscous_iterations",
           "fallback_rows", "particles_added", "particles_removed", "particles_entered",
           "particles_left", "particles_clamped", "filter_damping", "potential_energy",
           "surface_energy", "dissipated_energy", "total_energy", "divergence_max",
           "divergence_rms", "wall_seconds", "viscous_work", "volume_corrected", "thin_rows",
           "extrapolating_rows")
FRONT_NEIGHBOURS = 5  # front_x counts fluid particles with at least this many fluid neighbours
TANGENT_CONE = 0.5  # cos 60 degrees: surface_length's segments lie this near the tangent
VOLUME_EDGE = 3.0  # Delaunay triangles with every edge below this many spacings count as fluid
# a triangle below this share of spacing^2 whose circumcircle reaches beyond the halo (radius
# above VOLUME_EDGE / 2 spacings) is left out: only some rank counts find it (fluid_triangles)
SLIVER = 0.01
_EDGES = ((0, 1), (1, 2), (2, 0))


def measure(comm, state, view, physics, gravity=None, sigma=0.0, dissipation=None, dt=0.0,
            held=None, viscous_work=0.0):
    """The physical columns for the owned particles of all ranks (collective), with `view` the
    step's view of the positions the state now has; gravity (a vector or None), sigma and this
    rank's share of the viscous dissipation rate (viscosity.dissipation_share, or None) for the
    energies. The dissipation rate Phi is returned as "dissipation_rate" (not a column: the run
    integrates it into dissipated_energy), the fluid's mass as "mass", the step's viscous work
    (this rank's share `viscous_work`, viscosity.viscous_work_share) summed over the ranks as
    "viscous_work_step" (the run adds it up into viscous_work). dt: the step's. held:
    the geometry column of an earlier row ("volume") to use instead of measuring it (geometry:
    a Delaunay triangulation, a third of a step's cost)."""
    fluid = state["kind"] == FLUID
    x, v, p = state["x"][fluid], state["v"][fluid], state["p"][fluid]
    mass = state["mass"][fluid]
    # the potential energy halfway along the next move (see the module's docstring)
    potential = -mass @ ((x + 0.5 * dt * v) @ gravity) if gravity is not None else 0.0
    local = np.concatenate([[len(x), mass.sum(), 0.5 * mass @ (v * v).sum(axis=1), potential,
                             p.sum(), 0.0 if dissipation is None else dissipation,
                             viscous_work],
                            mass @ v if len(v) else np.zeros(2),
                            mass @ x if len(x) else np.zeros(2),
                            _periodic_sums(x, mass, physics.domain)])
    sums = global_sum(comm, local)  # one reduction for every sum
    n, total_mass, kinetic, potential, pressure, rate, work = int(round(sums[0])), *sums[1:7]
    momentum, centre = sums[7:9], sums[9:11] / max(sums[1], 1e-300)
    r = _offsets_from_centre(x, centre, sums[11:], physics.domain)
    surface = sigma * global_sum(comm, surface_length(state, view)) if sigma > 0 else 0.0
    shape = held if held is not None else geometry(comm, state, view, physics.spacing)
    fluid_neighbours = view.count_neighbours(view.fluid_l)[fluid]
    front = x[fluid_neighbours >= FRONT_NEIGHBOURS, 0]
    largest = global_maxima(comm, [np.linalg.norm(v, axis=1), x[:, 0], x[:, 1], front,
                                   -x[:, 0], -x[:, 1]])
    return {
        "n_fluid": n,
        "kinetic_energy": kinetic,
        "max_speed": max(largest[0], 0.0),
        "mean_pressure": pressure / max(n, 1),
        "momentum_x": float(momentum[0]), "momentum_y": float(momentum[1]),
        "angular_momentum": global_sum(comm, mass @ (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])),
        "x_min": -largest[4], "x_max": largest[1], "y_min": -largest[5], "y_max": largest[2],
        "front_x": largest[3] if np.isfinite(largest[3]) else np.nan,
        "volume": shape["volume"], "lone_volume": shape["lone_volume"],
        "potential_energy": potential,
        "surface_energy": surface,
        "total_energy": kinetic + potential + surface,
        "dissipation_rate": rate, "viscous_work_step": work, "mass": total_mass,
    }


def geometry(comm, state, view, spacing):
    """The column measured on the fluid's Delaunay triangles, "volume", and "lone_volume", its
    part of the particles in no triangle (fluid_volume; not a column: the health check's
    scattered cloud), measured once per view (collective)."""
    def measured():
        triangles, areas = fluid_triangles(state, view, spacing)
        volume, lone = fluid_volume(comm, state, view, triangles, areas, spacing)
        return {"volume": volume, "lone_volume": lone}

    return view.derived("geometry", measured)


def _periodic_sums(x, mass, domain):
    """This rank's sum m sin t and sum m cos t per periodic direction, t = 2 pi (x - lo) / L
    (none without a periodic direction)."""
    if domain is None:
        return np.zeros(0)
    periodic = np.flatnonzero(domain.periodic)
    turn = 2 * np.pi * (x[:, periodic] - np.array(domain.lo)[periodic]) / domain.period[periodic]
    return np.concatenate([mass @ np.sin(turn), mass @ np.cos(turn)])


def _offsets_from_centre(x, centre, periodic_sums, domain):
    """x - c for the fluid's centre of mass c = sum m x / M, and in a periodic direction
    (period L from lo) the circular mean c = lo + L atan2(sum m sin t, sum m cos t) / (2 pi)
    (the sums over all ranks: _periodic_sums), with the offsets in their minimum-image form
    (|x - c| <= L / 2)."""
    if domain is None:
        return x - centre
    periodic = np.flatnonzero(domain.periodic)
    angle = np.arctan2(periodic_sums[:len(periodic)], periodic_sums[len(periodic):])
    centre = centre.copy()
    centre[periodic] = np.array(domain.lo)[periodic] + domain.period[periodic] * angle / (2 * np.pi)
    return domain.nearest_image(x - centre)


def fluid_triangles(state, view, spacing):
    """(triangles, areas) of the local Delaunay triangles of the fluid and boundary particles
    that count as fluid: a fluid corner, every edge below VOLUME_EDGE spacings, not a sliver
    (below SLIVER spacing^2) whose circle reaches beyond the halo (a circumradius above half of
    VOLUME_EDGE spacings: such a sliver of 5e-8 counted on 2 ranks and not on 1, where a particle
    in its circle was seen), and the centre not beyond the tangent of a free-surface corner
    (gas, as in the cusp where two drops meet). The boundary particles close the strip between a
    wall and the first fluid layer (without them a box of 0.1 x 0.2 at spacing 0.0042 measured
    0.01844, with them 0.02006) (collective: exchanges the surface flags and normals)."""
    surface_l = view.extend(state["free_surface"]) & view.fluid_l
    normal_l = view.extend(state["normal"])
    tri = view.triangles(0.5 * VOLUME_EDGE * spacing)
    corners = view.x[tri]
    edges = np.stack([np.linalg.norm(corners[:, a] - corners[:, b], axis=1) for a, b in _EDGES],
                     axis=1)
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    areas = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                         - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))
    sliver = (areas < SLIVER * spacing ** 2) & \
        ~(circumcircles(corners)[1] <= 0.5 * VOLUME_EDGE * spacing)
    keep = (edges < VOLUME_EDGE * spacing).all(axis=1) & view.fluid_l[tri].any(axis=1) & ~sliver
    keep &= ~beyond_surface(corners.mean(axis=1), corners, surface_l[tri], normal_l[tri],
                            SURFACE_TOLERANCE * spacing)
    return tri[keep], areas[keep]


def boundary_share(corners, fluid, normals, ids, spacing):
    """The share of each triangle that the volume counts: 1 with fluid corners only; with a
    boundary corner, the part within half a spacing of its farthest fluid corner from that
    boundary, d >= d_max - spacing / 2 with d = (x_b - x) . n_b (n_b the boundary's normal out
    of the fluid, d > 0 on the fluid side; of two boundary corners, the one of lower permanent
    id, so that every rank picks the same at a tank's corner, where the normals differ: the
    first in Qhull's order gave the paper's dam break a volume 3e-4 apart on 1 and 2 ranks,
    from one triangle): the fluid reaches half a spacing beyond its particles toward a wall, as
    toward the gas (the skin of fluid_volume). Counted whole, the strip of a block that met a
    wall 1.5 spacings away added 4.5% to its volume at once (docs/design-notes.md, "Meeting a
    wall"). The masses (particle_volumes) take the whole strips: a lattice starts a spacing
    from its walls, and with them the masses sum to rho times the bodies' areas. Every
    triangle has a fluid corner (fluid_triangles)."""
    share = np.ones(len(corners))
    boundary = ~fluid.all(axis=1)
    if not boundary.any():
        return share
    k = np.flatnonzero(boundary)
    first = np.argmin(np.where(fluid[k], np.iinfo(np.int64).max, ids[k]), axis=1)
    origin, normal = corners[k, first], normals[k, first]
    d = np.einsum("tkd,td->tk", origin[:, None, :] - corners[k], normal)
    farthest = np.where(fluid[k], d, -np.inf).max(axis=1)
    share[k] = _share_above(np.sort(d, axis=1), farthest - 0.5 * spacing)
    return share


def _share_above(d, level):
    """The share of a triangle where the linear function with corner values d (sorted,
    (t, 3)) is at least `level`."""
    d1, d2, d3 = d[:, 0], d[:, 1], d[:, 2]
    tiny = np.finfo(float).tiny
    below_mid = (level - d1) ** 2 / np.maximum((d2 - d1) * (d3 - d1), tiny)
    above_mid = (d3 - level) ** 2 / np.maximum((d3 - d1) * (d3 - d2), tiny)
    return np.select([level <= d1, level >= d3, level <= d2],
                     [1.0, 0.0, 1.0 - below_mid], above_mid)


def surface_length(state, view):
    """This rank's share of the free surface's length, sum_i (d_i^+ + d_i^-) / 2 over the owned
    free-surface particles: d^+- the distance to the nearest free-surface neighbour j on either
    side of the particle's tangent t_i = (-n_y, n_x), the segment within TANGENT_CONE of the
    tangent of the mean normal n_i + n_j (with i's own tangent, a wedge's tip particle, its
    neighbours 80 degrees off it, counted nothing and the wedge's surface energy rose 1.1% as
    the tip rounded) and on the same side of the fluid (n_i . n_j > 0); 0 on a side with none
    (where the surface meets a wall). It needs no triangulation, and two surfaces add nothing
    until their flags say they have met (the Delaunay edges bridged the gap first: a
    collision's surface energy jumped 3% in the step before contact)."""
    surface_l = view.extend(state["free_surface"]) & view.fluid_l
    normal_l = view.extend(state["normal"])
    nbrs = view.neighbours
    pairs = nbrs.entries_to(surface_l[:nbrs.n_rows], surface_l)  # the few rows' entries
    rows, idx = nbrs.rows()[pairs], nbrs.idx[pairs]
    n_i = normal_l[rows]
    d = view.x[idx] - view.x[rows]
    along = n_i[:, 0] * d[:, 1] - n_i[:, 1] * d[:, 0]  # d . t_i: the side of i
    mean = n_i + normal_l[idx]  # the surface's normal between i and j
    across = mean[:, 0] * d[:, 1] - mean[:, 1] * d[:, 0]
    segment = ((np.einsum("ij,ij->i", n_i, normal_l[idx]) > 0.0)
               & (np.abs(across) >= TANGENT_CONE * np.linalg.norm(d, axis=1)
                  * np.linalg.norm(mean, axis=1)))
    length = 0.0
    for side in (along >= 0.0, along < 0.0):
        keep = np.zeros(len(nbrs.idx), dtype=bool)
        keep[pairs[segment & side]] = True
        nearest, distance = nbrs.nearest(view.x, keep)
        length += distance[nearest >= 0].sum()
    return 0.5 * length


def fluid_volume(comm, state, view, triangles, areas, spacing):
    """(the fluid's volume, its lone particles' part): the area of the fluid triangles (each
    counted by the owner of its lowest-id corner; of those with a boundary corner, the
    boundary_share), the skin beyond the free surface and spacing^2 for each fluid particle in
    no fluid triangle (a droplet of one particle, a filament one particle thick: 68 of the
    1,621 particles of the rotating square's arms at omega t = 8 counted nothing before)
    (collective). The skin is the outer half of each free-surface particle's cell of
    spacing^2, spacing^2 / 2 a particle (in a fluid triangle): the cells keep their area as
    the surface stretches, so an area-preserving stretch keeps the skin, where half a spacing
    times the surface's length grew with the length (+1.72% for a lattice disk stretched to
    an aspect ratio of 2.7, docs/design-notes.md, "The volume measure"). Without a skin, two
    surfaces that meet added the width of the gap between them at once (3.4% of two colliding
    unit blocks)."""
    lowest = triangles[np.arange(len(triangles)), np.argmin(view.ids[triangles], axis=1)]
    share = boundary_share(view.x[triangles], view.fluid_l[triangles], view.normal[triangles],
                           view.ids[triangles], spacing)
    in_triangle = np.zeros(len(view.x), dtype=bool)
    in_triangle[triangles[view.fluid_l[triangles]]] = True
    fluid = view.fluid_l[:state.n]  # the owned ones
    lone = np.count_nonzero(fluid & ~in_triangle[:state.n])
    skin = np.count_nonzero(fluid & in_triangle[:state.n] & state["free_surface"])
    sums = global_sum(comm, np.array([(share * areas)[lowest < state.n].sum()
                                      + 0.5 * spacing ** 2 * skin, lone * spacing ** 2]))
    return sums[0] + sums[1], sums[1]


def voronoi_shares(corners, areas):
    """Each corner's share of its triangle (n x 3, the rows summing to the areas): the part of
    the triangle nearest to it (Meyer et al. 2003), (|ab|^2 cot C + |ac|^2 cot B) / 8 for
    corner a, with A/2 to an obtuse corner and A/4 to the other two of an obtuse triangle. The
    shares of a cell do not depend on how the Delaunay triangulation splits a cocircular
    quadrilateral: with a third of the area per corner instead, the particles of a square
    lattice weighed 2/3 to 4/3 h^2 as Qhull chose the diagonals, differently on 1 and 2 ranks."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    twice = np.maximum(2.0 * areas, np.finfo(float).tiny)
    cot = np.stack([np.einsum("ij,ij->i", q - p, r - p) / twice
                    for p, q, r in ((a, b, c), (b, c, a), (c, a, b))], axis=1)
    squared = np.stack([np.einsum("ij,ij->i", q - p, q - p)
                        for p, q in ((b, c), (c, a), (a, b))], axis=1)  # opposite corner k
    shares = np.stack([(squared[:, 2] * cot[:, 2] + squared[:, 1] * cot[:, 1]),
                       (squared[:, 0] * cot[:, 0] + squared[:, 2] * cot[:, 2]),
                       (squared[:, 1] * cot[:, 1] + squared[:, 0] * cot[:, 0])], axis=1) / 8.0
    obtuse = cot < 0.0
    fallback = np.where(obtuse, 0.5, 0.25) * areas[:, None]
    return np.where(obtuse.any(axis=1)[:, None], fallback, shares)


def particle_volumes(state, view, triangles, areas, spacing):
    """Each owned particle's volume: its Voronoi shares (voronoi_shares) of the fluid triangles
    it is a fluid corner of, the shares of a triangle's boundary corners given to its fluid
    corners in proportion; spacing^2 for a fluid particle in none (local). The skin of the
    free surface is left out: with it in the masses of the surface particles, the kinetic energy
    of two colliding inviscid blocks rose by 10% after the impact as the jets of surface
    particles sped up; without it, it stays within 1% (docs/design-notes.md)."""
    fluid_corner = view.fluid_l[triangles]
    shares = voronoi_shares(view.x[triangles], areas) * fluid_corner
    total = shares.sum(axis=1)
    shares *= np.where(total > 0.0, areas / np.where(total > 0.0, total, 1.0), 0.0)[:, None]
    owned = fluid_corner & (triangles < state.n)
    volumes = np.bincount(triangles[owned], weights=shares[owned], minlength=state.n)
    lone = (state["kind"] == FLUID) & (volumes == 0)
    volumes[lone] = spacing ** 2
    return volumes


class Invariants:
    """What a run keeps, over its rows: the largest changes from the first row of the volume,
    the momentum and the angular momentum, the largest rise of total + dissipated energy and of
    total energy + viscous work, and the volume correction's shares summed
    (for summary.json; rank-independent: every rank sees the same rows)."""

    def __init__(self):
        self.first = None
        self.worst = {"volume_change": 0.0, "momentum_change": 0.0,
                      "angular_momentum_change": 0.0, "energy_rise": 0.0,
                      "work_energy_rise": 0.0}
        self.smallest_dt = np.inf
        self.volume_corrected = 0.0

    def update(self, row):
        if self.first is None:
            self.first = dict(row)
        f, w = self.first, self.worst
        w["volume_change"] = max(w["volume_change"], abs(row["volume"] / f["volume"] - 1)
                                 if f["volume"] else 0.0)
        w["momentum_change"] = max(w["momentum_change"], float(np.hypot(
            row["momentum_x"] - f["momentum_x"], row["momentum_y"] - f["momentum_y"])))
        w["angular_momentum_change"] = max(w["angular_momentum_change"],
                                           abs(row["angular_momentum"] - f["angular_momentum"]))
        for rise, loss in (("energy_rise", "dissipated_energy"),
                           ("work_energy_rise", "viscous_work")):
            w[rise] = max(w[rise], row["total_energy"] + row[loss] - f["total_energy"] - f[loss])
        self.smallest_dt = min(self.smallest_dt, row["dt"])
        self.volume_corrected += row["volume_corrected"]

    def summary(self):
        out = dict(self.worst, smallest_dt=float(self.smallest_dt),
                   volume_corrected=self.volume_corrected)
        if self.first is not None:
            out.update(first_total_energy=self.first["total_energy"] +
                       self.first["dissipated_energy"],
                       first_momentum=float(np.hypot(self.first["momentum_x"],
                                                     self.first["momentum_y"])),
                       first_angular_momentum=self.first["angular_momentum"])
        return out
