"""Reductions that work on a rank with no particles (each takes the value an empty rank adds)."""
import numpy as np
from mpi4py import MPI


def allreduce_array(comm, values, op=MPI.SUM):
    """Elementwise reduction of a float64 array of the same shape on every rank (collective)."""
    values = np.array(values, dtype=np.float64)
    comm.Allreduce(MPI.IN_PLACE, values, op=op)
    return values


def global_sum(comm, value):
    """Sum over ranks of a scalar or array (collective)."""
    total = allreduce_array(comm, value, MPI.SUM)
    return float(total) if total.ndim == 0 else total


def global_max(comm, values, empty=-np.inf):
    """Largest element over all ranks; `empty` where no rank has any (collective)."""
    values = np.asarray(values)
    local = values.max() if values.size else empty
    return comm.allreduce(float(local), op=MPI.MAX)


def global_min(comm, values, empty=np.inf):
    """Smallest element over all ranks; `empty` where no rank has any (collective)."""
    values = np.asarray(values)
    local = values.min() if values.size else empty
    return comm.allreduce(float(local), op=MPI.MIN)


def owned_offset(comm, n_owned):
    """(first global index of this rank's owned particles, global count) (collective)."""
    offset = comm.exscan(int(n_owned), op=MPI.SUM)
    return (offset or 0) if comm.rank else 0, comm.allreduce(int(n_owned), op=MPI.SUM)


def first_given(comm, value):
    """The value of the lowest rank that gives one (not None), on every rank; None where no
    rank does (collective; values are pickled)."""
    return next((v for v in comm.allgather(value) if v is not None), None)
