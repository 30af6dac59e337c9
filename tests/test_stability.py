"""One full step (viscous update and projection, positions frozen) amplifies no mode: the
spectral radius of its matrix is at most 1 (docs/design-notes.md, the drop collisions: the
viscous operator's own spectrum is not the test, the step's is)."""
import dataclasses
import os
from unittest import mock

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.effects import velocity_filter
from fpm_petsc.geometry import FLUID
from fpm_petsc.scene import load, parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.stepper import StepInfo

CASES = os.path.join(os.path.dirname(__file__), "..", "cases")


def _column(layout="random", seed=7, filter=None):
    """The dam-break column at 0.01 spacing (200 fluid particles; the case's random layout by
    default), with the velocity filter of the case or the one given."""
    with open(os.path.join(CASES, "dam_break.toml")) as f:
        text = f.read()
    scene = parse(text.replace("spacing = 0.0042", "spacing = 0.01").replace(
        "smoothing_length = 0.0126", "smoothing_length = 0.03").replace(
        'layout = "random"', f'layout = "{layout}"').replace("seed = 7", f"seed = {seed}"),
        "column.toml")
    if filter is not None:
        scene = dataclasses.replace(scene, particles=dict(scene.particles, velocity_filter=filter))
    return scene


def step_matrix(scene, dt=None):
    """The matrix M of v_fluid -> v_fluid after one step of dt (the scene's first, by default)
    with frozen positions (the step is affine in v: M e_k = F(e_k) - F(0)), on the cloud as the
    first step's management leaves it. The filter's bound (velocity_filter.bounded, a limiter
    where a fit overshoots its neighbours' range) is left out: with it the step is not affine,
    and M e_k would clip unit vectors, not measure the step."""
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-13))
    sim = Simulation(MPI.COMM_SELF, scene, quiet=True)
    stepper, state = sim.stepper, sim.state
    management = stepper.part("management")
    if management:
        management.apply(state, stepper.views.current(state))
        stepper.views.forget()
    dt = sim.time_step() if dt is None else dt
    local, ops, _ = stepper.geometry(state)
    fluid = np.flatnonzero(state["kind"] == FLUID)
    n = len(fluid)
    p0 = state["p"].copy()

    def advance(v_fluid):
        v = np.zeros_like(state["v"])
        v[fluid] = v_fluid.reshape(n, 2)
        state.arrays["v"], state.arrays["p"] = v, p0.copy()
        stepper.advance_velocity(state, local, ops, dt, StepInfo(), release=False)
        return state["v"][fluid].reshape(-1)

    with mock.patch.object(velocity_filter, "bounded", lambda fitted, v_l, view: fitted):
        base = advance(np.zeros(2 * n))
        return np.stack([advance(e) - base for e in np.eye(2 * n)], axis=1)


def _radius(scene):
    return np.abs(np.linalg.eigvals(step_matrix(scene))).max()


@pytest.mark.serial  # a serial computation (2n solves); once per make test is enough
@pytest.mark.parametrize("scene", [lambda: load(os.path.join(CASES, "drop_square.toml")),
                                   lambda: _column(), lambda: _column(seed=3),
                                   lambda: _column(seed=4), lambda: _column("lattice")],
                         ids=["square_drop", "dam_break_column", "column_seed_3",
                              "column_seed_4", "lattice_column"])
def test_one_step_amplifies_no_mode(scene):
    # seeds 3 and 4 were the worst of 25 without the filter
    assert _radius(scene()) <= 1.0 + 1e-9


@pytest.mark.serial
def test_the_velocity_filter_is_what_keeps_the_random_column_stable():
    """Without the filter the approximate projection amplifies a mode of the random column
    (seed 4) by 6.7% a step, with 0.02 still by 3.4%: the test above would fail."""
    assert _radius(_column(seed=4, filter=0.0)) > 1.05
    assert _radius(_column(seed=4, filter=0.02)) > 1.02
