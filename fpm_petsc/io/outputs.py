"""A run's outputs (docs/scenes.md): diagnostics.csv one row per step, particle snapshots in HDF5
with the XDMF index that ParaView opens, and summary.json. Rank 0 writes the text files; every
rank writes its own rows of the snapshots."""
import csv
import json
import os

import numpy as np

from ..diagnostics import COLUMNS
from ..parallel import barrier, global_count, owned_offset
from .hdf5 import write_particles
from .xdmf import TimeSeriesIndex, entries_from_files, write_single


def prepare_directory(comm, directory):
    """Make directory/snapshots (rank 0) before any rank writes there (collective)."""
    if comm.rank == 0:
        os.makedirs(os.path.join(directory, "snapshots"), exist_ok=True)
    barrier(comm)


class DiagnosticsFile:
    """diagnostics.csv, written by rank 0 one row per step (appended to after a restart); a
    context manager."""

    def __init__(self, comm, directory, append=False):
        path = os.path.join(directory, "diagnostics.csv")
        append = append and os.path.exists(path)
        self.file = open(path, "a" if append else "w", newline="") if comm.rank == 0 else None
        if self.file:
            self.writer = csv.DictWriter(self.file, fieldnames=COLUMNS, extrasaction="ignore")
            if not append:
                self.writer.writeheader()

    def write(self, row):
        if self.file:
            self.writer.writerow({k: (f"{v:.12g}" if isinstance(v, float) else v)
                                  for k, v in row.items()})

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.file:
            self.file.close()


class Snapshots:
    """snapshots/particles_NNNNN.h5 (all ranks write their particles) and the XDMF index,
    particles.xdmf, with one XDMF file per snapshot beside it for tools that read single grids,
    such as meshio (rank 0). Vectors get a zero z, as ParaView wants."""

    def __init__(self, comm, directory, fields, count=0):
        self.comm = comm
        self.directory = directory
        self.fields = fields  # the scene's output.fields
        self.count = count  # snapshots written so far (in earlier runs too)
        self._earlier = entries_from_files(directory, count) if count and comm.rank == 0 else []
        self._index = None  # particles.xdmf, from the first snapshot of this run on (rank 0)

    def write(self, state):
        """The next snapshot of `state` (collective)."""
        chosen = {"velocity": _xyz(state["v"]), "pressure": state["p"],
                  "free_surface": state["free_surface"].astype(np.int8),
                  "normal": _xyz(state["normal"]), "curvature": state["curvature"]}
        fields = {k: v for k, v in chosen.items() if k in self.fields}
        fields.update(position=_xyz(state["x"]), kind=state["kind"], id=state["ids"],
                      rank=np.full(state.n, self.comm.rank, np.int32),
                      vertex=owned_offset(self.comm, state.n)[0]
                      + np.arange(state.n, dtype=np.int64))
        name = f"particles_{self.count:05d}.h5"
        write_particles(self.comm, os.path.join(self.directory, "snapshots", name), fields,
                        attributes={"time": state.time, "step": state.step})
        total = global_count(self.comm, state.n)
        self.count += 1
        if self.comm.rank == 0:
            datasets = {k: ((total,) + v.shape[1:], v.dtype) for k, v in fields.items()}
            entry = (state.time, f"snapshots/{name}", datasets)
            if self._index is None:  # the earlier runs' snapshots and this one, whole
                self._index = TimeSeriesIndex(os.path.join(self.directory, "particles.xdmf"),
                                              self._earlier + [entry])
            else:
                self._index.append(*entry)
            write_single(os.path.join(self.directory, "snapshots", name.replace(".h5", ".xdmf")),
                         state.time, name, datasets)


def write_summary(comm, directory, summary):
    """summary.json (rank 0)."""
    if comm.rank == 0:
        with open(os.path.join(directory, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)


def _xyz(vectors):
    """(n, 2) vectors as (n, 3) with z = 0."""
    return np.concatenate([vectors, np.zeros((len(vectors), 1))], axis=1)
