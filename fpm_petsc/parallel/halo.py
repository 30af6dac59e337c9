"""Ghost particles: copies of the particles of nearby ranks that lie within h of an owned one,
and in a periodic domain the periodic images of every rank's particles (this one's too).

Built once per step (after migration): each rank sends to each neighbouring rank (boxes within h,
under some image shift) its particles (their images) within h of that rank's box; the receiver
keeps those within h of one of its own.
Field values are then refreshed through a PETSc star forest (roots: owned particles, leaves:
ghosts), as often as needed (the local pressure iteration does it every sweep).
"""
import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from ..domain import image_shifts
from ..kernels import get as kernels
from .decomposition import distance_to_box
from .reductions import owned_offset

_TAG = 7101


class Halo:
    """The ghost layer of one rank and the exchange of owned values to it.

    ghost_x, ghost_ids, ghost_rank, ghost_index (position at the owner) and ghost_global
    (the owner's global numbering) list the ghosts ordered by (rank, image shift, index); a
    periodic image carries its shifted position and its original's id, owner, index and global
    number. Owned particles are numbered globally offset + 0 .. n_owned - 1; owned_ids are their
    permanent ids.
    """

    def __init__(self, comm, n_owned, offset, n_global, ghost_x, ghost_ids, ghost_rank,
                 ghost_index, owned_ids=None):
        self.comm = comm
        self.n_owned = int(n_owned)
        self.owned_ids = owned_ids
        self.offset = int(offset)
        self.n_global = int(n_global)
        self.ghost_x = ghost_x
        self.ghost_ids = ghost_ids
        self.ghost_rank = ghost_rank
        self.ghost_index = ghost_index
        self._sf = PETSc.SF().create(comm=comm)
        remote = np.stack([ghost_rank, ghost_index], axis=1).astype(PETSc.IntType).reshape(-1)
        self._sf.setGraph(self.n_owned, None, remote)
        self._sf.setUp()
        self._units = {}
        self._created_units = []
        self.ghost_global = self.exchange(self.offset + np.arange(self.n_owned, dtype=np.int64))

    @classmethod
    def build(cls, comm, decomposition, x, ids, h, domain=None, backend="compiled"):
        """The halo of width h for the owned positions x and permanent ids (collective). In a
        periodic `domain` the ghosts include the periodic images x + s (s: the domain's image
        shifts) of the particles of every rank, this one's too, at the shifted positions with
        the original's id and owner: a particle may be the ghost of several images."""
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, decomposition.dim)
        ids = np.asarray(ids, dtype=np.int64)
        offset, n_global = owned_offset(comm, len(x))
        boxes = decomposition.boxes(domain)
        shifts = image_shifts(domain, decomposition.dim)
        peers = decomposition.neighbour_ranks(comm.rank, h, shifts, domain)
        outgoing = {int(q): _near_box(x, ids, boxes[q], h, shifts, q == comm.rank)
                    for q in peers}
        incoming = exchange_with_peers(comm, [q for q in peers if q != comm.rank], outgoing)
        if comm.rank in outgoing:  # this rank's own images, given to itself
            incoming[comm.rank] = outgoing[comm.rank]
        gx = np.concatenate([incoming[q][0] for q in peers] + [np.zeros((0, x.shape[1]))])
        gid = np.concatenate([incoming[q][1] for q in peers] + [np.zeros(0, np.int64)])
        gidx = np.concatenate([incoming[q][2] for q in peers] + [np.zeros(0, np.int64)])
        grank = np.concatenate([np.full(len(incoming[q][1]), q, np.int64) for q in peers]
                               + [np.zeros(0, np.int64)])
        ptr, _ = kernels(backend).neighbours_of(x, gx, h)
        keep = np.flatnonzero(np.diff(ptr) > 0)
        return cls(comm, len(x), offset, n_global, gx[keep], gid[keep], grank[keep], gidx[keep],
                   owned_ids=ids)

    @property
    def n_ghost(self):
        return len(self.ghost_ids)

    def exchange(self, owned):
        """Values of the ghosts for the per-particle array `owned` (n_owned, ...) (collective)."""
        owned = np.ascontiguousarray(owned)
        if len(owned) != self.n_owned:
            raise ValueError(f"expected {self.n_owned} owned values, got {len(owned)}")
        ghosts = np.zeros((self.n_ghost,) + owned.shape[1:], dtype=owned.dtype)
        unit = self._unit(owned)
        self._sf.bcastBegin(unit, owned.reshape(-1), ghosts.reshape(-1), MPI.REPLACE)
        self._sf.bcastEnd(unit, owned.reshape(-1), ghosts.reshape(-1), MPI.REPLACE)
        return ghosts

    def local_to_global(self):
        """The global number of each local particle (owned, then ghosts)."""
        return np.concatenate([self.offset + np.arange(self.n_owned, dtype=np.int64),
                               self.ghost_global])

    def extend(self, owned):
        """owned values followed by the ghosts' values: the local array stencils act on."""
        return np.concatenate([np.asarray(owned), self.exchange(owned)])

    def _unit(self, values):
        key = (values.dtype.str, values.shape[1:])
        if key not in self._units:
            base = MPI._typedict[values.dtype.char]
            width = int(np.prod(values.shape[1:], dtype=np.int64))
            if width == 1:
                self._units[key] = base
            else:
                self._units[key] = base.Create_contiguous(width).Commit()
                self._created_units.append(self._units[key])
        return self._units[key]

    def destroy(self):
        """Free the star forest and the MPI types (the halo is rebuilt every step)."""
        for unit in self._created_units:
            unit.Free()
        self._units, self._created_units = {}, []
        self._sf.destroy()


def _near_box(x, ids, box, h, shifts, own):
    """(positions, ids, indices) of the images x + s within h of the box, for each shift s in
    order (the zero shift left out for the rank's own box)."""
    found = []
    for s in shifts[1:] if own else shifts:
        near = np.flatnonzero(distance_to_box(x + s, box) <= h)
        found.append((x[near] + s, ids[near], near.astype(np.int64)))
    return tuple(np.concatenate([f[k] for f in found]) for k in range(3))


def exchange_with_peers(comm, peers, outgoing):
    """Send outgoing[q] (pickled) to each peer q and receive theirs: {q: what q sent}
    (collective among peers only; the peers must name each other)."""
    requests, incoming = [], {}
    for q in peers:
        requests.append(comm.isend(outgoing[int(q)], dest=int(q), tag=_TAG))
    for q in peers:
        incoming[q] = comm.recv(source=int(q), tag=_TAG)
    MPI.Request.Waitall(requests)
    return incoming
