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
import time

import h5py
import numpy as np

from ..parallel import RCB, barrier, global_any, migrate
from .hdf5 import write_particles

TREE = ("lo", "hi", "axis", "cut", "left", "right")


class Checkpoints:
    """A run's checkpoints: due every `every_steps` steps and/or `every_minutes` minutes of
    wall time (the scene's [checkpoint] section), the newest `keep` kept."""

    def __init__(self, comm, directory, settings):
        self.comm = comm
        self.directory = directory
        self.settings = settings
        self._last = time.perf_counter()

    def due(self, step):
        """True on every rank when a checkpoint is due after `step` (collective)."""
        every_steps, minutes = self.settings["every_steps"], self.settings["every_minutes"]
        by_steps = every_steps and step % every_steps == 0
        by_clock = minutes and (time.perf_counter() - self._last) / 60.0 >= minutes
        return global_any(self.comm, by_steps or by_clock)

    def write(self, state, meta, decomposition):
        """Write `state` with the run's `meta` (name -> number); returns the path
        (collective)."""
        meta = dict(meta, time=state.time, step=state.step, next_id=state.next_id)
        path = write_checkpoint(self.comm, self.directory, state.arrays, meta, decomposition,
                                self.settings["keep"])
        self._last = time.perf_counter()
        return path


def checkpoint_path(directory, step):
    return os.path.join(directory, "checkpoints", f"step_{step:07d}.h5")


def write_checkpoint(comm, directory, arrays, meta, decomposition, keep):
    """Write the owned `arrays` of all ranks, `meta` (name -> number) and the decomposition;
    returns the path (collective)."""
    path = checkpoint_path(directory, int(meta["step"]))
    temporary = path + ".tmp"
    if comm.rank == 0:
        os.makedirs(os.path.dirname(path), exist_ok=True)
    barrier(comm)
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
    barrier(comm)
    return path


def read_checkpoint(comm, path, names, optional=(), weights=None):
    """(arrays, meta, decomposition) of this rank from the checkpoint at `path` (collective):
    the `names` (those among `optional` only where the file has them); on another number of
    ranks than it was written on, decomposed anew with `weights(arrays)` (each particle's load)
    where given. Raises OSError or KeyError for a missing or incomplete file."""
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
        arrays = {name: f[name][rows] for name in names if name not in optional or name in f}
        tree = {name: f[f"decomposition/{name}"][()] for name in TREE} if same else None
    if same:
        decomposition = RCB(dim=arrays["x"].shape[1], **tree)
    else:
        decomposition = RCB.build(comm, arrays["x"], None if weights is None else weights(arrays))
        arrays = migrate(comm, decomposition.owner(arrays["x"]), arrays)
    return arrays, meta, decomposition
