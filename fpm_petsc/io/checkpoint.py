"""Checkpoints: everything needed to continue a run, in checkpoints/step_NNNNNNN.h5.

All ranks write their particles into one file (parallel HDF5), with the time, step, the time
step limits' state and the decomposition. The file is written under a temporary name and renamed
when complete, so a crash mid-write never destroys the previous checkpoint; the newest `keep`
are kept. Restarting on the same number of ranks restores each rank's particles in their order
and the same decomposition, so the run continues as if never stopped; on another number of
ranks the particles are redistributed.
"""
import glob
import os

import h5py
import numpy as np

from ..parallel import RCB, migrate
from .hdf5 import write_particles

TREE = ("lo", "hi", "axis", "cut", "left", "right")


def checkpoint_path(directory, step):
    return os.path.join(directory, "checkpoints", f"step_{step:07d}.h5")


def write_checkpoint(comm, directory, arrays, meta, decomposition, keep):
    """Write the owned `arrays` of all ranks, `meta` (name -> number) and the decomposition;
    returns the path (collective)."""
    path = checkpoint_path(directory, int(meta["step"]))
    temporary = path + ".tmp"
    if comm.rank == 0:
        os.makedirs(os.path.dirname(path), exist_ok=True)
    comm.Barrier()
    n = len(arrays["ids"])
    counts = np.array(comm.allgather(n), dtype=np.int64)
    write_particles(comm, temporary, arrays, attributes=dict(meta, ranks=comm.size))
    if comm.rank == 0:
        with h5py.File(temporary, "a") as f:
            f.create_dataset("rank_counts", data=counts)
            for name in TREE:
                f.create_dataset(f"decomposition/{name}", data=getattr(decomposition, name))
        os.replace(temporary, path)
        for old in sorted(glob.glob(os.path.join(os.path.dirname(path), "step_*.h5")))[:-keep]:
            os.remove(old)
    comm.Barrier()
    return path


def read_checkpoint(comm, path, names):
    """(arrays, meta, decomposition) of this rank from the checkpoint at `path` (collective).
    Raises OSError or KeyError for a missing or incomplete file."""
    with h5py.File(path, "r") as f:
        meta = {k: f.attrs[k].item() if hasattr(f.attrs[k], "item") else f.attrs[k]
                for k in f.attrs}
        counts = f["rank_counts"][()]
        same = int(meta["ranks"]) == comm.size
        if same:
            start = int(counts[:comm.rank].sum())
            rows = slice(start, start + int(counts[comm.rank]))
        else:
            total = int(counts.sum())
            rows = slice(total * comm.rank // comm.size, total * (comm.rank + 1) // comm.size)
        arrays = {name: f[name][rows] for name in names}
        tree = {name: f[f"decomposition/{name}"][()] for name in TREE} if same else None
    if same:
        decomposition = RCB(dim=arrays["x"].shape[1], **tree)
    else:
        decomposition = RCB.build(comm, arrays["x"])
        arrays = migrate(comm, decomposition.owner(arrays["x"]), arrays)
    return arrays, meta, decomposition
