"""Pictures of a run (post-processing, one process): particles coloured by a field at chosen
times, and the diagnostics as time series."""
import os

import numpy as np

from .io.results import read_diagnostics, read_snapshot, snapshot_paths

SERIES = ("max_speed", "kinetic_energy", "mean_pressure", "volume", "n_free_surface",
          "pressure_iterations")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_particles(snapshots, field, path, title=""):
    """One panel per snapshot: fluid particles coloured by `field` ("speed" or a stored scalar),
    walls in grey."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(snapshots), figsize=(4 * len(snapshots), 4.2), squeeze=False)
    for ax, s in zip(axes[0], snapshots):
        fluid = s["kind"] == 0
        x = s["position"]
        value = np.linalg.norm(s["velocity"], axis=1) if field == "speed" else s[field]
        ax.scatter(x[~fluid, 0], x[~fluid, 1], s=2, c="grey")
        art = ax.scatter(x[fluid, 0], x[fluid, 1], s=4, c=value[fluid], cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(f"t = {s['time']:.4g}")
        fig.colorbar(art, ax=ax, shrink=0.7, label=field)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_diagnostics(d, path, columns=SERIES):
    """The diagnostics columns against time, one panel each."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, (len(columns) + 1) // 2, figsize=(12, 6), squeeze=False)
    for ax, column in zip(axes.flat, columns):
        ax.plot(d["time"], d[column])
        ax.set_xlabel("t")
        ax.set_title(column)
        if column in ("max_speed", "kinetic_energy") and np.all(d[column] > 0):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def pick_snapshots(directory, times=None, count=4):
    """The snapshots nearest to `times`, or `count` spread over the run."""
    paths = snapshot_paths(directory)
    if not paths:
        raise ValueError(f"{directory} has no snapshots")
    if times is None:
        chosen = [paths[int(k)] for k in np.linspace(0, len(paths) - 1, min(count, len(paths)))]
        return [read_snapshot(p) for p in chosen]
    snaps = [read_snapshot(p) for p in paths]
    return [min(snaps, key=lambda s: abs(s["time"] - t)) for t in times]


def plot_run(directory, field="pressure", times=None, out=None):
    """particles_FIELD.png and diagnostics.png of the run in `directory`; returns the paths."""
    out = out or directory
    os.makedirs(out, exist_ok=True)
    name = os.path.basename(os.path.normpath(directory))
    return [plot_particles(pick_snapshots(directory, times), field,
                           os.path.join(out, f"particles_{field}.png"), name),
            plot_diagnostics(read_diagnostics(directory), os.path.join(out, "diagnostics.png"))]
