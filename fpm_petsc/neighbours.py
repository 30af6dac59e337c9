"""Neighbour lists of the owned particles over owned + ghost particles."""
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .kernels import get as kernels


@dataclass(frozen=True)
class Neighbours:
    """CSR lists: the neighbours of owned particle i are local particles idx[ptr[i]:ptr[i+1]]
    (local = owned followed by ghosts), all within the radius, i itself excluded. The local
    indices (idx, rows()) are int32, the offsets (ptr) int64: at 1e5 particles the lists and
    what derives from them were a third of the step's arrays (docs/benchmark.md, "Memory")."""

    ptr: np.ndarray
    idx: np.ndarray
    radius: float

    @property
    def n_rows(self):
        return len(self.ptr) - 1

    def counts(self):
        """Number of neighbours of each owned particle."""
        return np.diff(self.ptr)

    def rows(self):
        """The owned particle (row) of every entry of idx (computed once)."""
        return self._rows

    @cached_property
    def _rows(self):
        return kernels().row_of(self.ptr, self.n_rows)

    def entries(self, rows):
        """(entries, owner): the positions in idx of the neighbour entries of the owned
        particles `rows` (indices), row after row, and the position in `rows` of each."""
        return row_entries(self.ptr, rows)

    def entries_to(self, rows, marked):
        """The positions in idx, in order, of the entries of the owned particles `rows` (a
        mask) whose neighbour is marked in the local mask `marked`: the rows' own entries
        alone, without a pass over every entry."""
        entries, _ = self.entries(np.flatnonzero(rows))
        return entries[marked[self.idx[entries]]]

    def count_marked(self, marked, backend="compiled"):
        """How many neighbours of each owned particle are marked in the local mask `marked`
        (int64)."""
        return kernels(backend).count_marked(self.ptr, self.idx, self.n_rows, marked)

    def nearest(self, x_local, keep):
        """(neighbour, distance) of each owned particle's nearest neighbour among the entries
        marked in `keep` (a mask over idx, or their positions in order): its local index (the
        first listed of equally near ones) and the distance; -1 and inf where none is marked."""
        rows, idx = self.rows()[keep], self.idx[keep]
        d2 = ((x_local[idx] - x_local[rows]) ** 2).sum(axis=1)
        order = np.lexsort((d2, rows))  # each row's entries, nearest first
        first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]] if len(order) else order
        neighbour = np.full(self.n_rows, -1, dtype=np.int64)
        distance = np.full(self.n_rows, np.inf)
        neighbour[rows[first]] = idx[first]
        distance[rows[first]] = np.sqrt(d2[first])
        return neighbour, distance

    def weights(self, x_local, h, alpha, backend="compiled"):
        """The WLS weight of every entry for the positions x_local (the kernels'
        neighbour_weights), computed once per positions array, h and alpha: the derivative,
        Poisson and fit kernels of a step share it (the exp was 0.3 us of each kernel's 1-2.4
        us a row)."""
        cache = self.__dict__.setdefault("_weights", [])
        for x, key, w in cache:
            if x is x_local and key == (h, alpha):
                return w
        w = kernels(backend).neighbour_weights(x_local, self.ptr, self.idx, self.n_rows,
                                               float(h), float(alpha))
        cache.append((x_local, (h, alpha), w))
        return w

    def subset(self, keep):
        """The lists with only the entries where `keep` (a mask over idx, or their positions in
        order) is True (with the weights computed so far). A mask takes one compiled pass
        (keep_entries: 14 -> 4 ms at 1e5 particles, where NumPy's gather, compress and bincount
        went over every entry three times)."""
        keep = np.asarray(keep)
        if keep.dtype == bool:
            ptr, idx = kernels().keep_entries(self.ptr, self.idx, self.n_rows, keep)
            kept = Neighbours(ptr=ptr.astype(self.ptr.dtype), idx=idx, radius=self.radius)
        else:
            rows = self.rows()[keep]
            ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=self.n_rows))])
            kept = Neighbours(ptr=ptr.astype(self.ptr.dtype), idx=self.idx[keep],
                              radius=self.radius)
            kept.__dict__["_rows"] = rows  # rows()'s cache: the entries' rows are these
        kept.__dict__["_weights"] = [(x, key, w[keep]) for x, key, w in
                                     self.__dict__.get("_weights", [])]
        return kept

    def among(self, marked):
        """The lists with only the entries whose neighbour is marked in the local mask `marked`
        (with the weights computed so far): subset without a mask over every entry."""
        if self.__dict__.get("_weights"):
            return self.subset(np.asarray(marked, dtype=bool)[self.idx])
        ptr, idx = kernels().keep_entries(self.ptr, self.idx, self.n_rows, marked,
                                          by_column=True)
        return Neighbours(ptr=ptr.astype(self.ptr.dtype), idx=idx, radius=self.radius)


def row_entries(ptr, rows):
    """(entries, owner): the positions of the entries of the CSR rows `rows` (indices) of the
    row offsets ptr, row after row, and the position in `rows` of each: the rows' own entries,
    without a mask over every entry."""
    rows = np.asarray(rows, dtype=np.int64)
    counts = ptr[rows + 1] - ptr[rows]
    owner = np.repeat(np.arange(len(rows)), counts)
    starts = np.cumsum(counts) - counts
    return ptr[rows][owner] + np.arange(counts.sum()) - starts[owner], owner


def find_neighbours(x_local, n_owned, radius, backend="compiled"):
    """Neighbours within `radius` of the first n_owned of the local positions x_local (local)."""
    x_local = np.ascontiguousarray(x_local, dtype=np.float64)
    ptr, idx = kernels(backend).neighbours(x_local, int(n_owned), float(radius))
    return Neighbours(ptr=ptr, idx=idx, radius=float(radius))
