"""A channel between two no-slip walls with an inflow (prescribed velocity) and an outflow
(prescribed pressure), cases/channel_poiseuille.toml, reaches steady plane Poiseuille flow: what
enters leaves, the particle count stays bounded, and the profile away from the ends is the
parabola carrying the inflow's flux."""
import os

import numpy as np
import pytest

from fpm_petsc.io.results import read_diagnostics, read_snapshot, snapshot_paths
from fpm_petsc.scene import load
from fpm_petsc.simulation import Simulation
from fpm_petsc.study.measures import parabola_fit

from compare import assert_same_state

CASE = os.path.join(os.path.dirname(__file__), "..", "cases", "channel_poiseuille.toml")
END, STEADY = 1.5, 0.75  # the run's end; steady from here on (viscous time H^2 / nu = 1)
H, U, DX = 1.0, 1.0, 0.1


def _rate(t, count):
    """Slope of the least-squares line through a cumulative count (rows enter in bursts)."""
    return np.polyfit(t, count, 1)[0]


def test_channel_reaches_plane_poiseuille_flow(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    summary = Simulation(comm, load(CASE), end_time=END, output=out, quiet=True).run()
    assert summary["end"] == "completed"
    assert summary["effects"] == ["inflow", "walls", "outflow", "viscosity"]
    d = read_diagnostics(out)
    steady = d["time"] >= STEADY
    # What the inflow brings: its rows, a spacing apart from a spacing off each wall, at U.
    inflow = U * (H - DX)
    entered = _rate(d["time"][steady], np.cumsum(d["particles_entered"])[steady]) * DX ** 2
    assert abs(entered / inflow - 1) < 0.02
    # Particles are made at the inflow and leave at the outflow: the count stays bounded.
    n0 = d["n_fluid"][0]
    assert d["n_fluid"].max() <= 1.05 * n0 and d["n_fluid"].min() >= 0.95 * n0
    assert d["particles_entered"].sum() > 0.5 * n0  # the channel was largely refilled
    # Steady: the total momentum of the last half stays within 5% of its mean (rows entering
    # make it pulse by 3.4%).
    momentum = d["momentum_x"][steady]
    assert np.abs(momentum / momentum.mean() - 1).max() < 0.05
    snaps = [read_snapshot(p) for p in snapshot_paths(out)]
    snaps = [s for s in snaps if s["time"] >= STEADY]
    assert len(snaps) >= 10
    # Away from the ends, the parabola u = 6 Q y (H - y) / H^3 of the inflow's flux Q: its
    # amplitude within 3% in every snapshot, the particles' speeds within 3% of its peak (RMS).
    expected = 6 * inflow / H ** 3
    peak = expected * H ** 2 / 4
    for snap in snaps:
        a, y, u = parabola_fit(snap, 1.0, 2.0, 0.0, H)
        assert abs(a / expected - 1) < 0.03
        assert np.sqrt(np.mean((u - expected * y * (H - y)) ** 2)) < 0.03 * peak
    # The outflow carries what the inflow brings: the flux of the profile just before it, on
    # average over the snapshots, within 2%.
    carried = np.mean([parabola_fit(s, 2.4, 2.9, 0.0, H)[0] * H ** 3 / 6 for s in snaps])
    assert abs(carried / inflow - 1) < 0.02


@pytest.mark.multirank
def test_inflow_and_outflow_agree_on_one_and_all_ranks(comm):
    """45 steps (0.12 s): buffer rows enter, are fed and fluid crosses the outflow line."""
    import dataclasses

    from mpi4py import MPI

    scene = load(CASE)
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-12))
    runs = []
    for c in (comm, MPI.COMM_SELF):
        sim = Simulation(c, scene, quiet=True)
        entered = left = 0
        for _ in range(45):
            info = sim.stepper.step(sim.state, sim.time_step())
            entered, left = entered + info.particles_entered, left + info.particles_left
        runs.append((sim, entered, left))
    (sim, entered, left), (serial, entered1, left1) = runs
    assert (entered, left) == (entered1, left1)
    assert entered >= 9 and left >= 5
    assert_same_state(comm, sim.state, serial.state, names=("x", "v", "p", "kind"))
