"""Reading a run's results back (post-processing, one process): diagnostics.csv and the
particle snapshots, and converting snapshots to VTK files with meshio."""
import csv
import glob
import os

import h5py
import numpy as np


def read_diagnostics(directory):
    """column -> array of the rows of directory/diagnostics.csv."""
    with open(os.path.join(directory, "diagnostics.csv")) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{directory}/diagnostics.csv has no rows")
    return {k: np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
            for k in rows[0]}


def snapshot_paths(directory):
    return sorted(glob.glob(os.path.join(directory, "snapshots", "particles_*.h5")))


def read_snapshot(path):
    """name -> array of one snapshot, with "time", and "position" cut to 2D."""
    with h5py.File(path, "r") as f:
        snap = {"time": float(f.attrs["time"]), **{k: f[k][()] for k in f}}
    snap["position"] = snap["position"][:, :2]  # stored with z = 0 for ParaView
    return snap


def export_vtu(directory, out=None):
    """One VTK unstructured-grid file per snapshot (vertex cells), via meshio; returns the
    paths written."""
    import meshio

    out = out or os.path.join(directory, "vtu")
    os.makedirs(out, exist_ok=True)
    written = []
    for path in snapshot_paths(directory):
        with h5py.File(path, "r") as f:
            points = f["position"][()]
            data = {k: f[k][()] for k in f if k not in ("position", "vertex")}
            time = float(f.attrs["time"])
        cells = [("vertex", np.arange(len(points)).reshape(-1, 1))]
        mesh = meshio.Mesh(points, cells, point_data=data, field_data={})
        target = os.path.join(out, os.path.basename(path).replace(".h5", ".vtu"))
        meshio.write(target, mesh)
        written.append((time, target))
    return written
