"""Open boundaries: fluid enters through a moving inflow buffer and leaves through outflow lines.

Inflow: behind the inflow line lies a buffer of inflow particles in layers a spacing dx apart
(geometry.inflow_layers: as deep as a stencil, h), moving with the prescribed velocity; the fluid
beside the line therefore sees prescribed velocities over a whole stencil. A buffer particle that
crosses the line becomes fluid. The last particle of each buffer row (none behind it within
1.5 dx) gets a new one a spacing behind it once it is more than a spacing nearer the line than
the buffer's back, so the rows enter at the spacing they have.
Outflow: a fluid particle that crosses an outflow line joins the outflow buffer: it takes the
line's pressure (a Dirichlet row, like the line's own particles) and moves on with the velocity
it had, so the fluid beside the line loses no neighbour at once; it is removed h behind the line.
New permanent ids follow state.next_id in the order of the ids of the particles they follow.
"""
import numpy as np
from scipy.spatial import cKDTree

from .geometry import FLUID, INFLOW, OUTFLOW, nearest_wall


def feed_inflow(comm, state, local, inflows, layers, spacing):
    """Turn the buffer particles that crossed an inflow line into fluid and add a buffer particle
    behind each row that has moved on by a spacing (collective); `local` is the view (ghosts) of
    the positions the state has now. Returns how many particles became fluid on all ranks."""
    dx = spacing
    buffer = np.flatnonzero(state["kind"] == INFLOW)
    side, _, _ = nearest_wall(inflows, state["x"][buffer])  # > 0: behind the line
    entered = buffer[side < 0]
    room = (side >= 0) & (side < (layers - 1) * dx - dx * (1 - 1e-9))
    feeders = buffer[room][_last_of_their_rows(local, buffer[room], dx)]
    keys = state["ids"][feeders]
    order = np.sort(np.concatenate(comm.allgather(keys)))
    arrays = state.arrays
    extra = {name: values[feeders].copy() for name, values in arrays.items()}
    extra["x"] = arrays["x"][feeders] + dx * arrays["normal"][feeders]
    extra["ids"] = (state.next_id + np.searchsorted(order, keys)).astype(np.int64)
    arrays["kind"][entered] = FLUID
    arrays["normal"][entered] = 0.0
    state.arrays = {name: np.concatenate([values, extra[name]]) for name, values in arrays.items()}
    state.next_id += len(order)
    return int(comm.allreduce(len(entered)))


def _last_of_their_rows(local, rows, dx):
    """True for the owned buffer particles with no buffer particle (owned or ghost) 0.5-1.5 dx
    behind them in their row."""
    buffer = np.flatnonzero(local.kind == INFLOW)
    last = np.ones(len(rows), dtype=bool)
    if not len(rows):
        return last
    near = cKDTree(local.x[buffer]).query_ball_point(local.x[rows], 1.5 * dx)
    for k, (i, found) in enumerate(zip(rows, near)):
        n = local.normal[i]
        d = local.x[buffer[found]] - local.x[i]
        behind, lateral = d @ n, np.abs(d @ np.array([-n[1], n[0]]))
        last[k] = not ((behind > 0.5 * dx) & (lateral < 0.5 * dx)).any()
    return last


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
    state.arrays = {name: values[~gone] for name, values in state.arrays.items()}
    return int(comm.allreduce(int(crossed.sum())))
