"""The paper's local iteration for the pressure (Tiwari & Kuhnert, section 4.1).

Each sweep replaces every owned pressure by its WLS fit through the neighbours' last values,
p^{j+1} = C p^j + d (Jacobi on (I - C) p = d), then refreshes the ghosts; a relaxation factor
omega < 1 takes p^{j+1} = p^j + omega (C p^j + d - p^j) instead (the paper: omega = 1), which
converges whenever the eigenvalues of I - C have positive real parts and omega is small enough.
Since p^{j+1} - p^j = omega (d - (I - C) p^j), both stopping tests come free with the sweep:
- "paper":    sum |p^{j+1} - p^j| / sum |p^{j+1}| <= rtol (it stops early on large clouds);
- "residual": ||d - (I - C) p^j||_2 / ||d||_2 <= rtol (the true relative residual).
"""
import time

import numpy as np

from ..parallel.reductions import allreduce_array
from .system import SolveInfo

STOPPING_TESTS = ("residual", "paper")


class LocalIteration:
    """Jacobi sweeps of the WLS pressure rows, warm-started from a given pressure."""

    name = "local"

    def __init__(self, rtol=1e-8, max_iterations=10000, stopping="residual", time_budget=None,
                 relaxation=1.0):
        if stopping not in STOPPING_TESTS:
            raise ValueError(f"stopping must be one of {STOPPING_TESTS}, not {stopping!r}")
        self.rtol = float(rtol)
        self.max_iterations = int(max_iterations)
        self.stopping = stopping
        self.time_budget = time_budget
        self.relaxation = float(relaxation)

    def prepare(self, system):
        """Nothing to assemble: the sweeps use the WLS rows as they are."""

    def solve(self, system, p0):
        """(p, SolveInfo) for (I - C) p = d from the initial pressure p0 (collective)."""
        comm = system.halo.comm
        n = system.n_owned
        p_local = np.concatenate([np.asarray(p0, dtype=np.float64), np.zeros(system.halo.n_ghost)])
        p, ghosts = p_local[:n], p_local[n:]
        rhs_norm = system.rhs_norm()
        start = time.perf_counter()
        reason, sweeps = "max_iterations", 0
        while True:
            ghosts[:] = system.halo.exchange(p)
            step = system.coupling @ p_local + system.rhs - p
            over_budget = self.time_budget is not None and time.perf_counter() - start > self.time_budget
            sums = allreduce_array(comm, [step @ step, np.abs(step).sum(), np.abs(p + step).sum(),
                                          float(over_budget)])
            residual = float(np.sqrt(sums[0])) / rhs_norm
            change = self.relaxation * float(sums[1] / sums[2]) if sums[2] > 0 else 0.0
            if self.stopping == "residual" and residual <= self.rtol:
                reason = "converged"
                break
            if not np.isfinite(residual) or residual > 1e8:
                reason = "diverged"
                break
            if sweeps >= self.max_iterations or sums[3] > 0:
                reason = "max_iterations" if sweeps >= self.max_iterations else "time_budget"
                break
            p += self.relaxation * step
            sweeps += 1
            if self.stopping == "paper" and change <= self.rtol:
                reason = "converged"
                residual = system.relative_residual(p)
                break
        return p.copy(), SolveInfo(solver=self.name, iterations=sweeps, residual=residual,
                                   converged=reason == "converged", reason=reason, change=change)
