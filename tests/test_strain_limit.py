"""The strain limit of the time step, dt <= strain_factor / max |D|: the rate measured on flows
whose strain is known, the limit it sets, the rows off the free surface and beside walls left
out, no limit for an enclosed fluid, and a restart."""
import os

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.effects.strain_limit import largest_strain_rate, strain_rate_max
from fpm_petsc.geometry import FLUID
from fpm_petsc.scene import load, parse
from fpm_petsc.simulation import Simulation

from scenes import HEXAGON, drop_scene
from test_hydrostatic import TANK
from test_midpoint import CASE as TAYLOR_GREEN
from test_restart import SOLVER, _rows, _same

STRAIN = 'velocity = ["-2*x", "2*y"]'  # u = -A x, v = A y: |D| = A = 2 everywhere


def test_the_largest_strain_rate_of_known_gradients():
    a = 3.0
    gradients = np.array([[[a, 0.0], [0.0, -a]],    # pure strain: a
                          [[0.0, a], [-a, 0.0]],    # rigid rotation: 0
                          [[0.0, 0.0], [a, 0.0]],   # simple shear u = a y: a / 2
                          [[a, 0.0], [0.0, a]]])    # dilatation: a
    assert largest_strain_rate(gradients) == pytest.approx([a, 0.0, a / 2, a], abs=1e-15)


@pytest.mark.parametrize("layout", ["lattice", "random"])
def test_a_drop_in_pure_strain_sets_the_step_to_the_factor_over_the_rate(comm, layout):
    """The WLS gradient is exact for a linear field, surface rows too: |D| = 2 to round-off,
    and with strain_factor 0.01 the start's step is 0.01 / 2 (max_dt 0.01, cfl's 0.039)."""
    scene = drop_scene(layout=layout, body="shape = \"disk\"\ncenter = [0.0, 0.0]\nradius = 1.0\n"
                       + STRAIN, extra="strain_factor = 0.01")
    sim = Simulation(comm, scene, quiet=True)
    limits = sim.time_step_control.limits(sim.state)
    assert limits["strain"] == pytest.approx(0.01 / 2.0, rel=1e-9)
    assert sim.time_step() == pytest.approx(0.005, rel=1e-9)
    sim.stepper.step(sim.state, sim.time_step())  # the rate of the corrected velocity
    after = sim.time_step_control.limits(sim.state)["strain"]
    assert 0.9 * 0.005 < after < 1.1 * 0.005  # a drop in strain stays near it


def _sheared_tank(comm, speed):
    """The tank of test_hydrostatic with the fluid's velocity (speed(y), 0), the walls at rest:
    (simulation, view, ops, |D| of every fluid row, owned)."""
    sim = Simulation(comm, parse(TANK, "tank.toml"), quiet=True)
    state = sim.state
    fluid = state["kind"] == FLUID
    y = state["x"][:, 1]
    state.arrays["v"] = np.where(fluid[:, None], np.stack([speed(y), 0.0 * y], axis=1), 0.0)
    view, ops, _ = sim.stepper.geometry(state)
    every_row = largest_strain_rate(ops.grad(view.extend(state["v"])))[fluid]
    return sim, view, ops, every_row


def test_rows_beside_walls_are_left_out(comm):
    """Water in a tank sheared along its floor, u = 2 y: the surface's rows measure 1, the rows
    beside the wall particles (at rest) more; only the fluid's own set the limit."""
    sim, view, ops, every_row = _sheared_tank(comm, lambda y: 2.0 * y)
    rate = strain_rate_max(comm, sim.state, view, ops, sim.state["v"])
    assert rate == pytest.approx(1.0, rel=1e-9)
    assert comm.allreduce(every_row.max(initial=0.0), op=MPI.MAX) > 1.5
    view.destroy()


def test_rows_off_the_free_surface_are_left_out(comm):
    """u = 5 (y - y_s)^2 (y_s the top row's height): |D| = 5 |y - y_s|, 0 on the surface (the
    second-order fit is exact for it) and 1.5 at y = 0.1 in the bulk; the bulk's strain is
    the flow's, not a merger's, and sets no limit."""
    top = 0.4  # the lattice's top row (rows 0.02 apart from 0 to 0.4)
    sim, view, ops, every_row = _sheared_tank(comm, lambda y: 5.0 * (y - top) ** 2)
    assert comm.allreduce(int(np.count_nonzero(sim.state["free_surface"])), op=MPI.SUM) > 10
    rate = strain_rate_max(comm, sim.state, view, ops, sim.state["v"])
    assert rate < 1e-6
    assert comm.allreduce(every_row.max(initial=0.0), op=MPI.MAX) > 1.4
    view.destroy()


def test_an_enclosed_fluid_builds_no_strain_limit(comm):
    """The periodic Taylor-Green box has no free surface: no part, no "strain" limit (the
    vortex's |D| = 2 pi at its start would take its step from 0.05 to 0.0064)."""
    sim = Simulation(comm, load(TAYLOR_GREEN), quiet=True)
    assert "strain_limit" not in [part.name for part in sim.stepper.parts]
    assert "strain" not in sim.time_step_control.limits(sim.state)


def test_a_restart_keeps_the_strain_limit(comm, tmp_path):
    """The resumed run's first step takes the checkpoint's rate (no start check runs on a
    restart): the same steps as the uninterrupted run, where the limit sets every one."""
    base = comm.bcast(str(tmp_path), root=0)
    scene = drop_scene(name="strained", end_time=0.05, layout="jittered",
                       body=HEXAGON + "\n" + STRAIN,
                       extra="strain_factor = 0.01\n[pressure]\nrtol = 1e-12\n"
                             "[checkpoint]\nevery_steps = 5\nkeep = 10")
    Simulation(comm, scene, output=os.path.join(base, "full"), quiet=True).run()
    full = _rows(comm, os.path.join(base, "full"))
    assert len(full) > 8 and all(r["dt"] < 0.0095 for r in full)  # the limit sets the steps
    checkpoint = os.path.join(base, "full", "checkpoints", "step_0000005.h5")
    Simulation(comm, scene, output=os.path.join(base, "resumed"), quiet=True,
               restart=checkpoint).run()
    again = _rows(comm, os.path.join(base, "resumed"))
    assert len(again) == len(full) - 5
    assert _same(again, full[5:], rtol=1e-9, skip=SOLVER)
