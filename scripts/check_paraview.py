"""Open a run's particles.xdmf in ParaView and check it against the snapshots (pvbatch script).

    xvfb-run -a pvbatch scripts/check_paraview.py out/demo/dam_break/particles.xdmf \
        --png out/demo/paraview.png [--first-png out/demo/paraview_first.png]

(`make check-paraview` does this on the demo's run.) ParaView opens the index with the reader
it picks for .xdmf by itself (OpenDataFile, Xdmf3ReaderS in Debian's 5.11); the script checks

- its time steps against the snapshots/particles_*.h5 files beside the index (their number and
  each file's `time` attribute), and that the index lists exactly those files;
- at every time step, the number of points and cells (one vertex cell per particle) against
  the snapshot's particle count, the positions, and every field the snapshot holds (all its
  datasets but `position` and `vertex`: velocity, pressure, free_surface, normal, curvature,
  kind, id, rank, as the run wrote them), component by component, against the HDF5 data;

then renders the particles coloured by pressure at the last step into --png (and at the first
into --first-png). It exits with status 1 and one line per problem on any mismatch, 2 on bad
arguments. Rendering needs an X display (Debian's ParaView renders through X only, even with
--force-offscreen-rendering): run it under `xvfb-run -a`, or give --no-render to check the data
alone without one.

The path given is made absolute before ParaView sees it: in pvpython and pvbatch, ParaView
5.11's XDMF 3 readers (Xdmf3ReaderS, Xdmf3ReaderT) find the HDF5 files the index names relative
to the path they were given, taking what precedes its last slash as the directory; a bare
`particles.xdmf` has none, so they look for `particles.xdmfsnapshots/particles_00000.h5` and
pvbatch aborts. `./particles.xdmf` or a full path works; the GUI (`paraview particles.xdmf`)
makes the path absolute itself, and the older XDMF Reader does not have the problem.
"""
import argparse
import glob
import os
import sys
import xml.etree.ElementTree as ET

import numpy as np

try:
    import h5py
except ImportError:  # pvbatch runs Debian's python3, which has h5py from python3-h5py(-mpi)
    sys.exit("check_paraview: h5py is missing from pvbatch's Python (apt-get install python3-h5py)")

from paraview import servermanager
from paraview.simple import (ColorBy, Delete, GetActiveViewOrCreate, GetColorTransferFunction,
                             GetScalarBar, GetViews, Hide, MergeBlocks, OpenDataFile,
                             SaveScreenshot, Show, Text)
from vtkmodules.util.numpy_support import vtk_to_numpy

IGNORED = ("position", "vertex")  # the geometry and the poly-vertex connectivity, not fields


class Problems:
    """Mismatches, each printed as it is found (pvbatch aborts on some errors of its own)."""

    def __init__(self):
        self.count = 0

    def add(self, message):
        self.count += 1
        print(f"check_paraview: {message}", file=sys.stderr, flush=True)

    def finish(self, index):
        print(f"check_paraview: {self.count} problem(s) with {index}", file=sys.stderr)
        return 1


def snapshots_on_disk(directory):
    """[(h5 path relative to directory, time, {dataset: array})] sorted by file name."""
    found = []
    for path in sorted(glob.glob(os.path.join(directory, "snapshots", "particles_*.h5"))):
        with h5py.File(path, "r") as f:
            data = {name: f[name][...] for name in f}
            found.append((os.path.relpath(path, directory), float(f.attrs["time"]), data))
    return found


def indexed_files(index):
    """[(time, h5 path)] of the grids of the index's temporal collection, in order."""
    root = ET.parse(index).getroot()
    out = []
    for grid in root.iter("Grid"):
        if grid.get("GridType") == "Collection":
            continue
        time = grid.find("Time")
        item = grid.find("Geometry/DataItem")
        out.append((float(time.get("Value")) if time is not None else None,
                    item.text.strip().split(":")[0]))
    return out


def same_time(a, b):
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def fetch(reader, time):
    """The reader's output at `time` as one VTK data set, fetched to this process."""
    reader.UpdatePipeline(time)
    data = servermanager.Fetch(reader)
    if data.IsA("vtkCompositeDataSet"):  # not what the index makes, but do not fail on it here
        merged = MergeBlocks(Input=reader)
        merged.UpdatePipeline(time)
        data = servermanager.Fetch(merged)
    return data


def compare_step(problems, label, data, h5data):
    n = len(h5data["position"])
    if data.GetNumberOfPoints() != n:
        problems.add(f"{label}: ParaView has {data.GetNumberOfPoints()} points, the snapshot "
                     f"{n} particles")
        return
    if data.GetNumberOfCells() != n:
        problems.add(f"{label}: ParaView has {data.GetNumberOfCells()} cells for {n} "
                     f"particles (one vertex cell each expected)")
    if n and not np.array_equal(vtk_to_numpy(data.GetPoints().GetData()), h5data["position"]):
        problems.add(f"{label}: the points differ from the snapshot's positions")
    arrays = data.GetPointData()
    for name, expected in sorted(h5data.items()):
        if name in IGNORED:
            continue
        array = arrays.GetArray(name)
        if array is None:
            problems.add(f"{label}: field {name!r} is missing in ParaView")
            continue
        got = vtk_to_numpy(array) if n else np.zeros(expected.shape)
        if got.shape != expected.shape:
            problems.add(f"{label}: field {name!r} has shape {got.shape} in ParaView, "
                         f"{expected.shape} in the snapshot")
        elif not np.array_equal(got, expected):
            worst = np.max(np.abs(got.astype(float) - expected.astype(float)))
            problems.add(f"{label}: field {name!r} differs from the snapshot (max |diff| "
                         f"{worst:.3g})")


def render(reader, time, path, label, field, low, high):
    """The particles coloured by `field` (low .. high) at `time`, into the PNG `path`."""
    view = GetActiveViewOrCreate("RenderView")
    view.ViewSize = [1200, 800]
    view.ViewTime = time
    view.OrientationAxesVisibility = 0
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    view.Background = [1.0, 1.0, 1.0]
    display = Show(reader, view)
    display.SetRepresentationType("Points")
    display.PointSize = 4
    display.RenderPointsAsSpheres = 1
    ColorBy(display, ("POINTS", field))
    colours = GetColorTransferFunction(field)
    colours.AutomaticRescaleRangeMode = "Never"
    colours.RescaleTransferFunction(low, high)
    display.SetScalarBarVisibility(view, True)
    bar = GetScalarBar(colours, view)
    bar.Title, bar.ComponentTitle = field, ""
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    bar.AutomaticLabelFormat, bar.LabelFormat, bar.RangeLabelFormat = 0, "%.6g", "%.6g"
    text = Text(Text=label)
    caption = Show(text, view)
    caption.Color = [0.0, 0.0, 0.0]
    caption.WindowLocation = "Upper Center"
    view.InteractionMode = "2D"
    view.CameraPosition = [0.0, 0.0, 1.0]
    view.CameraFocalPoint = [0.0, 0.0, 0.0]
    view.CameraViewUp = [0.0, 1.0, 0.0]
    view.ResetCamera()
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    if os.path.exists(path):
        os.remove(path)  # so that an old image does not pass for a new one
    SaveScreenshot(path, view, ImageResolution=[1200, 800])
    Hide(text, view)
    Delete(text)
    if not os.path.exists(path) or os.path.getsize(path) == 0:
        return f"{path}: ParaView wrote no image"
    return None


def main(argv):
    parser = argparse.ArgumentParser(prog="pvbatch scripts/check_paraview.py",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("index", help="a run's particles.xdmf")
    parser.add_argument("--png", help="the particles coloured by pressure at the last step")
    parser.add_argument("--first-png", help="the same at the first step")
    parser.add_argument("--no-render", action="store_true", help="check the data only")
    args = parser.parse_args(argv)

    index = os.path.abspath(args.index)  # see the module's docstring: a bare name fails in 5.11
    directory = os.path.dirname(index)
    if not os.path.isfile(index):
        print(f"check_paraview: {args.index}: no such file", file=sys.stderr)
        return 2
    render_wanted = (args.png or args.first_png) and not args.no_render
    if render_wanted and not os.environ.get("DISPLAY"):
        print("check_paraview: no DISPLAY, and Debian's pvbatch renders through X: run it under "
              "`xvfb-run -a pvbatch ...`, or give --no-render", file=sys.stderr)
        return 2

    problems = Problems()
    snapshots = snapshots_on_disk(directory)
    if not snapshots:
        print(f"check_paraview: no snapshots/particles_*.h5 beside {index}", file=sys.stderr)
        return 1
    times = [t for _, t, _ in snapshots]
    for (name_a, a, _), (name_b, b, _) in zip(snapshots, snapshots[1:]):
        if b <= a:
            problems.add(f"{name_b}: time {b!r}, not after {name_a}'s {a!r}")

    listed = dict((name, t) for t, name in indexed_files(index))
    on_disk = {name: t for name, t, _ in snapshots}
    for name in sorted(set(on_disk) - set(listed)):
        problems.add(f"{name} is not in the index")
    for name in sorted(set(listed) - set(on_disk)):
        problems.add(f"the index lists {name}, which is not there")
    for name in sorted(set(listed) & set(on_disk)):
        if listed[name] is None or not same_time(listed[name], on_disk[name]):
            problems.add(f"{name}: time {on_disk[name]!r} in the file, {listed[name]!r} in "
                         f"the index")
    if set(listed) - set(on_disk):  # ParaView would abort on the missing file
        return problems.finish(index)

    reader = OpenDataFile(index)
    if reader is None:
        print(f"check_paraview: ParaView found no reader for {index}", file=sys.stderr)
        return 1
    reader_name = reader.GetXMLName()
    steps = reader.TimestepValues  # a list, one number for a single step, None for none
    steps = list(steps) if hasattr(steps, "__len__") else [] if steps is None else [steps]
    print(f"{servermanager.vtkSMProxyManager.GetParaViewSourceVersion()}, reader {reader_name}: "
          f"{len(steps)} time steps, point fields {sorted(reader.PointArrays)}")
    if len(steps) != len(snapshots):
        problems.add(f"ParaView has {len(steps)} time steps, snapshots/ {len(snapshots)} files")
    for step, (name, t_file, _) in zip(steps, snapshots):
        if not same_time(step, t_file):
            problems.add(f"{name}: time {t_file:.12g}, ParaView's step {step:.12g}")

    fields = sorted(set().union(*(set(d) for _, _, d in snapshots)) - set(IGNORED))
    for number, (name, t_file, h5data) in enumerate(snapshots):
        if number < len(steps):
            compare_step(problems, f"{name} (t = {t_file:.6g})", fetch(reader, steps[number]),
                         h5data)
    counts = [len(d["position"]) for _, _, d in snapshots]
    print(f"checked {len(snapshots)} snapshots, t = {times[0]:.6g} .. {times[-1]:.6g}, "
          f"{min(counts)} .. {max(counts)} particles, fields {fields}")

    if render_wanted and steps:
        # Each image gets its field's range at its step; a uniform field (the pressure at t = 0,
        # before the first solve) says so. A run whose output.fields leave out the pressure is
        # coloured by kind.
        field = "pressure" if all("pressure" in d for _, _, d in snapshots) else "kind"
        for path, number in ((args.first_png, 0), (args.png, len(steps) - 1)):
            if path:
                values = snapshots[min(number, len(snapshots) - 1)][2][field]
                low, high = (float(values.min()), float(values.max())) if len(values) else (0, 1)
                label = (f"{os.path.basename(directory)}: t = {steps[number]:.6g}, "
                         f"{len(values)} particles, coloured by {field}"
                         + (f" ({low:g} everywhere)" if high == low else ""))
                high = high if high > low else low + 1.0
                error = render(reader, steps[number], path, label, field, low, high)
                if error:
                    problems.add(error)
                else:
                    print(f"wrote {path} (t = {steps[number]:.6g})")

    if problems.count:
        return problems.finish(index)
    print(f"ParaView reads {index}: every time step and field matches the snapshots")
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    # Views left for the interpreter's shutdown make sys.exit end in an X error (GLXBadContext)
    # and exit status 1 under xvfb-run: delete them first.
    for leftover in GetViews():
        Delete(leftover)
    sys.exit(status)
