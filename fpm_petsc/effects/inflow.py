"""Inflow boundaries: fluid enters through a moving buffer behind each inflow line.

Behind the line lies a buffer of inflow particles in layers a spacing dx apart
(geometry.inflow_layers: as deep as a stencil, h), moving with the prescribed velocity, so the
fluid beside the line sees prescribed velocities over a whole stencil. A buffer particle that
crosses the line becomes fluid. The last particle of each buffer row (none behind it within
1.5 dx) gets a new one a spacing behind it once it is more than a spacing nearer the line than
the buffer's back, so the rows enter at the spacing they have. New permanent ids follow
state.next_id in the order of the ids of the particles they follow. Buffer particles take part
in a step where bulk fluid covers them (walls.covered_by_fluid), with the Neumann pressure row
of a wall, dp/dn = rho g . n, and their own velocity in the viscous term and in div v*.
"""
import numpy as np
from scipy.spatial import cKDTree

from ..geometry import FLUID, INFLOW, inflow_layers, nearest_wall
from ..parallel import gathered_values, global_count
from ..wls import NEUMANN
from .base import Part
from .walls import covered_by_fluid


class Inflow(Part):
    name = "inflow"
    stages = {"before_move": "inflow", "inactive": "inflow"}
    keeps_volume = False

    def __init__(self, comm, lines, physics):
        self.comm = comm
        self.lines = lines
        self.spacing = physics.spacing
        self.layers = inflow_layers(physics.h, physics.spacing)

    @classmethod
    def from_scene(cls, scene, setup):
        lines = tuple(b for b in scene.boundaries if b.kind == "inflow")
        return cls(setup.comm, lines, setup.physics) if lines else None

    def before_move(self, state, views):
        entered = feed_inflow(self.comm, state, views.current(state), self.lines, self.layers,
                              self.spacing)
        views.forget()
        return {"particles_entered": entered}

    def inactive(self, state, view):
        return (state["kind"] == INFLOW) & ~covered_by_fluid(state, view)

    def viscous_velocity(self, flow, v):
        buffer = flow.state["kind"] == INFLOW
        v[buffer] = flow.state["v"][buffer]

    def divergence_velocity(self, flow, v_div):
        state = flow.state
        buffer = state["kind"] == INFLOW
        pushed = flow.dt * flow.normal_acceleration[:, None] * state["normal"]
        v_div[buffer] = (state["v"] + pushed)[buffer]

    def pressure_conditions(self, flow, conditions):
        conditions.row_kind[(flow.state["kind"] == INFLOW) & flow.view.active] = NEUMANN


def feed_inflow(comm, state, view, inflows, layers, spacing):
    """Turn the buffer particles that crossed an inflow line into fluid and add a buffer particle
    behind each row that has moved on by a spacing (collective); `view` is the view (ghosts) of
    the positions the state has now. Returns how many particles became fluid on all ranks."""
    dx = spacing
    buffer = np.flatnonzero(state["kind"] == INFLOW)
    side, _, _ = nearest_wall(inflows, state["x"][buffer])  # > 0: behind the line
    entered = buffer[side < 0]
    room = (side >= 0) & (side < (layers - 1) * dx - dx * (1 - 1e-9))
    feeders = buffer[room][_last_of_their_rows(view, buffer[room], dx)]
    keys = state["ids"][feeders]
    order = np.sort(gathered_values(comm, keys))
    arrays = state.arrays
    extra = {name: values[feeders].copy() for name, values in arrays.items()}
    extra["x"] = arrays["x"][feeders] + dx * arrays["normal"][feeders]
    extra["ids"] = (state.next_id + np.searchsorted(order, keys)).astype(np.int64)
    arrays["kind"][entered] = FLUID
    arrays["normal"][entered] = 0.0
    state.append(extra)
    state.next_id += len(order)
    return global_count(comm, len(entered))


def _last_of_their_rows(view, rows, dx):
    """True for the owned buffer particles with no buffer particle (owned or ghost) 0.5-1.5 dx
    behind them in their row."""
    buffer = np.flatnonzero(view.kind == INFLOW)
    last = np.ones(len(rows), dtype=bool)
    if not len(rows):
        return last
    near = cKDTree(view.x[buffer]).query_ball_point(view.x[rows], 1.5 * dx)
    for k, (i, found) in enumerate(zip(rows, near)):
        n = view.normal[i]
        d = view.x[buffer[found]] - view.x[i]
        behind, lateral = d @ n, np.abs(d @ np.array([-n[1], n[0]]))
        last[k] = not ((behind > 0.5 * dx) & (lateral < 0.5 * dx)).any()
    return last
