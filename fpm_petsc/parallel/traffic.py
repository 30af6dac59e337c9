"""What this rank asks of MPI through mpi4py: a communicator that counts as it goes (for
scripts/scaling.py; a run uses the plain one). PETSc's own messages and reductions (the Krylov
solve, the ghosts' star forest) are PETSc's log's (timers.StageTimers.petsc_traffic).

Counted per call: collectives (every rank calls them), point-to-point messages this rank sends,
and the bytes it sends to other ranks (pickled objects at their pickled size, buffers at theirs;
a collective's bytes are what this rank contributes to the others, e.g. allgather's item once
per other rank)."""
import pickle

import numpy as np
from mpi4py import MPI

COUNTS = ("collectives", "messages", "bytes")


def _pickled(obj):
    return len(pickle.dumps(obj, protocol=MPI.pickle.PROTOCOL))


def _buffer_bytes(spec):
    """Bytes of an mpi4py buffer spec: an array, or [array, ...] (the array's own size)."""
    if isinstance(spec, (list, tuple)):
        spec = spec[0]
    return 0 if spec is MPI.IN_PLACE else np.asarray(spec).nbytes


class CountingComm(MPI.Intracomm):
    """An intracommunicator on the same group and context as `comm`, counting this rank's MPI
    calls in `counts` (collectives, messages sent, bytes sent to other ranks)."""

    # petsc4py takes a communicator whose type's module is mpi4py's (the handle is the same)
    __module__ = MPI.Intracomm.__module__

    def __new__(cls, comm):
        return super().__new__(cls, comm)

    def __init__(self, comm):
        self.counts = dict.fromkeys(COUNTS, 0)

    def read(self):
        """The counts so far, in the order of COUNTS."""
        return np.array([self.counts[k] for k in COUNTS], dtype=np.float64)

    def _collective(self, sent=0):
        self.counts["collectives"] += 1
        self.counts["bytes"] += sent

    def _message(self, sent):
        self.counts["messages"] += 1
        self.counts["bytes"] += sent

    # collectives (the bytes: what this rank gives the others)
    def allreduce(self, obj, op=MPI.SUM):
        self._collective(_pickled(obj) * (self.size - 1))
        return super().allreduce(obj, op=op)

    def Allreduce(self, sendbuf, recvbuf, op=MPI.SUM):
        self._collective(_buffer_bytes(recvbuf if sendbuf is MPI.IN_PLACE else sendbuf)
                         * (self.size - 1))
        return super().Allreduce(sendbuf, recvbuf, op=op)

    def exscan(self, obj, op=MPI.SUM):
        self._collective(_pickled(obj))
        return super().exscan(obj, op=op)

    def allgather(self, obj):
        self._collective(_pickled(obj) * (self.size - 1))
        return super().allgather(obj)

    def alltoall(self, obj):
        self._collective(sum(_pickled(o) for r, o in enumerate(obj) if r != self.rank))
        return super().alltoall(obj)

    def Alltoallv(self, sendbuf, recvbuf):
        counts = np.asarray(sendbuf[1][0])
        self._collective(int(counts.sum() - counts[self.rank]))
        return super().Alltoallv(sendbuf, recvbuf)

    def bcast(self, obj, root=0):
        self._collective(_pickled(obj) * (self.size - 1) if self.rank == root else 0)
        return super().bcast(obj, root=root)

    def Barrier(self):
        self._collective()
        return super().Barrier()

    # point to point
    def isend(self, obj, dest, tag=0):
        self._message(_pickled(obj))
        return super().isend(obj, dest, tag=tag)

    def send(self, obj, dest, tag=0):
        self._message(_pickled(obj))
        return super().send(obj, dest, tag=tag)
