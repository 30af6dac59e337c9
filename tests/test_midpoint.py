"""The midpoint step (pressure.projection = "midpoint", Stepper.step): second order in time
where the paper's step is first order, and the pressure does no work; scenes it is not for are
refused."""
import csv
import dataclasses
import os

import numpy as np
import pytest

from fpm_petsc.geometry import FLUID
from fpm_petsc.parallel import global_sum
from fpm_petsc.scene import SceneError, load, parse
from fpm_petsc.simulation import Simulation

pytestmark = pytest.mark.parallel

CASE = os.path.join(os.path.dirname(__file__), "..", "cases", "taylor_green.toml")


def _vortex(projection, across=25, **fluid):
    scene = load(CASE)
    dx = 1.0 / across
    return dataclasses.replace(
        scene, pressure=dict(scene.pressure, projection=projection),
        fluid=dict(scene.fluid, **fluid),
        particles=dict(scene.particles, spacing=dx, smoothing_length=3.1 * dx))


def _run(comm, scene, end):
    """(state, time) after the steps to `end`."""
    sim = Simulation(comm, scene, quiet=True)
    t = 0.0
    while t < end - 1e-12:
        dt = min(sim.time_step(), end - t)
        sim.stepper.step(sim.state, dt)
        t += dt
    return sim.state, t


def _l1_error(comm, state, t, nu=0.01):
    """sum |v - v_e| / sum |v_e| over the fluid against the Taylor-Green solution at t."""
    fluid = state["kind"] == FLUID
    x, v = state["x"][fluid], state["v"][fluid]
    c, s = np.cos(2 * np.pi * x), np.sin(2 * np.pi * x)
    exact = np.exp(-8 * np.pi ** 2 * nu * t) * np.stack([-c[:, 0] * s[:, 1], s[:, 0] * c[:, 1]],
                                                         axis=1)
    sums = global_sum(comm, np.array([np.linalg.norm(v - exact, axis=1).sum(),
                                      np.linalg.norm(exact, axis=1).sum()]))
    return sums[0] / sums[1]


def test_the_midpoint_step_is_more_accurate_by_far_in_the_vortex(comm):
    """At 25 across to t = 0.2 (7 steps): euler 6.80%, midpoint 1.11% (measured, 1 rank)."""
    errors = {p: _l1_error(comm, *_run(comm, _vortex(p), 0.2)) for p in ("euler", "midpoint")}
    assert errors["midpoint"] < 0.015
    assert errors["midpoint"] < errors["euler"] / 4


def test_the_pressure_does_no_work_in_a_midpoint_step(comm):
    """An inviscid vortex at 25 across without filter or management: with an exact projection
    the midpoint step would keep its kinetic energy; the WLS projection is not orthogonal
    (its gradient is not the divergence's adjoint) and it loses 1.2% in 5 steps, the paper's
    step 8.1% (measured, 1 rank)."""
    kinetic = {}
    for projection in ("euler", "midpoint"):
        scene = _vortex(projection, viscosity=0.0)
        scene = dataclasses.replace(scene, particles=dict(scene.particles, velocity_filter=0.0),
                                    management=dict(scene.management, enabled=False))
        sim = Simulation(comm, scene, quiet=True)
        energy = []
        for _ in range(5):
            fluid = sim.state["kind"] == FLUID
            energy.append(global_sum(comm, float((sim.state["v"][fluid] ** 2).sum())))
            sim.stepper.step(sim.state, sim.time_step())
        kinetic[projection] = energy[-1] / energy[0] - 1
    assert abs(kinetic["midpoint"]) < 0.02
    assert kinetic["euler"] < 5 * kinetic["midpoint"] < 0


@pytest.mark.parametrize("extra", ['[[wall]]\npolyline = [[0.0, 0.0], [1.0, 0.0]]',
                                   '[fluid]\ngravity = [0.0, -1.0]'], ids=["walls", "gravity"])
def test_the_midpoint_step_refuses_walls_and_gravity(extra):
    text = f"""
[scene]
name = "m"
dimension = 2
end_time = 1.0
[particles]
spacing = 0.1
smoothing_length = 0.31
[[body]]
shape = "box"
min = [0.2, 0.2]
max = [0.8, 0.8]
[pressure]
projection = "midpoint"
{extra}
"""
    with pytest.raises(SceneError, match="pressure.projection"):
        parse(text, "m.toml")


def test_a_midpoint_run_dissipates_the_vortex_energy_on_any_ranks(comm, tmp_path):
    """Simulation.run of the vortex at 25 across to t = 0.3 (the particles migrate between the
    step and its diagnostics row): the dissipated energy against the exact
    K_0 (1 - exp(-16 pi^2 nu t)), K_0 = 1/4 (measured -4.8% on 1 and 2 ranks)."""
    scene = _vortex("midpoint")
    scene = dataclasses.replace(scene, scene=dict(scene.scene, end_time=0.3),
                                output=dict(scene.output, every=0.3))
    directory = comm.bcast(str(tmp_path) if comm.rank == 0 else None)
    summary = Simulation(comm, scene, output=directory, quiet=True).run()
    assert summary["end"] == "completed"
    with open(os.path.join(directory, "diagnostics.csv")) as f:
        rows = list(csv.DictReader(f))
    exact = 0.25 * (1 - np.exp(-16 * np.pi ** 2 * 0.01 * float(rows[-1]["time"])))
    assert float(rows[-1]["dissipated_energy"]) == pytest.approx(exact, rel=0.08)
