"""Particle fields in HDF5: every rank writes its own rows of each dataset (h5py's `mpio`
driver under mpirun, plain h5py on one rank); no rank gathers the particles of another."""
import h5py
import numpy as np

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
            values = np.asarray(fields[name])
            dataset = f.create_dataset(name, shape=(total,) + values.shape[1:], dtype=values.dtype)
            if n:
                dataset[offset:offset + n] = values


def read_particles(path, names=None, rows=None):
    """name -> array of the datasets in `path` (all, or `names`), optionally only `rows` (a slice)
    (local: for post-processing and tests)."""
    with h5py.File(path, "r") as f:
        names = names or list(f.keys())
        part = slice(None) if rows is None else rows
        return {name: f[name][part] for name in names}
