"""The strain limit of the time step: dt <= strain_factor / max_i |D_i|, D = (grad v + grad v^T)
/ 2 the WLS strain rate of the velocity a step moves the particles with, |D| its largest
eigenvalue in magnitude, over the fluid's free-surface rows with no boundary particle among
their neighbours.

The paper's step moves every particle with v^n and fits the stencils at the new positions:
dt |D| is the share of a neighbour's distance the move changes. Where two free surfaces merge
it is large while the speed limit (cfl h / |v|) and the viscous one are not: the coarse
We = 500 collision's step, held by the viscous limit at 2.48e-3, moved neighbours 7.6% of their
distance a step at the contact, and its total + dissipated energy rose by 2.41% (1.53% with
0.05, 0.54% with 0.04; docs/design-notes.md, "The step of a merger"). Only the surface rows
count: the bulk's strain is that of the resolved flow (a Taylor-Green vortex would take 3.6x its
steps), and an enclosed or filled periodic fluid builds no limit. Rows beside walls are left
out: their shear against the wall particles at rest is the unresolved wall layer (dt |D| up to
0.69 in the dam break at its 1e-3 s), not a deformation of the fluid's own neighbourhoods, and
the walls' push-back keeps those particles.

`time.strain_factor = 0` switches it off. The rate is measured on the corrected velocity at the
end of each step (the midpoint step's: that of the half step) and, before the first, on the
initial velocity over every fluid row away from walls (the start's stencil check knows no surface
yet; the surface's rows are among them); a checkpoint keeps it.
"""
import numpy as np

from ..parallel import global_max
from .base import Part


def largest_strain_rate(gradient):
    """max |eigenvalue| of D = (G + G^T) / 2 per row, G[:, a, c] = d v_c / d x_a (2D):
    |tr D| / 2 + sqrt(((D_xx - D_yy) / 2)^2 + D_xy^2)."""
    dxx, dyy = gradient[:, 0, 0], gradient[:, 1, 1]
    dxy = 0.5 * (gradient[:, 0, 1] + gradient[:, 1, 0])
    return 0.5 * np.abs(dxx + dyy) + np.hypot(0.5 * (dxx - dyy), dxy)


def strain_rate_max(comm, state, view, ops, v, fallback_eigenvalue=0.0, surface=True):
    """max |D| over the owned fluid rows with a second-order stencil (min_eig at least
    `fallback_eigenvalue`), no boundary neighbour and, with `surface`, on the free surface (the
    owned velocities v; collective)."""
    rows = view.fluid_clear_of_boundaries() & view.active & (ops.min_eig >= fallback_eigenvalue)
    if surface:
        rows &= state["free_surface"]
    rate = largest_strain_rate(ops.grad(view.extend(v)))
    return global_max(comm, rate[rows], empty=0.0)


class StrainLimit(Part):
    name = "strain_limit"
    physical = False
    stages = {"after_correction": "strain_limit"}

    def __init__(self, comm, factor, fallback_eigenvalue):
        self.comm = comm
        self.factor = factor
        self.fallback_eigenvalue = fallback_eigenvalue
        self.rate = None  # max |D| of the velocity the next step moves with

    @classmethod
    def from_scene(cls, scene, setup):
        """Wherever some fluid has a free surface and strain_factor > 0."""
        factor = scene.time["strain_factor"]
        if factor <= 0 or setup.enclosed:
            return None
        return cls(setup.comm, factor, setup.physics.fallback_eigenvalue)

    def on_stencils(self, state, view, ops):
        if self.rate is None:  # the start's check, before any surface is flagged: every row's
            self.rate = strain_rate_max(self.comm, state, view, ops, state["v"],
                                        self.fallback_eigenvalue, surface=False)

    def after_correction(self, flow):
        self.rate = strain_rate_max(self.comm, flow.state, flow.view, flow.ops, flow.state["v"],
                                    self.fallback_eigenvalue)

    def time_step_limits(self, state):
        if not self.rate:
            return {}
        return {"strain": self.factor / self.rate}

    def checkpoint_meta(self):
        return {} if self.rate is None else {"strain_rate": self.rate}

    def restore(self, meta):
        if "strain_rate" in meta:
            self.rate = float(meta["strain_rate"])
