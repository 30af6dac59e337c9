"""One full step (viscous update and projection, positions frozen) amplifies no mode: the
spectral radius of its matrix is at most 1 (DESIGN.md section 7: the viscous operator's own
spectrum is not the test, the step's is)."""
import dataclasses
import os

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.geometry import FLUID
from fpm_petsc.scene import load, parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.stepper import StepInfo

CASES = os.path.join(os.path.dirname(__file__), "..", "cases")


def _column(layout):
    """The dam-break column at 0.01 spacing (200 fluid particles)."""
    with open(os.path.join(CASES, "dam_break.toml")) as f:
        text = f.read()
    return parse(text.replace("spacing = 0.0042", "spacing = 0.01").replace(
        "smoothing_length = 0.0126", "smoothing_length = 0.03").replace(
        'layout = "random"', f'layout = "{layout}"'), "column.toml")


def step_matrix(scene):
    """The matrix M of v_fluid -> v_fluid after one step with frozen positions (the step is
    affine in v: M e_k = F(e_k) - F(0)), on the cloud as the first step's management leaves it."""
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-13))
    sim = Simulation(MPI.COMM_SELF, scene, quiet=True)
    stepper, state = sim.stepper, sim.state
    if stepper.management:
        stepper.manage(state)
    dt = sim.time_step()
    local, ops, _ = stepper.geometry(state)
    fluid = np.flatnonzero(state["kind"] == FLUID)
    n = len(fluid)
    p0 = state["p"].copy()

    def advance(v_fluid):
        v = np.zeros_like(state["v"])
        v[fluid] = v_fluid.reshape(n, 2)
        state.arrays["v"], state.arrays["p"] = v, p0.copy()
        stepper.advance_velocity(state, local, ops, dt, StepInfo())
        return state["v"][fluid].reshape(-1)

    base = advance(np.zeros(2 * n))
    return np.stack([advance(e) - base for e in np.eye(2 * n)], axis=1)


@pytest.mark.serial  # a serial computation (2n solves); once per make test is enough
@pytest.mark.parametrize("scene", [lambda: load(os.path.join(CASES, "drop_square.toml")),
                                   lambda: _column("lattice")],
                         ids=["square_drop", "lattice_column"])
def test_one_step_amplifies_no_mode(scene):
    radius = np.abs(np.linalg.eigvals(step_matrix(scene()))).max()
    assert radius <= 1.0 + 1e-9
