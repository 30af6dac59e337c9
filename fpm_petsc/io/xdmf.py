"""The XDMF index that lets ParaView open all particle snapshots as one time series.

Each snapshot is an HDF5 file (written in parallel, see hdf5.py); the index lists them as a
temporal collection of poly-vertex grids. Only rank 0 writes it, from the counts and times it is
given; it is rewritten after each snapshot through a temporary file, so a reader never sees a
half-written index.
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


def _write(path, body):
    temporary = path + ".tmp"
    with open(temporary, "w") as f:
        f.write('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n<Domain>\n' + body
                + '\n</Domain>\n</Xdmf>\n')
    os.replace(temporary, path)


def write_index(path, snapshots):
    """Write the XDMF file `path` for snapshots = [(time, h5 path relative to the index,
    {dataset name: (shape, numpy dtype)})], each holding "position" (n, 3) and "vertex" (the
    row numbers 0 .. n-1, the poly-vertex connectivity) (local: call on one rank)."""
    grids = [_grid(*snapshot) for snapshot in snapshots]
    _write(path, '<Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
           + "\n".join(grids) + '\n</Grid>')


def write_single(path, time, h5, datasets):
    """An XDMF file for one snapshot (one grid without a Time element: what meshio.read
    opens; the time is in the grid's name) (local)."""
    _write(path, _grid(time, h5, datasets, with_time=False))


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
