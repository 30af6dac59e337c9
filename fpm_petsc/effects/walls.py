"""Solid walls: polylines of boundary particles at rest, with the fluid on their left.

- No fluid particle ends a move closer than a quarter spacing to a wall or behind it: it is
  pushed back along the wall's normal and loses its velocity into the wall.
- A wall particle takes part in a step only where at least MIN_FLUID_NEIGHBOURS of its
  neighbours are bulk (not free-surface) fluid, the fluid has reached it (its nearest fluid
  particle is within WALL_CONTACT spacings or not on the free surface: a surface that near
  meets the wall, effects/free_surface.py) and no empty test circle fits on it on the fluid
  side (the free surface meets the wall there); the others leave every stencil. Giving such
  walls p0 instead contradicts hydrostatics (a tank at rest sank at its top corners), and
  letting them take part made the floor ahead of a front a pressure source
  (docs/design-notes.md).
- Its pressure row is the Neumann row dp/dn = (rho / dt) (v* - v_wall) . n = rho g . n.
- In the viscous term a no-slip wall is at rest and a free-slip wall carries the tangential
  part of the weighted mean velocity of its fluid neighbours; in div v* it carries that (or
  rest) plus the tangential part of the fluid's increment v* - v beside it, plus dt g . n along
  its normal (with the fluid's whole v* on no-slip walls the channel's flow spread by 2.4%;
  with the walls at rest for the increment too, a column at rest missed hydrostatics by 14%).
"""
import numpy as np

from ..geometry import FLUID, WALL, nearest_wall, wall_id_starts
from ..parallel import first_given, global_any, global_count
from ..surface import WALL_CONTACT, detect
from ..wls import NEUMANN
from .base import Part

MIN_FLUID_NEIGHBOURS = 3  # bulk fluid neighbours a boundary particle needs to take part
CLEARANCE = 0.25  # spacings: no fluid particle ends a move closer to a wall


def covered_by_fluid(state, view):
    """Owned particles with at least MIN_FLUID_NEIGHBOURS fluid neighbours that are not on the
    free surface (collective: exchanges the flags)."""
    bulk_l = view.fluid_l & ~view.extend(state["free_surface"])
    return view.count_neighbours(bulk_l) >= MIN_FLUID_NEIGHBOURS


def reached_by_fluid(state, view, spacing):
    """Owned wall particles whose nearest fluid neighbour is closer than WALL_CONTACT spacings
    or not on the free surface (collective: exchanges the surface flags): where only a surface
    farther than that faces a wall, gas lies between them. Before, a block flying at a wall was
    braked from two spacings away, its bulk's stencils meeting the wall at rest across the gas,
    and lost 10% of its kinetic energy before it touched (docs/design-notes.md, "Meeting a
    wall"). A random fill's gaps along a wall are bulk fluid, not surface, and stay reached. A
    wall particle with no fluid within h is not reached (nor covered_by_fluid)."""
    surface_l = view.extend(state["free_surface"])
    nbrs = view.neighbours
    nearest, distance = nbrs.nearest(view.x, nbrs.entries_to(state["kind"] == WALL,
                                                              view.fluid_l))
    return (nearest >= 0) & ((distance < WALL_CONTACT * spacing) | ~surface_l[nearest])


def tangential(vectors, normals):
    """The part of each vector along its particle's tangent: v - (v . n) n."""
    return vectors - np.einsum("ij,ij->i", vectors, normals)[:, None] * normals


class Walls(Part):
    name = "walls"
    stages = {"after_move": "move", "inactive": "walls"}

    def __init__(self, comm, walls, id_starts, physics, beta, free_surface):
        self.comm = comm
        self.walls = walls
        self.id_starts = id_starts  # wall w owns the ids [id_starts[w], id_starts[w + 1])
        self.free_slip = np.array([w.condition == "free-slip" for w in walls])
        self.physics = physics
        self.beta = beta
        self.free_surface = free_surface  # whether the fluid has one (walls can be exposed)

    @classmethod
    def from_scene(cls, scene, setup):
        if not scene.walls:
            return None
        return cls(setup.comm, scene.walls, wall_id_starts(scene), setup.physics,
                   scene.particles["surface_circle"], not setup.enclosed)

    def _slipping(self, state):
        """The owned particles of free-slip walls."""
        slipping = np.zeros(state.n, dtype=bool)
        walls = np.flatnonzero(state["kind"] == WALL)
        wall_of = np.searchsorted(self.id_starts, state["ids"][walls], side="right") - 1
        slipping[walls] = self.free_slip[wall_of]
        return slipping

    def after_move(self, state):
        """Push the fluid particles that came within CLEARANCE spacings of a wall, or behind
        it, back along the wall normal; their velocity into the wall is removed. Returns the
        number pushed on all ranks (collective)."""
        fluid = np.flatnonzero(state["kind"] == FLUID)
        x, v = state["x"], state["v"]
        behind, _, normal = nearest_wall(self.walls, x[fluid], self.physics.domain)
        limit = -CLEARANCE * self.physics.spacing
        push = behind > limit
        k = fluid[push]
        x[k] -= (behind[push] - limit)[:, None] * normal[push]
        vn = np.einsum("ij,ij->i", v[k], normal[push])
        v[k] -= np.maximum(vn, 0.0)[:, None] * normal[push]
        return {"particles_clamped": global_count(self.comm, push)}

    def inactive(self, state, view):
        active = covered_by_fluid(state, view) & reached_by_fluid(state, view,
                                                                  self.physics.spacing)
        active &= ~self._exposed(state, view)
        return (state["kind"] == WALL) & ~active

    def _exposed(self, state, view):
        """Owned wall particles on which an empty test circle fits on the fluid side (the free
        surface meets the wall there); none without a free surface. No margin from the walls'
        lines here (unlike the free-surface test): with one, the dam break (seed 7) lost a
        particle through the floor at t = 0.094."""
        exposed = np.zeros(state.n, dtype=bool)
        rows = np.flatnonzero(state["kind"] == WALL)
        if self.free_surface and len(rows):
            exposed[rows] = detect(view.x, rows, view.fluid_l, ~view.fluid_l, view.normal,
                                   self.beta * self.physics.h)
        return exposed

    def viscous_velocity(self, flow, v):
        if self.free_slip.any():
            slipping = self._slipping(flow.state)
            v[slipping] = tangential(flow.fluid_mean("velocity"), flow.state["normal"])[slipping]

    def divergence_velocity(self, flow, v_div):
        state = flow.state
        walls = state["kind"] == WALL
        n = state["normal"]
        own = state["v"]
        if self.free_slip.any():
            slipping = self._slipping(state)
            own = np.where(slipping[:, None], tangential(flow.fluid_mean("velocity"), n), own)
        v_div[walls] = (own + tangential(flow.fluid_mean("increment"), n)
                        + flow.dt * flow.normal_acceleration[:, None] * n)[walls]

    def pressure_conditions(self, flow, conditions):
        conditions.row_kind[(flow.state["kind"] == WALL) & flow.view.active] = NEUMANN

    def health(self, state):
        """A fluid particle farther from the walls' bounding box than its size escaped."""
        points = np.concatenate([np.array(w.polyline) for w in self.walls])
        lo, hi = points.min(axis=0), points.max(axis=0)
        margin = (hi - lo).max()
        x = state["x"]
        out = (state["kind"] == FLUID) & ((x < lo - margin) | (x > hi + margin)).any(axis=1)
        if not global_any(self.comm, out.any()):  # every step: one allreduce, no allgather
            return None
        text = None
        if out.any():
            k = int(np.flatnonzero(out)[0])
            text = f"particle {int(state['ids'][k])} at ({x[k, 0]:.6g}, {x[k, 1]:.6g})"
        return f"{first_given(self.comm, text)} escaped every wall"
