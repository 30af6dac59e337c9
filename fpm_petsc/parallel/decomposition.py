"""Spatial decomposition by recursive coordinate bisection (RCB), and particle migration.

Space is cut into one box per rank: each cut splits a node's ranks in two and its particles'
load (each particle's weight, 1 by default) in the same proportion, across the longest side of
the node's particle bounding box. Only loads and bounding boxes are reduced; no rank sees another
rank's particles.
"""
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from .reductions import allreduce_array

_BISECTION_STEPS = 60


@dataclass(frozen=True)
class RCB:
    """A binary tree of axis-aligned cuts whose leaves are ranks.

    Node k splits ranks [lo[k], hi[k]) at x[axis[k]] = cut[k]: points below the cut go to the
    child left[k], the others to right[k]; a leaf (left[k] < 0) is rank lo[k].
    """

    dim: int
    lo: np.ndarray
    hi: np.ndarray
    axis: np.ndarray
    cut: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @classmethod
    def build(cls, comm, x, weights=None):
        """Balance the owned positions x (n, dim) of all ranks over comm.size boxes, each
        particle counted with its weight (n,) where one is given (collective)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, _dim_of(comm, x))
        weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        dim = x.shape[1]
        nodes = [[0, comm.size, 0, 0.0, -1, -1]]  # lo, hi, axis, cut, left, right
        level = [0]  # the nodes being split now
        node_of = np.zeros(len(x), dtype=np.int64)  # position in `level` of each particle's node
        while level:
            splits = [k for k in level if nodes[k][1] - nodes[k][0] > 1]
            if not splits:
                break
            slot = {k: s for s, k in enumerate(level)}
            active = np.array([slot[k] for k in splits])
            counts, box_lo, box_hi = _node_stats(comm, x, weights, node_of, len(level))
            axis = np.argmax(box_hi[active] - box_lo[active], axis=1)
            n_left = np.array([(nodes[k][1] - nodes[k][0]) // 2 for k in splits])
            n_ranks = np.array([nodes[k][1] - nodes[k][0] for k in splits])
            target = counts[active] * n_left / n_ranks
            cut = _bisect_cuts(comm, x, weights, node_of, active, axis, target,
                               box_lo[active, axis], box_hi[active, axis], len(level))
            next_level, child_of = [], {}
            for s, k in enumerate(splits):
                lo, hi = nodes[k][0], nodes[k][1]
                mid = lo + n_left[s]
                nodes[k][2:] = [int(axis[s]), float(cut[s]), len(nodes), len(nodes) + 1]
                nodes.append([lo, mid, 0, 0.0, -1, -1])
                nodes.append([mid, hi, 0, 0.0, -1, -1])
                child_of[slot[k]] = (len(nodes) - 2, len(nodes) - 1, int(axis[s]), float(cut[s]))
                next_level += [len(nodes) - 2, len(nodes) - 1]
            new_slot = {k: s for s, k in enumerate(next_level)}
            new_node_of = np.full(len(x), -1, dtype=np.int64)
            for s, (left, right, ax, c) in child_of.items():
                mine = node_of == s
                below = x[:, ax] < c
                new_node_of[mine & below] = new_slot[left]
                new_node_of[mine & ~below] = new_slot[right]
            node_of, level = new_node_of, next_level
        table = np.array(nodes, dtype=object)
        return cls(dim=dim,
                   lo=table[:, 0].astype(np.int64), hi=table[:, 1].astype(np.int64),
                   axis=table[:, 2].astype(np.int64), cut=table[:, 3].astype(np.float64),
                   left=table[:, 4].astype(np.int64), right=table[:, 5].astype(np.int64))

    @property
    def size(self):
        return int(self.hi[0] - self.lo[0])

    def owner(self, x):
        """The rank whose box holds each position x (n, dim) (local)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
        node = np.zeros(len(x), dtype=np.int64)
        while True:
            inner = self.left[node] >= 0
            if not inner.any():
                return self.lo[node]
            k = node[inner]
            below = x[inner, self.axis[k]] < self.cut[k]
            node[inner] = np.where(below, self.left[k], self.right[k])

    def boxes(self, domain=None):
        """(size, 2, dim) array of each rank's box [lower, upper]; outer faces are infinite,
        except in the periodic directions of `domain`, where they are the domain's faces."""
        lower, upper = (np.full(self.dim, -np.inf), np.full(self.dim, np.inf)) \
            if domain is None else domain.bounds(self.dim)
        out = np.empty((self.size, 2, self.dim))
        stack = [(0, lower, upper)]
        while stack:
            k, lo, hi = stack.pop()
            if self.left[k] < 0:
                out[self.lo[k]] = lo, hi
                continue
            a, c = self.axis[k], self.cut[k]
            left_hi, right_lo = hi.copy(), lo.copy()
            left_hi[a], right_lo[a] = c, c
            stack += [(self.left[k], lo, left_hi), (self.right[k], right_lo, hi)]
        return out

    def neighbour_ranks(self, rank, h, shifts=None, domain=None):
        """Ranks whose boxes come within distance h of the box of `rank` moved by one of the
        image `shifts` (k, dim) (just the box itself by default); `rank` itself only for a
        non-zero shift (its own periodic images)."""
        boxes = self.boxes(domain)
        shifts = np.zeros((1, self.dim)) if shifts is None else shifts
        near = np.zeros(self.size, dtype=bool)
        lower = np.arange(self.size) < rank  # the pair's arithmetic from the lower rank's side,
        for s in shifts:                     # so that both ranks of a pair find each other
            gap = np.where(lower[:, None, None], _box_gap(boxes, boxes[rank] + s),
                           _box_gap(boxes[rank], boxes - s))[:, 0]
            close = np.sqrt((gap ** 2).sum(axis=1)) <= h
            close[rank] &= bool(np.any(s != 0))
            near |= close
        return np.flatnonzero(near)


def distance_to_box(x, box):
    """Euclidean distance of each point x (n, dim) to the box [box[0], box[1]]."""
    gap = _gap(x, x, box[0], box[1])
    return np.sqrt((gap ** 2).sum(axis=1))


def _box_gap(a, b):
    """Per axis, the gap between the boxes a and b ([lower, upper], broadcasting over leading
    axes), 0 where they overlap; shape (..., 1, dim)."""
    a, b = np.asarray(a), np.asarray(b)
    return _gap(a[..., 0:1, :], a[..., 1:2, :], b[..., 0:1, :], b[..., 1:2, :])


def _gap(lower_a, upper_a, lower_b, upper_b):
    """Per axis, the gap between [lower_a, upper_a] and [lower_b, upper_b], 0 where they
    overlap (a point is the box [x, x])."""
    return np.maximum(0.0, np.maximum(lower_b - upper_a, lower_a - upper_b))


def _dim_of(comm, x):
    x = np.asarray(x)
    local = x.shape[1] if x.ndim == 2 else 0
    return comm.allreduce(local, op=MPI.MAX)


def _node_stats(comm, x, weights, node_of, n_nodes):
    """Per node: load (the particles' weights, or their count) and bounding box over all ranks
    (collective)."""
    dim = x.shape[1]
    counts = np.bincount(node_of, weights=weights, minlength=n_nodes).astype(np.float64)
    lo = np.full((n_nodes, dim), np.inf)
    hi = np.full((n_nodes, dim), -np.inf)
    if len(x):
        order = np.argsort(node_of, kind="stable")
        groups, starts = np.unique(node_of[order], return_index=True)
        lo[groups] = np.minimum.reduceat(x[order], starts, axis=0)
        hi[groups] = np.maximum.reduceat(x[order], starts, axis=0)
    counts = allreduce_array(comm, counts, MPI.SUM)
    lo = allreduce_array(comm, lo, MPI.MIN)
    hi = allreduce_array(comm, hi, MPI.MAX)
    empty = counts == 0
    lo[empty], hi[empty] = 0.0, 0.0
    return counts, lo, hi


def _bisect_cuts(comm, x, weights, node_of, active, axis, target, lo, hi, n_nodes):
    """Cuts c with the load of x[axis] < c (the weights' sum, or the count) closest to target in
    each active node (collective)."""
    lo, hi = lo.copy(), hi.copy()
    hi = hi + 1e-12 * np.maximum(1.0, np.abs(hi))  # so that the cut can pass the last particle
    axis_of = np.zeros(n_nodes, dtype=np.int64)
    axis_of[active] = axis
    in_active = np.isin(node_of, active)
    rows = np.flatnonzero(in_active)
    coord = x[rows, axis_of[node_of[rows]]] if len(rows) else np.zeros(0)
    slot = np.full(n_nodes, -1)
    slot[active] = np.arange(len(active))
    owner = slot[node_of[rows]]
    row_weights = None if weights is None else weights[rows]
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        below = coord < mid[owner]
        count = np.bincount(owner[below], minlength=len(active),
                            weights=None if row_weights is None else row_weights[below])
        count = allreduce_array(comm, count.astype(np.float64), MPI.SUM)
        too_few = count < target
        lo = np.where(too_few, mid, lo)
        hi = np.where(too_few, hi, mid)
    return hi


def needs_rebalance(comm, load, tolerance=0.1):
    """True on all ranks when the largest load (a rank's particles' weights summed, or their
    count) exceeds the mean by more than `tolerance`."""
    loads = comm.allgather(float(load))
    mean = sum(loads) / len(loads)
    return mean > 0 and max(loads) > (1.0 + tolerance) * mean


def migrate(comm, destination, arrays):
    """Send each particle to its destination rank (collective: one alltoall of the counts, one
    Alltoallv of the leaving particles' rows of every array packed side by side as bytes; the
    staying ones are not packed: at 1e5 particles on one rank 12 -> 2 ms a step).

    arrays: dict name -> per-particle array (first axis = particles), all of the same length as
    `destination`. Returns the same dict for the particles this rank now owns, ordered by source
    rank and, within a source, by their order there.
    """
    destination = np.asarray(destination, dtype=np.int64)
    staying = destination == comm.rank
    send_counts = np.bincount(destination, minlength=comm.size).astype(np.int64)
    send_counts[comm.rank] = 0
    recv_counts = np.array(comm.alltoall(send_counts.tolist()), dtype=np.int64)
    n_recv = int(recv_counts.sum())
    leaving = np.flatnonzero(~staying)
    order = leaving[np.argsort(destination[leaving], kind="stable")]
    layout, rows = [], []
    for name, values in arrays.items():
        values = np.asarray(values)
        width = values.dtype.itemsize * int(np.prod(values.shape[1:], dtype=np.int64))
        layout.append((name, values, width))
        rows.append(np.ascontiguousarray(values[order]).view(np.uint8).reshape(len(order), width))
    row_bytes = sum(w for *_, w in layout)
    packed = np.ascontiguousarray(np.concatenate(rows, axis=1)) if rows and len(order) \
        else np.zeros((len(order), row_bytes), np.uint8)
    received = np.empty((n_recv, row_bytes), dtype=np.uint8)
    send = (send_counts * row_bytes, _displacements(send_counts) * row_bytes)
    recv = (recv_counts * row_bytes, _displacements(recv_counts) * row_bytes)
    comm.Alltoallv([packed.reshape(-1), send, MPI.BYTE], [received.reshape(-1), recv, MPI.BYTE])
    before = int(recv_counts[:comm.rank].sum())  # rows from the lower ranks come first
    out, start = {}, 0
    for name, values, width in layout:
        column = np.ascontiguousarray(received[:, start:start + width]).view(values.dtype)
        column = column.reshape((n_recv,) + values.shape[1:])
        out[name] = np.concatenate([column[:before], values[staying], column[before:]])
        start += width
    return out


def previous_rows(comm, ids_then, offset_then, ids_now):
    """For each permanent id in ids_now (this rank's particles now), its global row in an
    earlier numbering, where rank r held ids_then in rows offset_then + 0, 1, ...; -1 for an id
    no rank held (collective). An id this rank held then is looked up here; the others (the
    particles that changed rank) meet at the rank id % size, so no rank sees more than its
    share of them."""
    ids_then = np.asarray(ids_then, dtype=np.int64)
    ids_now = np.asarray(ids_now, dtype=np.int64)
    rows_then = offset_then + np.arange(len(ids_then), dtype=np.int64)
    rows = _look_up(ids_then, rows_then, ids_now)
    if comm.size == 1:
        return rows
    gone = ~np.isin(ids_then, ids_now)  # left this rank (or removed)
    book = migrate(comm, ids_then[gone] % comm.size, {"id": ids_then[gone], "row": rows_then[gone]})
    missing = np.flatnonzero(rows < 0)
    asked = migrate(comm, ids_now[missing] % comm.size,
                    {"id": ids_now[missing],
                     "rank": np.full(len(missing), comm.rank, np.int64), "index": missing})
    answer = migrate(comm, asked["rank"], {"index": asked["index"],
                                           "row": _look_up(book["id"], book["row"], asked["id"])})
    rows[answer["index"]] = answer["row"]
    return rows


def _look_up(keys, values, wanted):
    """values[k] where keys[k] == wanted, -1 where no key is (local)."""
    if not len(keys):
        return np.full(len(wanted), -1, dtype=np.int64)
    order = np.argsort(keys, kind="stable")
    where = np.minimum(np.searchsorted(keys[order], wanted), len(keys) - 1)
    return np.where(keys[order][where] == wanted, values[order][where], -1).astype(np.int64)


def _displacements(counts):
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
