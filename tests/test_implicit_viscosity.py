"""The implicit viscous step (time.viscosity = "implicit"): v* - dt nu Lap v* = v holds for the
returned v* with the operator of the explicit step (walls, periodic images, inflow and outflow
buffers held), on 1 and 2 ranks; the step with it amplifies no mode at four times the explicit
viscous limit; runs agree on one and on all ranks; a fluid with a free surface is refused."""
import dataclasses
import os

import numpy as np
import pytest
from mpi4py import MPI

from compare import assert_same_state
from fpm_petsc.effects.viscosity import surface_laplacians, viscous_laplacian
from fpm_petsc.geometry import FLUID
from fpm_petsc.parallel import global_max
from fpm_petsc.scene import SceneError, load, parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.stepper import Flow
from test_stability import step_matrix

CASES = os.path.join(os.path.dirname(__file__), "..", "cases")


def _implicit(name, coarse=False, **time):
    """The case `name` with implicit viscosity (the Taylor-Green vortex at 20 across and with
    the first-order projection where `coarse`)."""
    if coarse:
        with open(os.path.join(CASES, name)) as f:
            scene = parse(f.read().replace("spacing = 0.02", "spacing = 0.05").replace(
                "smoothing_length = 0.062", "smoothing_length = 0.155").replace(
                'projection = "midpoint"', 'projection = "euler"'), name)
    else:
        scene = load(os.path.join(CASES, name))
    return dataclasses.replace(scene, time=dict(scene.time, viscosity="implicit", **time))


def _flow(sim):
    """The first step's Flow of `sim` with a random velocity on the fluid (same per id on any
    number of ranks)."""
    stepper, state = sim.stepper, sim.state
    view, ops, _ = stepper.geometry(state)
    fluid = state["kind"] == FLUID
    v = np.sin(np.outer(state["ids"] + 1.0, [0.37, 0.91]))
    state.arrays["v"] = np.where(fluid[:, None], v, 0.0)
    return Flow(state, view, ops, 0.01, sim.physics, stepper.parts)


@pytest.mark.parametrize("name", ["taylor_green.toml", "channel_poiseuille.toml"])
def test_implicit_velocity_solves_the_backward_euler_step(comm, name):
    """|v* - dt nu Lap v* - v| over the fluid, with Lap the explicit step's operator (the
    boundary particles' velocities held), at dt = 0.01, far above the viscous limit of the
    vortex and the channel."""
    sim = Simulation(comm, _implicit(name, coarse=name == "taylor_green.toml"), quiet=True)
    flow = _flow(sim)
    viscosity = sim.stepper.part("viscosity")
    v_before = flow.v_star.copy()
    viscosity.accelerate(flow)
    state, ph, ops = flow.state, sim.physics, flow.ops
    boundary_l = flow.viscous_velocity_l()  # the boundary particles' values as the step held them
    v_l = np.where(flow.view.fluid_l[:, None], flow.view.extend(flow.v_star), boundary_l)
    rows = np.flatnonzero(state["free_surface"] & (ops.min_eig >= ph.fallback_eigenvalue))
    fit = surface_laplacians(flow.view.x, flow.view.neighbours, rows, state["normal"][rows],
                             ph.h, ph.alpha) if len(rows) else None
    lap = viscous_laplacian(ops.laplacian, rows, fit, v_l)
    nu = viscosity.mu / ph.rho
    residual = (flow.v_star - flow.dt * nu * lap - v_before)[flow.fluid]
    assert viscosity.solve_info.converged
    change = global_max(comm, np.abs(flow.v_star - v_before)[flow.fluid], empty=0.0)
    assert change > 1e-3  # the step did something
    assert global_max(comm, np.abs(residual), empty=0.0) < 1e-8 * max(
        global_max(comm, np.abs(v_before), empty=0.0), 1.0)


@pytest.mark.serial  # 2n solves, as tests/test_stability.py
def test_implicit_step_amplifies_no_mode_at_four_times_the_viscous_limit():
    """The Taylor-Green vortex at 20 across (400 particles, periodic), its step with the viscous
    update implicit at dt = 4 x the explicit viscous limit: spectral radius at most 1 (the
    explicit step at this dt: 1.31)."""
    explicit = Simulation(MPI.COMM_SELF, dataclasses.replace(
        _implicit("taylor_green.toml", coarse=True), time=dict(
            _implicit("taylor_green.toml", coarse=True).time, viscosity="explicit")), quiet=True)
    limit = explicit.time_step_control.limits(explicit.state)["viscous"]
    radius = np.abs(np.linalg.eigvals(step_matrix(_implicit("taylor_green.toml", coarse=True),
                                                  dt=4 * limit))).max()
    assert radius <= 1.0 + 1e-9


def test_implicit_viscosity_with_a_free_surface_is_refused(comm):
    with pytest.raises(SceneError, match="time.viscosity.*free surface"):
        Simulation(comm, _implicit("drop_square.toml"), quiet=True)


@pytest.mark.multirank
def test_implicit_runs_agree_on_one_and_all_ranks(comm):
    """20 steps of the channel (walls, inflow, outflow), implicit viscosity, pressure to
    1e-12."""
    scene = _implicit("channel_poiseuille.toml")
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-12))
    sims = []
    for c in (comm, MPI.COMM_SELF):
        sim = Simulation(c, scene, quiet=True)
        for _ in range(20):
            sim.stepper.step(sim.state, sim.time_step())
        sims.append(sim)
    assert_same_state(comm, sims[0].state, sims[1].state)
