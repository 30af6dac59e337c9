"""Outflow boundaries: fluid leaves through lines that carry a prescribed pressure.

A fluid particle that crosses an outflow line joins the outflow buffer: it takes the line's
pressure (a Dirichlet row, like the line's own particles, kept exactly) and moves on with the
velocity it had, so the fluid beside the line loses no neighbour at once; it is removed h
behind the line. Buffer particles take part in a step where bulk fluid covers them
(walls.covered_by_fluid) and carry the weighted mean velocity of their fluid neighbours into
the viscous term and div v* (dv/dn = 0).
"""
import numpy as np

from ..geometry import FLUID, OUTFLOW, nearest_wall
from ..parallel import global_count
from ..wls import DIRICHLET
from .base import Part
from .walls import covered_by_fluid


class Outflow(Part):
    name = "outflow"
    stages = {"after_move": "outflow", "inactive": "outflow"}
    keeps_volume = False

    def __init__(self, comm, lines, h):
        self.comm = comm
        self.lines = lines
        self.h = h

    @classmethod
    def from_scene(cls, scene, setup):
        lines = tuple(b for b in scene.boundaries if b.kind == "outflow")
        return cls(setup.comm, lines, setup.physics.h) if lines else None

    def after_move(self, state):
        return {"particles_left": drain_outflow(self.comm, state, self.lines, self.h)}

    def inactive(self, state, view):
        return (state["kind"] == OUTFLOW) & ~covered_by_fluid(state, view)

    def viscous_velocity(self, flow, v):
        buffer = flow.state["kind"] == OUTFLOW
        v[buffer] = flow.fluid_mean("velocity")[buffer]

    def divergence_velocity(self, flow, v_div):
        buffer = flow.state["kind"] == OUTFLOW
        v_div[buffer] = (flow.fluid_mean("velocity") + flow.fluid_mean("increment"))[buffer]

    def pressure_conditions(self, flow, conditions):
        buffer = flow.state["kind"] == OUTFLOW
        conditions.row_kind[buffer] = DIRICHLET
        conditions.dirichlet[buffer] = flow.state["p"][buffer]
        conditions.exact |= buffer  # the prescribed value never drifts


def drain_outflow(comm, state, outflows, h):
    """Fluid particles that crossed an outflow line join its buffer (outflow particles with the
    line's pressure, moving on with the velocity they had); buffer particles farther than h
    behind the line are removed (collective). Returns how many fluid particles left (crossed)
    on all ranks."""
    fluid = np.flatnonzero(state["kind"] == FLUID)
    sides = np.stack([nearest_wall([b], state["x"][fluid])[0] for b in outflows], axis=1) \
        if len(fluid) else np.zeros((0, len(outflows)))
    nearest = np.argmin(np.abs(sides), axis=1)
    crossed = sides[np.arange(len(fluid)), nearest] > 0
    pressure = np.array([b.pressure for b in outflows])
    state["kind"][fluid[crossed]] = OUTFLOW
    state["p"][fluid[crossed]] = pressure[nearest[crossed]]
    buffer = np.flatnonzero(state["kind"] == OUTFLOW)  # the line's own particles: side 0
    side, _, _ = nearest_wall(outflows, state["x"][buffer])
    gone = np.zeros(state.n, dtype=bool)
    gone[buffer[side > h]] = True
    state.keep(~gone)
    return global_count(comm, crossed)
