"""Walls: each wall keeps its own condition (no-slip or free-slip) in the viscous term and in
div v*."""
import numpy as np

from fpm_petsc.geometry import WALL
from fpm_petsc.parallel import global_max
from fpm_petsc.scene import parse
from fpm_petsc.stepper import Flow

MIXED = """
[scene]
name = "mixed_walls"
dimension = 2
end_time = 0.01
[fluid]
viscosity = 0.1
[particles]
spacing = 0.1
smoothing_length = 0.31
layout = "lattice"
[[body]]
shape = "box"
min = [0.0, 0.0]
max = [1.0, 0.5]
velocity = [0.3, 0.5]
[[wall]]                          # the left side: free-slip
condition = "free-slip"
polyline = [[0.0, 1.0], [0.0, 0.0]]
[[wall]]                          # the floor: no-slip
condition = "no-slip"
polyline = [[0.1, 0.0], [1.5, 0.0]]
"""


def test_each_wall_keeps_its_own_condition(comm):
    from fpm_petsc.simulation import Simulation

    sim = Simulation(comm, parse(MIXED, "mixed.toml"), quiet=True)
    state = sim.state
    view, ops, _ = sim.stepper.geometry(state)
    flow = Flow(state, view, ops, 1e-3, sim.physics, sim.parts)
    v = flow.viscous_velocity_l()[:state.n]
    wall = state["kind"] == WALL
    floor = wall & (state["x"][:, 1] < 1e-12) & (state["x"][:, 0] > 0.05) & view.active
    side = wall & (state["x"][:, 0] < 1e-12) & (state["x"][:, 1] > 0.15) & view.active
    # the no-slip floor is at rest, the free-slip side carries the fluid's tangential velocity
    assert global_max(comm, np.abs(v[floor]), empty=0.0) == 0.0
    assert global_max(comm, np.abs(v[side, 0]), empty=0.0) < 1e-12
    assert global_max(comm, np.abs(v[side, 1] - 0.5), empty=0.0) < 1e-9
    assert global_max(comm, floor, empty=0) == global_max(comm, side, empty=0) == 1.0  # tested
    view.destroy()
