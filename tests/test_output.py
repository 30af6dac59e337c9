"""Outputs of a run: diagnostics.csv with the contract's columns, summary.json, snapshots
written by all ranks and indexed by particles.xdmf."""
import csv
import json
import os
import xml.etree.ElementTree as ElementTree

import h5py
import meshio
import numpy as np
import pytest

from fpm_petsc.diagnostics import COLUMNS
from fpm_petsc.simulation import Simulation

from scenes import DISK, drop_scene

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


def _rows(comm, out, geometry_every):
    """diagnostics.csv of an 11-step viscous drop stretched by u = x, v = -y (no surface
    tension, one snapshot at t = 0.06) with the Delaunay measures every `geometry_every` steps,
    on every rank."""
    scene = drop_scene(end_time=0.11, fluid="viscosity = 0.1",
                       body=DISK + '\nvelocity = ["x", "-y"]',
                       extra=f"[output]\nevery = 0.06\ngeometry_every = {geometry_every}")
    Simulation(comm, scene, output=out, quiet=True).run()
    rows = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            rows = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    return comm.bcast(rows, root=0)


def test_the_volume_is_measured_at_its_cadence_and_held_in_between(comm, tmp_path):
    """geometry_every = 4: measured at the first row, steps 4 and 8, the row before the snapshot
    at t = 0.06 (step 6) and the last (11), equal there to the measure of every row; held
    elsewhere. The default is 10, with surface tension too (the surface energy needs no
    triangulation: diagnostics.surface_length)."""
    out = comm.bcast(str(tmp_path), root=0)
    every = _rows(comm, os.path.join(out, "every"), 1)
    sparse = _rows(comm, os.path.join(out, "sparse"), 4)
    assert [r["step"] for r in every] == [r["step"] for r in sparse] == list(range(1, 12))
    assert len({r["volume"] for r in every}) == 11  # the drop's volume moves every step
    measured = {1, 4, 6, 8, 11}
    for k, (full, held) in enumerate(zip(every, sparse)):
        step = int(held["step"])
        if step in measured:
            assert held["volume"] == pytest.approx(full["volume"], rel=1e-12)
        else:
            assert held["volume"] == sparse[k - 1]["volume"]
        assert held["kinetic_energy"] == pytest.approx(full["kinetic_energy"], rel=1e-12)
    assert drop_scene(fluid="viscosity = 0.1").output["geometry_every"] == 10
    assert drop_scene().output["geometry_every"] == 10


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


def test_the_index_is_appended_and_complete_after_every_snapshot(tmp_path):
    """Each snapshot appends its grid to particles.xdmf; before and after each the file is a
    complete document that XML parsers and meshio's time-series reader open, with every
    snapshot so far, and its bytes before the closing tags are those it had: the same file
    (inode) written in place, not a new one renamed over it."""
    from mpi4py import MPI

    from fpm_petsc.io.hdf5 import write_particles
    from fpm_petsc.io.xdmf import TAIL, TimeSeriesIndex

    path, before = os.path.join(tmp_path, "particles.xdmf"), b""
    index = inode = None
    for k, time in enumerate((0.0, 0.5, 1.0, 1.5)):
        n = 5 + k
        fields = {"position": np.arange(3.0 * n).reshape(n, 3), "vertex": np.arange(n),
                  "pressure": np.full(n, time)}
        name = f"snapshot_{k}.h5"
        write_particles(MPI.COMM_SELF, os.path.join(tmp_path, name), fields)
        entry = (time, name, {f: (v.shape, v.dtype) for f, v in fields.items()})
        if index is None:
            index = TimeSeriesIndex(path, [entry])
            inode = os.stat(path).st_ino
        else:
            index.append(*entry)
        assert os.stat(path).st_ino == inode
        with open(path, "rb") as f:
            now = f.read()
        assert now.startswith(before[:len(before) - len(TAIL)]) and now.endswith(TAIL.encode())
        before = now
        grids = ElementTree.parse(path).getroot().findall("./Domain/Grid/Grid")
        assert [float(g.find("Time").get("Value")) for g in grids] == [0.0, 0.5, 1.0, 1.5][:k + 1]
        reader = meshio.xdmf.TimeSeriesReader(path)
        reader.read_points_cells()
        assert reader.num_steps == k + 1
        t, point_data, _ = reader.read_data(k)
        assert t == time and np.array_equal(point_data["pressure"], fields["pressure"])


@pytest.mark.multirank
def test_ranks_write_their_rows_collectively_even_with_none(comm, tmp_path):
    from fpm_petsc.io.hdf5 import read_particles, write_particles

    path = os.path.join(comm.bcast(str(tmp_path), root=0), "rows.h5")
    n = 0 if comm.rank == comm.size - 1 else 3 + comm.rank  # the last rank has no particle
    fields = {"id": np.full(n, comm.rank, np.int64), "x": np.full((n, 2), 0.5 * comm.rank)}
    write_particles(comm, path, fields, attributes={"time": 1.5})
    comm.Barrier()
    written = read_particles(path)
    expected = np.concatenate([np.full(3 + r, r) for r in range(comm.size - 1)])
    assert np.array_equal(written["id"], expected)
    assert np.array_equal(written["x"], 0.5 * np.stack([expected, expected], axis=1))
