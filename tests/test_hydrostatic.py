"""A column of water at rest in a tank: p = rho g (H - y), and it stays at rest."""
import numpy as np

from fpm_petsc.geometry import FLUID
from fpm_petsc.parallel import global_max
from fpm_petsc.scene import parse
from fpm_petsc.simulation import Simulation

TANK = """
[scene]
name = "hydrostatic"
dimension = 2
end_time = 0.2
[fluid]
density = 1000.0
viscosity = 0.001
gravity = [0.0, -9.81]
[particles]
spacing = 0.02
smoothing_length = 0.062
layout = "lattice"
[[body]]
shape = "box"
min = [0.0, 0.0]
max = [0.4, 0.4]
[[wall]]
polyline = [[0.0, 0.6], [0.0, 0.0], [0.4, 0.0], [0.4, 0.6]]
[pressure]
rtol = 1e-8                     # the exactness below is the solver's: 1e-7 of rho g H
[time]
max_dt = 0.005
"""


def test_column_at_rest_keeps_hydrostatic_pressure_and_stays_at_rest(comm):
    sim = Simulation(comm, parse(TANK, "tank.toml"), quiet=True)
    rho_g_h = 1000.0 * 9.81 * 0.4
    for _ in range(40):  # t = 0.2
        sim.stepper.step(sim.state, sim.time_step())
        fluid = sim.state["kind"] == FLUID
        x, p, v = sim.state["x"][fluid], sim.state["p"][fluid], sim.state["v"][fluid]
        exact = 1000.0 * 9.81 * (0.4 - x[:, 1])
        # measured: 1.4e-8 rho g H (1 rank), 4.3e-9 (2 ranks); speeds 2e-9 m/s
        assert global_max(comm, np.abs(p - exact), empty=0.0) <= 1e-7 * rho_g_h
        assert global_max(comm, np.linalg.norm(v, axis=1), empty=0.0) < 1e-7
    assert sim.state.time >= 0.2 - 1e-12
    assert global_max(comm, x[:, 1], empty=-1.0) <= 0.4 + 1e-6  # no particle rose
