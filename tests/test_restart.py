"""Checkpoint and restart: continuing from a checkpoint reproduces the uninterrupted run."""
import csv
import os

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from fpm_petsc.diagnostics import COLUMNS
from fpm_petsc.simulation import Simulation

from scenes import HEXAGON, drop_scene

# Ten steps of max_dt (0.01): the strain limit, which would shorten the corners' collapse, is off
# here (test_strain_limit.py restarts a run it sets the steps of).
SETTINGS = dict(name="hexagon", end_time=0.1, layout="jittered", body=HEXAGON,
                extra="strain_factor = 0\n[pressure]\nrtol = 1e-12\n"
                      "[checkpoint]\nevery_steps = 5\nkeep = 2")
COMPARED = [c for c in COLUMNS if c not in ("wall_seconds",)]
SOLVER = ("pressure_iterations", "pressure_residual")  # differ with the rank count


def _rows(comm, directory):
    rows = None
    if comm.rank == 0:
        with open(os.path.join(directory, "diagnostics.csv")) as f:
            rows = [{c: float(r[c]) for c in COMPARED} for r in csv.DictReader(f)]
    return comm.bcast(rows, root=0)


def _same(a, b, rtol, skip=()):
    return all(np.isclose(x[c], y[c], rtol=rtol, atol=rtol * 1e-3) or
               (np.isnan(x[c]) and np.isnan(y[c]))
               for x, y in zip(a, b) for c in COMPARED if c not in skip)


def _full_and_resumed(comm, base, scene):
    """The rows of a run and of the same run resumed from its checkpoint of step 5 (and the
    checkpoint)."""
    Simulation(comm, scene, output=os.path.join(base, "full"), quiet=True).run()
    full = _rows(comm, os.path.join(base, "full"))
    checkpoint = os.path.join(base, "full", "checkpoints", "step_0000005.h5")
    assert sorted(os.listdir(os.path.dirname(checkpoint))) == ["step_0000005.h5",
                                                               "step_0000010.h5"]
    resumed = Simulation(comm, scene, output=os.path.join(base, "resumed"), quiet=True,
                         restart=checkpoint)
    assert resumed.state.step == 5
    resumed.run()
    again = _rows(comm, os.path.join(base, "resumed"))
    assert [r["step"] for r in again] == [6, 7, 8, 9, 10]
    return full, again, checkpoint


def test_restart_on_the_same_ranks_continues_exactly(comm, tmp_path):
    # Exactly where every solve sets up its own preconditioner (a kept one is not in the
    # checkpoint; see the next test).
    base = comm.bcast(str(tmp_path), root=0)
    scene = drop_scene(**SETTINGS)
    options = PETSc.Options()
    options["fpm_pressure_reuse_preconditioner"] = "false"
    try:
        full, again, checkpoint = _full_and_resumed(comm, base, scene)
    finally:
        options.delValue("fpm_pressure_reuse_preconditioner")
    assert _same(again, full[5:], rtol=1e-12)
    # On one rank from the same checkpoint: the same to solver tolerance.
    if comm.size > 1:
        serial = Simulation(MPI.COMM_SELF, scene, output=os.path.join(base, f"serial{comm.rank}"),
                            quiet=True, restart=checkpoint)
        serial.run()
        assert _same(_rows(MPI.COMM_SELF, os.path.join(base, f"serial{comm.rank}")), full[5:],
                     rtol=1e-7, skip=SOLVER)


def test_restart_with_the_kept_preconditioner_continues_to_solver_tolerance(comm, tmp_path):
    # The resumed run sets its preconditioner up at its first step, the full run keeps the one
    # of an earlier step: the iterations differ, the pressures by about the solver's tolerance
    # (1e-12; measured: 8e-12 of the mean pressure).
    base = comm.bcast(str(tmp_path), root=0)
    full, again, _ = _full_and_resumed(comm, base, drop_scene(**SETTINGS))
    assert _same(again, full[5:], rtol=1e-9, skip=SOLVER)


def test_an_interrupted_checkpoint_leaves_the_previous_one_loadable(comm, tmp_path):
    base = comm.bcast(str(tmp_path), root=0)
    scene = drop_scene(**dict(SETTINGS, end_time=0.05))
    sim = Simulation(comm, scene, output=base, quiet=True)
    sim.run()
    good = os.path.join(base, "checkpoints", "step_0000005.h5")
    # A crash mid-write leaves only the temporary file of the next checkpoint, half written.
    if comm.rank == 0:
        with open(os.path.join(base, "checkpoints", "step_0000006.h5.tmp"), "wb") as f:
            f.write(b"\\x89HDF\\r\\n half a file")
    comm.Barrier()
    resumed = Simulation(comm, scene, output=base, quiet=True, restart=good)
    assert resumed.state.step == 5 and abs(resumed.state.time - 0.05) < 1e-12
    assert comm.allreduce(resumed.state.n) == comm.allreduce(sim.state.n)


def test_a_run_with_a_lone_droplet_restarts(comm, tmp_path):
    """A checkpoint of a splashing run holds particles far from any other; the start's check of
    every fluid particle's stencil is for the scene's first cloud, not for a restart."""
    base = comm.bcast(str(tmp_path), root=0)
    scene = drop_scene(**dict(SETTINGS, end_time=0.02))
    sim = Simulation(comm, scene, output=base, quiet=True)
    sim.run()
    if comm.rank == 0:  # one particle thrown far off, as a splash leaves it
        sim.state["x"][0] = [5.0, 5.0]
    path = sim.checkpoint()
    resumed = Simulation(comm, scene, output=os.path.join(base, "resumed"), quiet=True,
                         restart=path, end_time=0.03)
    assert resumed.run()["end"] == "completed"


def test_a_restart_keeps_the_volume_corrections_target(comm, tmp_path):
    # The volume correction (every 5 steps) drives the volume to the first step's: a resumed run
    # takes that target from the checkpoint, not the volume it resumes with, and corrects at
    # its first step (5) on the view it builds, as the full run did on its kept one.
    base = comm.bcast(str(tmp_path), root=0)
    extra = SETTINGS["extra"].replace("[checkpoint]", "volume_correction = 5e-3\n[checkpoint]")
    settings = dict(SETTINGS, extra=extra + "\n[output]\ngeometry_every = 5")
    options = PETSc.Options()
    options["fpm_pressure_reuse_preconditioner"] = "false"
    try:
        full, again, _ = _full_and_resumed(comm, base, drop_scene(**settings))
    finally:
        options.delValue("fpm_pressure_reuse_preconditioner")
    assert full[-1]["volume"] != full[4]["volume"]  # the correction moved the particles
    assert _same(again, full[5:], rtol=1e-12)
