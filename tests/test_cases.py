"""Effects that a scene does not call for cost no stage; rigid rotation feels no viscous force.
(Every case's first steps on one and on all ranks: test_recorded_steps.py.)"""
import os

import pytest

from fpm_petsc.simulation import Simulation

from scenes import DISK, SURFACE_TENSION, drop_text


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


def _rotating(comm, tmp_path, fluid):
    """The angular momentum series of a lattice disk in rigid rotation (omega = 1) to t = 1."""
    import csv

    out = comm.bcast(str(tmp_path / fluid.split()[0]), root=0)
    summary = _stages(comm, drop_text(end_time=1.0, fluid=fluid,
                                      body=DISK + "\nangular_velocity = 1.0"), out)
    assert summary["end"] == "completed"
    series = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            series = [float(row["angular_momentum"]) for row in csv.DictReader(f)]
    return summary, comm.bcast(series, root=0)


def test_rigid_rotation_feels_no_viscous_force(comm, tmp_path):
    """Rigid rotation is stress-free: the joint surface fit leaves the angular momentum as it
    is without viscosity (measured: the same to 4.5e-11). Both grow by 0.98% by t = 1: the
    explicit position update widens the circular paths by (omega dt)^2 a step, and the disk's
    measured area (and so its mass) with them."""
    viscous, with_mu = _rotating(comm, tmp_path, SURFACE_TENSION)
    inviscid, without = _rotating(comm, tmp_path, "surface_tension = 1.0")
    assert "viscosity" in viscous["effects"] and "viscosity" not in inviscid["effects"]
    assert len(with_mu) == len(without) == 100
    assert max(abs(a / b - 1.0) for a, b in zip(with_mu, without)) < 1e-9
