"""Every case in cases/ takes a few steps with the same results per permanent id on one rank
and on all ranks; effects that a scene does not call for cost no stage."""
import dataclasses
import glob
import os

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.parallel import global_max
from fpm_petsc.scene import load
from fpm_petsc.simulation import Simulation

from scenes import DISK, SURFACE_TENSION, drop_text

CASES = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "cases", "*.toml")))
STEPS = 3


def _steps(comm, scene, steps=STEPS):
    sim = Simulation(comm, scene, quiet=True)
    dts = []
    for _ in range(steps):
        dts.append(sim.time_step())
        sim.stepper.step(sim.state, dts[-1])
    return sim, dts


@pytest.mark.parametrize("path", CASES, ids=os.path.basename)
def test_case_steps_agree_on_one_and_all_ranks(comm, path):
    # A tight pressure tolerance, so that what remains of the difference is round-off.
    scene = dataclasses.replace(load(path), pressure=dict(load(path).pressure, rtol=1e-12))
    sim, dts = _steps(comm, scene)
    serial, serial_dts = _steps(MPI.COMM_SELF, scene)
    assert np.allclose(dts, serial_dts, rtol=1e-9)
    order = {i: k for k, i in enumerate(serial.state["ids"].tolist())}
    k = np.array([order[i] for i in sim.state["ids"].tolist()], dtype=np.int64)
    assert comm.allreduce(len(k)) == len(serial.state["ids"])
    for name, scale in (("x", scene.particles["spacing"]), ("v", 1.0), ("p", 1.0)):
        mine, ref = sim.state[name], serial.state[name][k]
        size = max(global_max(comm, np.abs(serial.state[name]), empty=0.0), scale)
        assert global_max(comm, np.abs(mine - ref), empty=0.0) <= 1e-6 * size, name


def _stages(comm, text, tmp_path):
    from fpm_petsc.scene import parse

    scene = parse(text, "inline.toml")
    sim = Simulation(comm, scene, output=str(tmp_path), quiet=True)
    return sim.run()


def test_absent_effects_cost_no_stage(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    small = dict(end_time=0.02, h=0.3, body=DISK.replace("radius = 1.0", "radius = 0.6"))
    plain = _stages(comm, drop_text(fluid="", **small), out)
    assert plain["effects"] == ["free_surface"]
    assert not {"surface_tension", "viscosity", "gravity"} & set(plain["stages"])
    full = _stages(comm, drop_text(fluid=SURFACE_TENSION + "\ngravity = [0.0, -1.0]", **small),
                   out)
    assert {"surface_tension", "viscosity", "gravity"} <= set(full["stages"])
    assert full["effects"] == ["free_surface", "surface_tension", "viscosity", "gravity"]
    assert plain["end"] == full["end"] == "completed"
    assert "filter" in plain["stages"]  # numerical, on by default; velocity_filter = 0 drops it
    unfiltered = _stages(comm, drop_text(fluid="", **small).replace(
        'layout = "lattice"', 'layout = "lattice"\nvelocity_filter = 0.0'), out)
    assert "filter" not in unfiltered["stages"] and unfiltered["end"] == "completed"


ROTATING = drop_text(end_time=1.0, body=DISK + "\nangular_velocity = 1.0")


def test_rigid_rotation_feels_no_viscous_force(comm, tmp_path):
    # Rigid rotation is stress-free: the joint surface fit must keep the angular momentum.
    import csv

    out = comm.bcast(str(tmp_path), root=0)
    summary = _stages(comm, ROTATING, out)
    assert summary["end"] == "completed" and "viscosity" in summary["effects"]
    last = first = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            rows = list(csv.DictReader(f))
        first, last = rows[0], rows[-1]
    first, last = comm.bcast((first, last), root=0)
    assert float(last["time"]) == pytest.approx(1.0)
    kept = float(last["angular_momentum"]) / float(first["angular_momentum"])
    assert abs(kept - 1.0) < 0.01
