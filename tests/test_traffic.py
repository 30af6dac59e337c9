"""The counts scripts/scaling.py reads: this rank's mpi4py calls (parallel.traffic.CountingComm)
and, per stage, PETSc's messages and reductions (timers.StageTimers)."""
import pickle

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from fpm_petsc.parallel import global_sum, migrate
from fpm_petsc.parallel.traffic import CountingComm
from fpm_petsc.timers import StageTimers

pytestmark = pytest.mark.parallel


def test_counting_comm_counts_collectives_messages_and_bytes(comm):
    counting = CountingComm(comm)
    others = comm.size - 1
    assert global_sum(counting, np.ones(3)).tolist() == [comm.size] * 3  # one Allreduce
    assert counting.counts == dict(collectives=1, messages=0, bytes=24 * others)
    destination = np.arange(10) % comm.size
    got = migrate(counting, destination, {"x": np.arange(10.0)})  # alltoall + one Alltoallv
    assert len(got["x"]) == comm.size * int((destination == comm.rank).sum())
    sent = 8 * int((destination != comm.rank).sum())
    counts = np.bincount(destination, minlength=comm.size).tolist()
    alltoall = sum(len(pickle.dumps(c, protocol=MPI.pickle.PROTOCOL))
                   for r, c in enumerate(counts) if r != comm.rank)
    assert counting.counts == dict(collectives=3, messages=0, bytes=24 * others + alltoall + sent)
    if comm.size > 1:
        peer = (comm.rank + 1) % comm.size
        request = counting.isend({"a": 1}, dest=peer, tag=5)
        counting.recv(source=(comm.rank - 1) % comm.size, tag=5)
        request.wait()
        assert counting.counts["messages"] == 1
    # the same communicator underneath: PETSc takes it
    vec = PETSc.Vec().createMPI((4, None), comm=counting)
    assert vec.getSize() == 4 * comm.size
    vec.destroy()


def test_timers_reset_and_read_without_petscs_log(comm):
    """A run's timers (PETSc's log not begun, unless a test before began it) reset and read."""
    timers = StageTimers()
    with timers("work"):
        PETSc.Vec().createMPI((4, None), comm=comm).destroy()
    timers.reset()
    assert timers.petsc_traffic()["work"].tolist() == [0, 0, 0]
    assert timers.seconds == {} and timers.counted == {}


def test_timers_count_per_stage(comm):
    PETSc.Log.begin()
    counting = CountingComm(comm)
    timers = StageTimers()
    timers.meter = counting.read
    vec = PETSc.Vec().createMPI((4, None), comm=comm)
    vec.set(1.0)
    timers.reset()
    with timers("norms"):
        for _ in range(3):
            vec.dot(vec)  # (a norm after set is cached: no reduction)
        counting.allreduce(1)
    with timers("quiet"):
        vec.set(2.0)
    vec.destroy()
    counted, petsc = timers.counted, timers.petsc_traffic()
    assert counted["norms"].tolist()[:2] == [1, 0] and counted["quiet"].tolist() == [0, 0, 0]
    assert petsc["norms"][2] == (3 if comm.size > 1 else 0)  # reductions
    assert petsc["quiet"].tolist() == [0, 0, 0]


def test_timers_read_the_cpu_clock_only_when_asked(comm, monkeypatch):
    """A run's timers read the wall clock alone (a CPU-clock reading is a system call, 26 of
    them a step); a benchmark's (cpu = True) add each stage's CPU seconds too."""
    import fpm_petsc.timers as timers_module

    readings = []
    real = timers_module.time.process_time
    monkeypatch.setattr(timers_module.time, "process_time",
                        lambda: readings.append(1) or real())
    timers = StageTimers()
    with timers("work"):
        sum(range(10000))
    assert readings == [] and timers.cpu_seconds == {} and timers.seconds["work"] > 0
    timers.cpu = True
    with timers("work"):
        sum(range(10000))
    assert len(readings) == 2 and timers.cpu_seconds["work"] >= 0


def test_timers_peak_of_traced_memory_per_stage(comm):
    """With `memory` (tracemalloc tracing) a stage records its block's peak above its start, an
    enclosing stage the peak of its inner ones too; without it, nothing."""
    import tracemalloc

    def stages(timers):
        with timers("outer"):
            with timers("inner"):
                big = np.ones(4_000_000)  # 32 MB, gone at once
                del big
            kept = np.ones(1_000_000)  # 8 MB, held to the end of outer
        return kept

    quiet = StageTimers()
    stages(quiet)
    assert quiet.memory_peaks == {}
    tracemalloc.start()
    try:
        timers = StageTimers()
        timers.memory = True
        stages(timers)
    finally:
        tracemalloc.stop()
    (inner_start, inner_peak), (outer_start, outer_peak) = (timers.memory_peaks["inner"],
                                                            timers.memory_peaks["outer"])
    assert 32e6 <= inner_peak - inner_start < 33e6
    assert 32e6 <= outer_peak - outer_start < 41e6  # the inner's array, before the kept one
