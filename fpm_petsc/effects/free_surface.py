"""The free surface: which fluid particles lie on it (the empty-circle test), their outward
normals, and their Dirichlet rows p = p0 (+ sigma kappa + the viscous normal stress, added by
those parts) in the pressure equation (Tiwari & Kuhnert section 3; docs/method.md, "Free
surface").

Only fluid particles block the test circle (radius beta h), and its centre must lie at least
WALL_MARGIN spacings on the fluid side of every wall's line. Every `detect_every` steps (and the
first) all fluid particles are tested, in between only those on or next to the last step's
surface. Surfaces stay apart until they touch: a particle that was on the surface keeps its
flag while no fluid particle lies within CONTACT spacings ahead of it and it comes at no
wall particle within WALL_CONTACT (surface.facing_walls; where the walls take part,
effects/walls.py), and on a run's first step each body is tested against its own particles.
"""
import numpy as np

from ..geometry import FLUID, WALL
from ..parallel import global_count
from ..surface import (WALL_CONTACT, across_surface, detect, facing_particles, facing_walls,
                       moment_normals)
from ..wls import DIRICHLET
from .base import Part

CONTACT = 1.2  # spacings: surfaces closer than this (ahead of a surface particle) have met
# spacings: the centres of the test circles stay this far inside the walls' lines (the gaps a
# random fill leaves along a wall are no free surface; docs/design-notes.md, free surface)
WALL_MARGIN = 1.0
# neighbours off the free surface a fluid particle needs for an interior pressure row (as a
# wall particle needs MIN_FLUID_NEIGHBOURS bulk fluid neighbours to take part)
MIN_HELD = 3


def thin_fluid(state, view):
    """Owned fluid particles off the free surface with fewer than MIN_HELD neighbours off it
    (bulk fluid or boundary particles that take part): a sheet one or two particles thick, whose
    floor's wall particles left the step (effects/walls.py), has nothing below its own particles
    but the gas-side surface, and their interior rows set a pressure level that nothing holds.
    They take the surface's Dirichlet row p = p0. Without it two particles of the metre-scale dam
    break's sheet along the floor, with one neighbour off the surface each, took 3.6e6 and 4.4e6 Pa
    in one step (the column's hydrostatic pressure is 2e4) and kicked their surface neighbours to
    110-143 m/s (docs/design-notes.md, "Fluid too thin to hold a pressure") (collective)."""
    surface = state["free_surface"]
    held = view.count_neighbours(~view.extend(surface))
    return (state["kind"] == FLUID) & ~surface & (held < MIN_HELD)


class FreeSurface(Part):
    name = "free_surface"
    stages = {"shape": "free_surface"}

    def __init__(self, comm, physics, beta, detect_every, body_starts):
        self.comm = comm
        self.physics = physics
        self.beta = beta
        self.detect_every = detect_every
        self.body_starts = body_starts  # first id of each body (and the end): the first test
        self._thin = np.zeros(0, dtype=bool)  # the last pressure solve's thin_fluid

    @classmethod
    def from_scene(cls, scene, setup):
        """Wherever some fluid is not enclosed by walls and boundaries."""
        if setup.enclosed:
            return None
        p = scene.particles
        return cls(setup.comm, setup.physics, p["surface_circle"], p["detect_every"],
                   setup.body_starts)

    def halo_width(self):
        return 2 * self.beta * self.physics.h  # the test looks this far

    def shape(self, state, view):
        """Flags and outward normals of the owned fluid particles on the free surface; the
        neighbour pairs the surface separates leave the lists (surface.across_surface): without
        that the stencils of two drops closer than h coupled them across the gas, and a
        collision gained 4% of its energy before the drops touched (docs/design-notes.md)."""
        ph = self.physics
        fluid = state["kind"] == FLUID
        if state.step % self.detect_every == 0:
            candidates = np.flatnonzero(fluid)
        else:
            near = view.count_neighbours(view.extend(state["free_surface"])) > 0
            candidates = np.flatnonzero(fluid & (near | state["free_surface"]))
        surface = np.zeros(state.n, dtype=bool)
        for rows, blocks in self._detection_groups(state, candidates, view):
            flags = detect(view.x, rows, blocks, ~view.fluid_l, view.normal, self.beta * ph.h,
                           wall_margin=WALL_MARGIN * ph.spacing)
            surface[rows[flags]] = True
        surface |= self._still_apart(state, view, surface)
        normals = moment_normals(view.x, view.neighbours, view.fluid_l, ph.h, ph.alpha,
                                 rows=surface)
        state.arrays["free_surface"] = surface
        state.arrays["normal"] = np.where(surface[:, None], normals,
                                          np.where(fluid[:, None], 0.0, state["normal"]))
        view.leave_out(across_surface(view.x, view.neighbours, view.fluid_l,
                                      view.extend(surface), view.extend(state["normal"])))

    def _detection_groups(self, state, candidates, view):
        """(rows, blocking particles) of the empty-circle test: all candidates against all fluid,
        except on a run's first step with several bodies, when each body's particles are tested
        against their own body (and particles made since): bodies given apart are apart, however
        close, until they touch (see _still_apart)."""
        starts = self.body_starts
        if state.step > 0 or starts is None or len(starts) <= 2:
            return [(candidates, view.fluid_l)]
        body_l = np.searchsorted(starts, view.ids, side="right") - 1
        body_l[view.ids >= starts[-1]] = -1  # made after the start: any body
        body = body_l[:state.n][candidates]
        groups = [(candidates[body == b], view.fluid_l & ((body_l == b) | (body_l == -1)))
                  for b in range(len(starts) - 1)]
        return groups + [(candidates[body == -1], view.fluid_l)]

    def _still_apart(self, state, view, surface):
        """Last step's surface particles that the test circle now misses, but with no fluid
        particle nearer than CONTACT spacings ahead of them (in the 60-degree cone around their
        last normal): another surface approaches, and two surfaces stay apart until they touch.
        Without this, two drops coupled across a gap as wide as the test circle (1.5 h) and kept
        the gas lens between them (the off-centre collision grew by 3%)."""
        rows = np.flatnonzero(state["free_surface"] & ~surface & (state["kind"] == FLUID))
        kept = np.zeros(state.n, dtype=bool)
        dx, normals = self.physics.spacing, state["normal"][rows]
        apart = ~(facing_particles(view.x, rows, normals, view.fluid_l, CONTACT * dx)
                  | facing_walls(view.x, rows, normals, state["v"][rows], view.kind == WALL,
                                 view.normal, WALL_CONTACT * dx))
        kept[rows[apart]] = True
        return kept

    def pressure_conditions(self, flow, conditions):
        """Dirichlet rows on the free surface and on the fluid too thin to hold a pressure of
        its own (thin_fluid)."""
        surface = flow.state["free_surface"]
        self._thin = thin_fluid(flow.state, flow.view)
        conditions.row_kind[surface | self._thin] = DIRICHLET

    def report(self, state, info):
        info.n_free_surface = global_count(self.comm, state["free_surface"])
        info.thin_rows = global_count(self.comm, self._thin)
