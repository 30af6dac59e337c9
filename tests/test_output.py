"""Outputs of a run: diagnostics.csv with the contract's columns, summary.json, snapshots
written by all ranks and indexed by particles.xdmf."""
import csv
import json
import os
import xml.etree.ElementTree as ElementTree

import h5py
import meshio
import numpy as np

from fpm_petsc.diagnostics import COLUMNS
from fpm_petsc.simulation import Simulation

from scenes import drop_scene

SCENE = dict(end_time=0.05, extra="[output]\nevery = 0.02")
CONTRACT = ("step, time, dt, n_fluid, n_free_surface, kinetic_energy, max_speed, mean_pressure, "
            "momentum_x, momentum_y, angular_momentum, x_min, x_max, y_min, y_max, front_x, "
            "volume, pressure_iterations, pressure_residual, wall_seconds").split(", ")


def test_a_run_writes_the_contracted_outputs(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    summary = Simulation(comm, drop_scene(**SCENE), output=out, quiet=True).run()
    assert summary["end"] == "completed" and summary["ranks"] == comm.size
    if comm.rank:
        return
    with open(os.path.join(out, "diagnostics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert set(CONTRACT) <= set(rows[0]) and list(rows[0]) == list(COLUMNS)
    assert len(rows) == summary["steps"] == 5
    with open(os.path.join(out, "summary.json")) as f:
        written = json.load(f)
    assert written["effects"] == ["free_surface", "surface_tension", "viscosity"]
    assert {"scene", "particles", "steps", "solver", "stages", "wall_seconds", "versions",
            "end"} <= set(written)
    index = ElementTree.parse(os.path.join(out, "particles.xdmf")).getroot()
    grids = index.findall("./Domain/Grid/Grid")
    times = [float(g.find("Time").get("Value")) for g in grids]
    assert np.allclose(times, [0.0, 0.02, 0.04, 0.05])
    first_ids = None
    for grid in grids:
        h5, _ = grid.find("./Geometry/DataItem").text.split(":")
        with h5py.File(os.path.join(out, h5), "r") as f:
            n = int(grid.find("Topology").get("NumberOfElements"))
            assert f["position"].shape == (n, 3) and n == summary["particles"]["fluid"]
            ids = np.sort(f["id"][()])
            first_ids = ids if first_ids is None else first_ids
            assert np.array_equal(ids, first_ids) and len(np.unique(ids)) == n  # each once
            assert np.array_equal(f["vertex"][()], np.arange(n))
            assert set(np.unique(f["rank"][()])) == set(range(comm.size))
            for attribute in grid.findall("Attribute"):
                name = attribute.find("DataItem").text.split(":/")[1]
                assert f[name].shape[0] == n
            # The same snapshot through its own XDMF file, with meshio.
            mesh = meshio.read(os.path.join(out, h5.replace(".h5", ".xdmf")))
            assert np.array_equal(mesh.points, f["position"][()])
            for name in ("velocity", "pressure", "id", "curvature"):
                assert np.array_equal(mesh.point_data[name], f[name][()])


def test_plot_and_export_read_what_the_ranks_wrote(comm, tmp_path):
    from fpm_petsc.io.results import export_vtu
    from fpm_petsc.plotting import plot_run

    out = comm.bcast(str(tmp_path), root=0)
    summary = Simulation(comm, drop_scene(**SCENE), output=out, quiet=True).run()
    ok = True
    if comm.rank == 0:
        pictures = plot_run(out, "speed")
        ok &= all(os.path.getsize(p) > 1000 for p in pictures)
        written = export_vtu(out)
        ok &= len(written) == 4
        mesh = meshio.read(written[-1][1])
        ok &= len(mesh.points) == summary["particles"]["fluid"]
        ok &= {"pressure", "velocity", "id", "free_surface"} <= set(mesh.point_data)
        ok &= len(np.unique(mesh.point_data["id"])) == len(mesh.points)
    assert comm.bcast(bool(ok), root=0)
