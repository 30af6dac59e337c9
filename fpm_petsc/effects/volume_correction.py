"""The volume correction: the fluid particles displaced so that the measured fluid volume comes
back to its first value (the artificial point displacement of FPM's production code,
MESHFREE's VOLUME_correction; Suchde et al. 2023 on where the error comes from).

The projection makes the WLS divergence of v^{n+1} zero, but a Lagrangian cloud moved with it
does not keep its volume: the lattice dam break's Delaunay volume fell by 3.6% while the sum of
its WLS divergences said +1.1% (docs/design-notes.md, "What the lattice dam break's loss is
not"), and the square drop at mu = 0.01 packs its particles to a mean nearest-neighbour distance
of 0.85 spacings. Every pressure.volume_correction_every steps the part takes the volume V of
the view of the positions as they are (the last diagnostics row's measure on it where that row
measured, kept on the view; at a run's first step the start's view, measured then); that step
the pressure stage also solves, with the step's own Poisson rows and solver,

    Lap psi = c on the fluid rows,  psi = 0 on the free surface,  dpsi/dn = 0 on walls,
    c = clip((V_0 - V) / V, -c_max, c_max),   c_max = pressure.volume_correction,

and after the correction each fluid particle with no wall particle among its neighbours moves
by d = grad psi (at most MAX_SHIFT spacings), whose divergence is c: the cloud dilates by the
deficit (at most c_max of the volume a time). The correction leaves the velocities as they are
(in a free fluid the momentum correction after it keeps the angular momentum about the moved
centre of mass); where the solve for psi does not converge, or |c| < MIN_SHARE, nothing moves.
A correction through the velocity instead (div v^{n+1} = c / dt in the pressure's source) held
the volumes too but pumped energy into the underdamped square drop (E doubled) and the
metre-scale dam breaks (a particle out of the tank): changing the expansion rate takes a
pressure impulse rho c L^2 / dt^2 (docs/design-notes.md, "The volume correction"). Only in a
fluid that nothing enters or leaves and that has a free surface to move.
"""
import numpy as np

from ..diagnostics import geometry
from .base import Part

MAX_SHIFT = 0.25  # spacings: the most a particle moves in one correction
# Shortfalls below this share of the volume are left: the measure's own noise (a drop at rest
# asked 2e-7 to 1e-5 a correction, 1,999 times in 10,000 steps, each a second solve and a new view)
MIN_SHARE = 1e-5


class VolumeCorrection(Part):
    """c = clip((V_0 - V) / V, -c_max, c_max) every `every` steps (none where |c| < MIN_SHARE);
    x += grad psi after the correction on the fluid particles away from walls."""

    name = "volume_correction"
    physical = False
    stages = {"before_move": "volume_correction", "after_correction": "volume_correction"}

    def __init__(self, comm, spacing, c_max, every):
        self.comm = comm
        self.spacing = spacing
        self.c_max = c_max  # the largest share of the volume one correction gives
        self.every = every
        self.target = None  # V_0, the volume the run starts with
        self.share = None  # c of this step's correction, or None: no correction this step

    @classmethod
    def from_scene(cls, scene, setup):
        c_max = scene.pressure["volume_correction"]
        if c_max <= 0 or setup.enclosed or scene.boundaries:  # inflow, outflow
            return None
        return cls(setup.comm, scene.particles["spacing"], c_max,
                   scene.pressure["volume_correction_every"])

    def before_move(self, state, views):
        """Measure V where due (the first step sets V_0) and the share c to correct."""
        self.share = None
        if self.target is not None and state.step % self.every:
            return {}
        volume = geometry(self.comm, state, views.current(state), self.spacing)["volume"]
        if self.target is None:
            self.target = volume
        share = float(np.clip((self.target - volume) / volume, -self.c_max, self.c_max))
        self.share = share if abs(share) >= MIN_SHARE else None
        return {}

    def expansion(self, flow):
        return self.share

    def after_correction(self, flow):
        """x += grad psi (its length capped at MAX_SHIFT spacings) on the fluid particles with no
        wall particle among their neighbours."""
        if flow.displacement is None:  # none asked, or its solve did not converge
            self.share = None  # what the column reports: nothing given
            return
        state, view = flow.state, flow.view
        moved = view.fluid_clear_of_boundaries()
        shift = flow.displacement
        length = np.linalg.norm(shift, axis=1)
        cap = MAX_SHIFT * self.spacing
        shift = shift * np.minimum(1.0, cap / np.maximum(length, 1e-300))[:, None]
        state.arrays["x"] = state["x"] + np.where(moved[:, None], shift, 0.0)
        flow.displaced = True

    def report(self, state, info):
        info.volume_corrected = self.share or 0.0

    def checkpoint_meta(self):
        return {"volume_target": self.target or 0.0}

    def restore(self, meta):
        self.target = float(meta.get("volume_target", 0.0)) or None
