"""Reductions that work on a rank with no particles (each takes the value an empty rank adds).
Every function here is collective over `comm`."""
import numpy as np
from mpi4py import MPI


def allreduce_array(comm, values, op=MPI.SUM):
    """Elementwise reduction of a float64 array of the same shape on every rank."""
    values = np.array(values, dtype=np.float64)
    comm.Allreduce(MPI.IN_PLACE, values, op=op)
    return values


def global_sum(comm, value):
    """Sum over ranks of a scalar or array."""
    total = allreduce_array(comm, value, MPI.SUM)
    return float(total) if total.ndim == 0 else total


def global_maxima(comm, arrays, empty=-np.inf):
    """The largest element of each array over all ranks, in one reduction; `empty` for one
    that no rank has an element of."""
    local = [np.max(a) if np.size(a) else empty for a in arrays]
    return allreduce_array(comm, local, MPI.MAX)


def global_count(comm, count):
    """Sum over ranks of an integer count (a number, or a boolean mask's True entries)."""
    return global_counts(comm, [count])[0]


def global_counts(comm, counts):
    """Sums over ranks of several integer counts (numbers, or boolean masks' True entries), in
    one reduction."""
    local = [int(np.count_nonzero(c)) if np.ndim(c) else int(c) for c in counts]
    return [int(total) for total in comm.allreduce(np.array(local, dtype=np.int64), op=MPI.SUM)]


def global_max(comm, values, empty=-np.inf):
    """Largest element over all ranks; `empty` where no rank has any."""
    return float(global_maxima(comm, [values], empty)[0])


def global_min(comm, values, empty=np.inf):
    """Smallest element over all ranks; `empty` where no rank has any."""
    return -float(global_maxima(comm, [-np.asarray(values)], -empty)[0])


def global_any(comm, flag):
    """True on every rank when `flag` is true on some rank."""
    return bool(comm.allreduce(bool(flag), op=MPI.LOR))


def global_all(comm, flag):
    """True on every rank when `flag` is true on every rank."""
    return bool(comm.allreduce(bool(flag), op=MPI.LAND))


def owned_offset(comm, n_owned):
    """(first global index of this rank's owned particles, global count)."""
    offset = comm.exscan(int(n_owned), op=MPI.SUM)
    return (offset or 0) if comm.rank else 0, comm.allreduce(int(n_owned), op=MPI.SUM)


def gathered_values(comm, values):
    """The 1D arrays `values` of all ranks, concatenated in rank order."""
    return np.concatenate([np.asarray(v) for v in comm.allgather(np.asarray(values))])


def first_given(comm, value):
    """The value of the lowest rank that gives one (not None), on every rank; None where no
    rank does (values are pickled)."""
    return next((v for v in comm.allgather(value) if v is not None), None)


def text_of_largest(comm, value, text):
    """The text of the rank with the largest value (the lowest such rank), on every rank."""
    best = comm.allreduce((float(value), comm.rank), op=MPI.MAXLOC)
    return comm.bcast(text if comm.rank == best[1] else None, root=best[1])


def largest_per_name(comm, values):
    """name -> largest value over the ranks, for the names of any rank (missing ones count 0)."""
    names = sorted(set().union(*comm.allgather(set(values))))
    return {n: comm.allreduce(float(values.get(n, 0.0)), op=MPI.MAX) for n in names}


def barrier(comm):
    """Wait until every rank has come here."""
    comm.Barrier()
