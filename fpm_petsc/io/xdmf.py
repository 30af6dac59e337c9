"""The XDMF index that lets ParaView open all particle snapshots as one time series.

Each snapshot is an HDF5 file (written in parallel, see hdf5.py); the index lists them as a
temporal collection of poly-vertex grids. Only rank 0 writes it, from the counts and times it is
given. It is appended to (TimeSeriesIndex): each new grid is written over the closing tags with
the closing tags after it, in one write at their offset, so that between snapshots the file is
always a complete document, its bytes before the closing tags never change, and a snapshot
costs one grid however many came before (rewriting the whole index at every snapshot was
quadratic in their number). A run that starts over (or restarts) writes it whole once, through a
temporary file.
"""
import os
from xml.sax.saxutils import quoteattr

VECTORS = ("position", "velocity", "normal")


def _item(path, name, shape, dtype):
    number = "Int" if dtype.kind in "iub" else "Float"
    precision = dtype.itemsize if number == "Float" else max(dtype.itemsize, 1)
    dims = " ".join(str(d) for d in shape)
    return (f'<DataItem Dimensions="{dims}" NumberType="{number}" Precision="{precision}" '
            f'Format="HDF">{path}:/{name}</DataItem>')


def _grid(time, h5, datasets, with_time=True):
    """One snapshot as an XDMF poly-vertex grid (its time as a Time element, for collections)."""
    n = datasets["position"][0][0]
    parts = [f'<Grid Name={quoteattr(f"t={time:.6g}")} GridType="Uniform">']
    if with_time:
        parts.append(f'<Time Value="{time:.12g}"/>')
    parts += [f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" '
             f'NodesPerElement="1">' + _item(h5, "vertex", *datasets["vertex"]) + '</Topology>',
             '<Geometry GeometryType="XYZ">' + _item(h5, "position", *datasets["position"])
             + '</Geometry>']
    for name, (shape, dtype) in sorted(datasets.items()):
        if name in ("position", "vertex"):
            continue
        kind = "Vector" if name in VECTORS else "Scalar"
        parts.append(f'<Attribute Name="{name}" AttributeType="{kind}" Center="Node">'
                     + _item(h5, name, shape, dtype) + '</Attribute>')
    parts.append('</Grid>')
    return "\n".join(parts)


HEAD = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n<Domain>\n'
        '<Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n')
TAIL = '</Grid>\n</Domain>\n</Xdmf>\n'


def _write(path, text):
    temporary = path + ".tmp"
    with open(temporary, "w") as f:
        f.write(text)
    os.replace(temporary, path)


def write_index(path, snapshots):
    """Write the XDMF file `path` whole for snapshots = [(time, h5 path relative to the index,
    {dataset name: (shape, numpy dtype)})], each holding "position" (n, 3) and "vertex" (the
    row numbers 0 .. n-1, the poly-vertex connectivity) (local: call on one rank)."""
    _write(path, HEAD + "".join(_grid(*snapshot) + "\n" for snapshot in snapshots) + TAIL)


class TimeSeriesIndex:
    """The XDMF index at `path`, written whole for the snapshots given, then appended to one
    snapshot at a time (local: on one rank)."""

    def __init__(self, path, snapshots=()):
        self.path = path
        write_index(path, snapshots)
        self._tail_at = os.path.getsize(path) - len(TAIL.encode())

    def append(self, time, h5, datasets):
        """Add a snapshot (as write_index's entries): its grid and the closing tags, written
        in one pwrite over the old closing tags."""
        data = (_grid(time, h5, datasets) + "\n" + TAIL).encode()
        fd = os.open(self.path, os.O_WRONLY)
        try:
            written = os.pwrite(fd, data, self._tail_at)
        finally:
            os.close(fd)
        if written != len(data):
            raise OSError(f"{self.path}: wrote {written} of {len(data)} bytes of a snapshot's grid")
        self._tail_at += len(data) - len(TAIL.encode())


def write_single(path, time, h5, datasets):
    """An XDMF file for one snapshot (one grid without a Time element: what meshio.read
    opens; the time is in the grid's name) (local)."""
    _write(path, '<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n<Domain>\n'
           + _grid(time, h5, datasets, with_time=False) + '\n</Domain>\n</Xdmf>\n')


def entries_from_files(directory, count):
    """The index entries of the first `count` snapshots already in directory/snapshots (to go on
    indexing them after a restart) (local)."""
    import h5py

    entries = []
    for index in range(count):
        name = f"snapshots/particles_{index:05d}.h5"
        path = os.path.join(directory, name)
        if not os.path.exists(path):
            continue
        with h5py.File(path, "r") as f:
            entries.append((float(f.attrs["time"]), name,
                            {k: (f[k].shape, f[k].dtype) for k in f}))
    return entries
