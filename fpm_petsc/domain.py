"""The periodic box of a scene ([domain]): in each periodic direction a the positions live in
[lo_a, hi_a) with the period L_a = hi_a - lo_a; the other directions are unbounded
(docs/method.md, "Periodic boundaries"). No MPI here: the ghost layer (parallel/halo.py) asks
for the image shifts, the step (effects/periodic.py) wraps the moved positions."""
import itertools
from dataclasses import dataclass

import numpy as np

AXES = ("x", "y")


@dataclass(frozen=True)
class Domain:
    """The box [lo, hi) and the directions in which it is periodic (a bool per axis)."""

    lo: tuple
    hi: tuple
    periodic: tuple

    @classmethod
    def from_scene(cls, scene):
        """The scene's periodic box, or None where no direction is periodic."""
        d = scene.domain
        if not d["periodic"]:
            return None
        return cls(lo=tuple(d["min"]), hi=tuple(d["max"]),
                   periodic=tuple(axis in d["periodic"] for axis in AXES))

    @property
    def period(self):
        """L_a = hi_a - lo_a in the periodic directions, 0 in the others."""
        return np.where(self.periodic, np.subtract(self.hi, self.lo), 0.0)

    def wrap(self, x):
        """x with each periodic coordinate brought into [lo, hi): x - floor((x - lo) / L) L;
        coordinates already inside are returned bit for bit."""
        x = np.array(x, dtype=np.float64)
        for a in np.flatnonzero(self.periodic):
            lo, hi = self.lo[a], self.hi[a]
            outside = (x[..., a] < lo) | (x[..., a] >= hi)
            if outside.any():
                wrapped = lo + np.mod(x[..., a][outside] - lo, hi - lo)
                wrapped[wrapped >= hi] = lo  # mod rounding up to L for -tiny offsets
                x[..., a][outside] = wrapped
        return x

    def nearest_image(self, d):
        """The minimum-image form of the offsets d: d - round(d / L) L in the periodic
        directions (|d_a| <= L_a / 2)."""
        d = np.array(d, dtype=np.float64)
        for a in np.flatnonzero(self.periodic):
            period = self.hi[a] - self.lo[a]
            d[..., a] -= np.round(d[..., a] / period) * period
        return d

    def shifts(self):
        """(k, dim) image shifts: every combination of -L_a, 0, +L_a in the periodic
        directions, the zero shift first."""
        choices = [(0.0, -p, p) if p > 0 else (0.0,) for p in self.period]
        return np.array(list(itertools.product(*choices)), dtype=np.float64)

    def bounds(self, dim):
        """(lower, upper) faces of the box per axis, infinite in the directions that are not
        periodic (the outer faces of the RCB boxes)."""
        lower = np.where(self.periodic, self.lo, -np.inf)[:dim]
        upper = np.where(self.periodic, self.hi, np.inf)[:dim]
        return lower, upper


def image_shifts(domain, dim):
    """The image shifts of `domain` ((1, dim) zeros without one)."""
    return np.zeros((1, dim)) if domain is None else domain.shifts()
