"""Wall seconds per stage of a run, each stage also a PETSc log stage (for -log_view)."""
import time

from petsc4py import PETSc

from .parallel import largest_per_name


class StageTimers:
    """`with timers("pressure"): ...` adds the block's wall seconds (this rank's) to its stage."""

    def __init__(self):
        self.seconds = {}
        self._petsc = {}

    def __call__(self, name):
        return _Stage(self, name)

    def totals(self, comm):
        """Seconds per stage on the slowest rank (collective)."""
        return largest_per_name(comm, self.seconds)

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

    def __exit__(self, *exc):
        seconds = self.timers.seconds
        seconds[self.name] = seconds.get(self.name, 0.0) + time.perf_counter() - self.start
        self.timers._log_stage(self.name).pop()
