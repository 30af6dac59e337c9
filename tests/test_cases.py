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
    """The (angular momentum, kinetic energy, viscous work) series of a lattice disk in rigid
    rotation (omega = 1) to t = 1, its capillary factor 0.1 with and without viscosity."""
    import csv

    out = comm.bcast(str(tmp_path / fluid.split()[0]), root=0)
    summary = _stages(comm, drop_text(end_time=1.0, fluid=fluid, extra="capillary_factor = 0.1",
                                      body=DISK + "\nangular_velocity = 1.0"), out)
    assert summary["end"] == "completed"
    series = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            series = [(float(row["angular_momentum"]), float(row["kinetic_energy"]),
                       float(row["viscous_work"])) for row in csv.DictReader(f)]
    return summary, comm.bcast(series, root=0)


def test_rigid_rotation_feels_no_viscous_force(comm, tmp_path):
    """Rigid rotation is stress-free: the joint surface fit leaves the kinetic energy and the
    angular momentum as they are without viscosity, and the viscous steps take no energy
    (measured: the energies the same to 1.3e-12, the viscous work -1.8e-12 of 0.785). The
    momentum correction keeps the angular momentum of both at its first value."""
    viscous, with_mu = _rotating(comm, tmp_path, SURFACE_TENSION)
    inviscid, without = _rotating(comm, tmp_path, "surface_tension = 1.0")
    assert "viscosity" in viscous["effects"] and "viscosity" not in inviscid["effects"]
    assert len(with_mu) == len(without) == 146  # the same steps: capillary_factor 0.1 in both
    for (momentum, energy, work), (momentum_0, energy_0, _) in zip(with_mu, without):
        assert abs(momentum / momentum_0 - 1.0) < 1e-9 and abs(energy / energy_0 - 1.0) < 1e-9
        assert abs(work) < 1e-9 * energy_0
