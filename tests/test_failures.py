"""A run that goes wrong stops cleanly: the reason (step, time, particle) in summary.json, a
loadable checkpoint of the last good step, no rank left waiting."""
import dataclasses
import json
import os
from types import MappingProxyType

import pytest

from fpm_petsc.io.checkpoint import read_checkpoint
from fpm_petsc.scene import parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.state import STATE_FIELDS

from scenes import DISK, drop_scene, drop_text

UNSTABLE = """
[scene]
name = "unstable"
dimension = 2
end_time = 2.0
[fluid]
surface_tension = 1.0
[particles]
spacing = 0.1
smoothing_length = 0.31
layout = "jittered"
[[body]]
shape = "box"
min = [-0.5, -0.5]
max = [0.5, 0.5]
[time]
max_dt = 0.2
cfl = 1.0
"""


def unstable_scene():
    """A drop whose capillary step is 100 times the stable one: scenes refuse such a factor
    (scene.MAX_CAPILLARY_FACTOR), so it is set past the scene's check, as a run that diverges
    for any reason would."""
    scene = parse(UNSTABLE, "unstable.toml")
    return dataclasses.replace(scene, time=MappingProxyType({**scene.time,
                                                             "capillary_factor": 20.0}))


RESTING = dict(name="resting", end_time=1000.0, extra="[output]\nevery = 1000.0")


def test_a_diverging_run_stops_with_its_reason_and_a_checkpoint(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    summary = Simulation(comm, unstable_scene(), output=out, quiet=True).run()
    assert summary["end"] != "completed"
    assert "at step" in summary["end"] and "particle" in summary["end"]
    if comm.rank == 0:
        with open(os.path.join(out, "summary.json")) as f:
            assert json.load(f)["end"] == summary["end"]
    checkpoints = comm.bcast(sorted(os.listdir(os.path.join(out, "checkpoints"))), root=0)
    assert checkpoints
    arrays, meta, _ = read_checkpoint(comm, os.path.join(out, "checkpoints", checkpoints[-1]),
                                      STATE_FIELDS)
    assert meta["step"] <= summary["steps"] and all(len(a) == len(arrays["ids"])
                                                   for a in arrays.values())


def test_sigterm_finishes_the_step_and_writes_a_checkpoint(comm, tmp_path):
    import signal
    import threading

    out = comm.bcast(str(tmp_path), root=0)
    scene = drop_scene(**RESTING)
    sim = Simulation(comm, scene, output=out, quiet=True)
    if comm.rank == 0:  # as a batch system would, a while into the run
        threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
    summary = sim.run()
    assert summary["end"].startswith("stopped by SIGTERM after step")
    assert 0 < summary["steps"] and summary["time"] < 1000.0
    step = summary["steps"]
    path = os.path.join(out, "checkpoints", f"step_{step:07d}.h5")
    assert comm.bcast(os.path.exists(path), root=0)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers put back


def test_a_particle_escaping_every_wall_stops_the_run(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    text = drop_text(name="fountain", end_time=10.0, fluid="", body=DISK.replace(
        "radius = 1.0", "radius = 0.5") + "\nvelocity = [0.0, 50.0]",
        extra='[[wall]]\npolyline = [[-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]]')
    summary = Simulation(comm, parse(text, "fountain.toml"), output=out, quiet=True).run()
    assert "escaped every wall" in summary["end"] and "particle" in summary["end"]
    assert comm.bcast(len(os.listdir(os.path.join(out, "checkpoints"))), root=0) == 1


FAULTY = """import sys
from mpi4py import MPI
import fpm_petsc.effects.management as management
from fpm_petsc.cli import main


def fails_on_rank_1(comm, *args, **kwargs):  # a bug on one rank only: the other goes on
    if comm.rank == 1:
        raise RuntimeError("a bug on rank 1")
    return real(comm, *args, **kwargs)


real, management.manage = management.manage, fails_on_rank_1
sys.exit(main())
"""


@pytest.mark.serial  # starts mpirun
def test_an_error_on_one_rank_ends_every_rank(tmp_path):
    """An exception on rank 1 alone, inside a collective pass (management): without the abort
    rank 0 waits in the pass's collectives and rank 1 in MPI_Finalize, and the job hangs."""
    import subprocess
    import sys

    script = tmp_path / "faulty.py"
    script.write_text(FAULTY)
    scene = tmp_path / "drop.toml"
    scene.write_text(drop_text(name="faulty", end_time=1.0))
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    result = subprocess.run(["mpirun", "-n", "2", "--oversubscribe", sys.executable, str(script),
                             "run", str(scene), "--output", str(tmp_path / "out"), "--quiet"],
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode != 0
    assert "internal error on rank 1 of 2" in result.stderr
    assert "RuntimeError: a bug on rank 1" in result.stderr
