"""Particle fields in HDF5: every rank writes its own rows of each dataset (h5py's `mpio`
driver under mpirun, plain h5py on one rank); no rank gathers the particles of another. On
several ranks the rows are written collectively (MPI-IO collective buffering), a rank with no
rows taking part with an empty selection (h5py's slicing skips those, and the other ranks would
wait for it)."""
import h5py
import numpy as np
from h5py import h5fd, h5p, h5s

from ..parallel import owned_offset


def _open(comm, path, mode):
    if comm.size == 1:
        return h5py.File(path, mode)
    if not h5py.get_config().mpi:
        raise RuntimeError("writing on several ranks needs h5py built with MPI "
                           "(Debian's python3-h5py-mpi, loaded when run under mpirun)")
    return h5py.File(path, mode, driver="mpio", comm=comm)


def write_particles(comm, path, fields, attributes=None):
    """Write the per-particle arrays `fields` (name -> (n_owned, ...)) of all ranks into one file
    at `path`, rank after rank, with `attributes` on the root (collective)."""
    n = len(next(iter(fields.values()))) if fields else 0
    offset, total = owned_offset(comm, n)
    with _open(comm, path, "w") as f:
        for name, values in attributes.items() if attributes else ():
            f.attrs[name] = values
        for name in sorted(fields):  # the same order on every rank
            values = np.ascontiguousarray(fields[name])
            dataset = f.create_dataset(name, shape=(total,) + values.shape[1:], dtype=values.dtype)
            if comm.size > 1:
                _write_collectively(dataset, offset, values)
            elif n:
                dataset[offset:offset + n] = values


def _write_collectively(dataset, offset, values):
    """values into the rows offset, offset + 1, ... of `dataset`, collectively (collective)."""
    n, rest = len(values), values.shape[1:]
    file_space = dataset.id.get_space()
    memory = h5s.create_simple((max(n, 1),) + rest)
    if n:
        file_space.select_hyperslab((offset,) + (0,) * len(rest), (n,) + rest)
    else:
        file_space.select_none()
        memory.select_none()
        values = np.zeros((1,) + rest, dtype=values.dtype)
    transfer = h5p.create(h5p.DATASET_XFER)
    transfer.set_dxpl_mpio(h5fd.MPIO_COLLECTIVE)
    dataset.id.write(memory, file_space, values, dxpl=transfer)


def read_particles(path, names=None, rows=None):
    """name -> array of the datasets in `path` (all, or `names`), optionally only `rows` (a slice)
    (local: for post-processing and tests)."""
    with h5py.File(path, "r") as f:
        names = names or list(f.keys())
        part = slice(None) if rows is None else rows
        return {name: f[name][part] for name in names}
