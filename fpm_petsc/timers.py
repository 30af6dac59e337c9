"""Wall and CPU seconds per stage of a run, each stage also a PETSc log stage (for -log_view).

The CPU seconds (time.process_time: this process's user + system time, all its threads) are
what a benchmark on a shared machine compares: other processes inflate the wall seconds, not
these."""
import time

from petsc4py import PETSc

from .parallel import largest_per_name


class StageTimers:
    """`with timers("pressure"): ...` adds the block's wall seconds (this rank's) to its stage in
    `seconds`, and its CPU seconds to `cpu_seconds`."""

    def __init__(self):
        self.seconds = {}
        self.cpu_seconds = {}
        self._petsc = {}

    def __call__(self, name):
        return _Stage(self, name)

    def totals(self, comm):
        """Wall seconds per stage on the slowest rank (collective)."""
        return largest_per_name(comm, self.seconds)

    def cpu_totals(self, comm):
        """CPU seconds per stage on the busiest rank (collective)."""
        return largest_per_name(comm, self.cpu_seconds)

    def reset(self):
        """Forget the seconds counted so far (a benchmark's warm-up steps)."""
        self.seconds, self.cpu_seconds = {}, {}

    def _log_stage(self, name):
        if name not in self._petsc:
            self._petsc[name] = PETSc.Log.Stage(name)
        return self._petsc[name]


class _Stage:
    def __init__(self, timers, name):
        self.timers, self.name = timers, name

    def __enter__(self):
        self.timers._log_stage(self.name).push()
        self.start = time.perf_counter()
        self.cpu_start = time.process_time()

    def __exit__(self, *exc):
        timers = self.timers
        timers.seconds[self.name] = timers.seconds.get(self.name, 0.0) \
            + time.perf_counter() - self.start
        timers.cpu_seconds[self.name] = timers.cpu_seconds.get(self.name, 0.0) \
            + time.process_time() - self.cpu_start
        timers._log_stage(self.name).pop()
