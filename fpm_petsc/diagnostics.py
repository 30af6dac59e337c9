"""The per-step rows of diagnostics.csv (docs/scenes.md), reduced over all ranks."""
import numpy as np

from .geometry import FLUID
from .surface import SURFACE_TOLERANCE, beyond_surface
from .parallel import global_max, global_min, global_sum

COLUMNS = ("step", "time", "dt", "n_fluid", "n_free_surface", "kinetic_energy", "max_speed",
           "mean_pressure", "momentum_x", "momentum_y", "angular_momentum", "x_min", "x_max",
           "y_min", "y_max", "front_x", "volume", "pressure_iterations", "pressure_residual",
           "fallback_rows", "particles_added", "particles_removed", "particles_entered",
           "particles_left", "wall_seconds")
FRONT_NEIGHBOURS = 5  # front_x counts fluid particles with at least this many fluid neighbours
VOLUME_EDGE = 3.0  # Delaunay triangles with every edge below this many spacings count as fluid


def measure(comm, state, local, physics):
    """The physical columns for the owned particles of all ranks (collective), with `local` the
    step's view (ghosts, neighbours) of the positions the state now has. Each fluid particle
    carries the mass rho * volume / n_fluid (particles added and removed keep the total)."""
    fluid = state["kind"] == FLUID
    x, v, p = state["x"][fluid], state["v"][fluid], state["p"][fluid]
    n = global_sum(comm, len(x))
    front, volume = _front_and_volume(comm, state, local, physics, fluid)
    mass = physics.rho * volume / max(n, 1)
    momentum = global_sum(comm, mass * v.sum(axis=0) if len(v) else np.zeros(2))
    r = _offsets_from_centre(comm, x, n, physics.domain)
    row = {
        "n_fluid": int(n),
        "kinetic_energy": global_sum(comm, 0.5 * mass * (v * v).sum()),
        "max_speed": global_max(comm, np.linalg.norm(v, axis=1), empty=0.0),
        "mean_pressure": global_sum(comm, p.sum()) / max(n, 1),
        "momentum_x": float(momentum[0]), "momentum_y": float(momentum[1]),
        "angular_momentum": global_sum(comm, mass * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]).sum()),
        "x_min": global_min(comm, x[:, 0]), "x_max": global_max(comm, x[:, 0]),
        "y_min": global_min(comm, x[:, 1]), "y_max": global_max(comm, x[:, 1]),
        "front_x": front, "volume": volume,
    }
    return row


def _offsets_from_centre(comm, x, n, domain):
    """x - c for the fluid's centre c: the mean position, and in a periodic direction (period L
    from lo) the circular mean c = lo + L atan2(sum sin t, sum cos t) / (2 pi), t = 2 pi (x - lo)
    / L, with the offsets in their minimum-image form (|x - c| <= L / 2) (collective)."""
    centre = global_sum(comm, x.sum(axis=0) if len(x) else np.zeros(2)) / max(n, 1)
    if domain is None:
        return x - centre
    periodic = np.flatnonzero(domain.periodic)
    turn = 2 * np.pi * (x[:, periodic] - np.array(domain.lo)[periodic]) / domain.period[periodic]
    sums = global_sum(comm, np.concatenate([np.sin(turn).sum(axis=0), np.cos(turn).sum(axis=0)]))
    angle = np.arctan2(sums[:len(periodic)], sums[len(periodic):])
    centre[periodic] = np.array(domain.lo)[periodic] + domain.period[periodic] * angle / (2 * np.pi)
    return domain.nearest_image(x - centre)


def _front_and_volume(comm, state, local, physics, fluid):
    """front_x: the largest x of fluid particles with >= 5 fluid neighbours within h; volume:
    the area of the Delaunay triangles of the fluid and boundary particles that have a fluid
    corner and all edges below 3 spacings, each counted by the rank that owns its lowest-id
    corner, unless the triangle's centre lies beyond the tangent of a free-surface corner (gas,
    as in the cusp where two drops meet). The boundary particles close the strip between a wall
    and the first fluid layer (without them a box of 0.1 x 0.2 at spacing 0.0042 measured
    0.01844, with them 0.02006)."""
    fluid_neighbours = local.count_neighbours(local.fluid_l)
    x = state["x"][fluid]
    bulk = fluid_neighbours[fluid] >= FRONT_NEIGHBOURS
    x_l = local.x
    ids_l = local.ids
    front = global_max(comm, x[bulk, 0], empty=np.nan)
    area = 0.0
    if len(x_l) >= 3 and local.fluid_l.any():
        tri = local.triangles()
        corners = x_l[tri]
        edges = np.stack([np.linalg.norm(corners[:, a] - corners[:, b], axis=1)
                          for a, b in ((0, 1), (1, 2), (2, 0))], axis=1)
        short = (edges < VOLUME_EDGE * physics.spacing).all(axis=1)
        first = np.argmin(ids_l[tri], axis=1)
        mine = tri[np.arange(len(tri)), first] < state.n
        surface_l = local.extend(state["free_surface"])[tri] & local.fluid_l[tri]
        gas = beyond_surface(corners.mean(axis=1), corners, surface_l,
                             local.extend(state["normal"])[tri],
                             SURFACE_TOLERANCE * physics.spacing)
        keep = short & mine & local.fluid_l[tri].any(axis=1) & ~gas
        a, b, c = corners[keep, 0], corners[keep, 1], corners[keep, 2]
        area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                            - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])).sum()
    return front, global_sum(comm, area)
