"""Wall and CPU seconds per stage of a run, each stage also a PETSc log stage (for -log_view).

The CPU seconds (time.process_time: this process's user + system time, all its threads) are
what a benchmark on a shared machine compares: other processes inflate the wall seconds, not
these. They are read only where a benchmark asks (`cpu = True`): a run has no use for them,
and a reading is a system call (5-11 us here against 0.1 us for the wall clock, 26 of them a
step). A benchmark may also count, per stage, what meters read (parallel.traffic's counts) and
what PETSc's log saw (its messages, their bytes, its reductions), and with `memory` (while
tracemalloc traces) each stage's peak of traced memory: NumPy's arrays and Python's objects,
not PETSc's nor hypre's."""
import time
import tracemalloc

import numpy as np

from petsc4py import PETSc

from .parallel import largest_per_name


class StageTimers:
    """`with timers("pressure"): ...` adds the block's wall seconds (this rank's) to its stage in
    `seconds`, and with `cpu` its CPU seconds to `cpu_seconds`; with a `meter` (a callable
    returning an array of counts so far), the counts' growth over the block to `counted`; with
    `memory`, (traced bytes at the block's start, the block's peak) of the stage's block with
    the highest peak to `memory_peaks` (an enclosing block's peak takes its inner ones')."""

    def __init__(self):
        self.seconds = {}
        self.cpu_seconds = {}
        self.counted = {}
        self.memory_peaks = {}
        self.cpu = False
        self.meter = None
        self.memory = False
        self._open = []  # [start, peak so far] of the blocks open, innermost last (memory)
        self._petsc = {}
        self._petsc_base = {}

    def __call__(self, name):
        return _Stage(self, name)

    def totals(self, comm):
        """Wall seconds per stage on the slowest rank (collective)."""
        return largest_per_name(comm, self.seconds)

    def cpu_totals(self, comm):
        """CPU seconds per stage on the busiest rank (collective)."""
        return largest_per_name(comm, self.cpu_seconds)

    def reset(self):
        """Forget the seconds and counts so far (a benchmark's warm-up steps)."""
        self.seconds, self.cpu_seconds, self.counted, self.memory_peaks = {}, {}, {}, {}
        self._petsc_base = self.petsc_traffic()

    def petsc_traffic(self):
        """stage -> [messages, bytes, reductions] PETSc's log counted in it on this rank since the
        last reset (messages and bytes sent and received alike, as PETSc counts them; zeros
        unless PETSc.Log.begin() was called before the stages ran)."""
        base = self._petsc_base
        counts = {}
        if not PETSc.Log.isActive():
            return {name: np.zeros(3) for name in self._petsc}
        for name, (stage, event) in self._petsc.items():
            info = event.getPerfInfo(stage=stage.id)
            now = np.array([info["numMessages"], info["messageLength"], info["numReductions"]])
            counts[name] = now - base.get(name, 0.0)
        return counts

    def _log(self, name):
        """The PETSc log stage of `name`, and the event that spans it (to read its traffic)."""
        if name not in self._petsc:
            self._petsc[name] = (PETSc.Log.Stage(name), PETSc.Log.Event(f"fpm {name}"))
        return self._petsc[name]


class _Stage:
    def __init__(self, timers, name):
        self.timers, self.name = timers, name

    def __enter__(self):
        stage, event = self.timers._log(self.name)
        stage.push()
        event.begin()
        self.counts_start = self.timers.meter() if self.timers.meter else None
        self.traced = self.timers.memory and tracemalloc.is_tracing()
        if self.traced:
            now, peak = tracemalloc.get_traced_memory()
            if self.timers._open:  # the enclosing block's peak so far, before the reset
                self.timers._open[-1][1] = max(self.timers._open[-1][1], peak)
            tracemalloc.reset_peak()
            self.timers._open.append([now, now])
        self.start = time.perf_counter()
        self.cpu_start = time.process_time() if self.timers.cpu else None

    def __exit__(self, *exc):
        timers = self.timers
        timers.seconds[self.name] = timers.seconds.get(self.name, 0.0) \
            + time.perf_counter() - self.start
        if self.cpu_start is not None:
            timers.cpu_seconds[self.name] = timers.cpu_seconds.get(self.name, 0.0) \
                + time.process_time() - self.cpu_start
        if self.counts_start is not None:
            timers.counted[self.name] = timers.counted.get(self.name, 0.0) \
                + timers.meter() - self.counts_start
        if self.traced:
            start, peak = timers._open.pop()
            peak = max(peak, tracemalloc.get_traced_memory()[1])
            if peak > timers.memory_peaks.get(self.name, (0, -1))[1]:
                timers.memory_peaks[self.name] = (start, peak)
            if timers._open:
                timers._open[-1][1] = max(timers._open[-1][1], peak)
        stage, event = timers._log(self.name)
        event.end()
        stage.pop()
