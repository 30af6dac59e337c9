"""The velocity filter: after the correction, v_i -= epsilon (v_i - (R v)_i) on the fluid, R the
centre value of the second-order WLS fit through the fluid neighbours alone (wls.fit_values;
rows with a weak fluid neighbourhood are left as they are), each component of (R v)_i held
within the range of v_i and its fluid neighbours' values (bounded).

The approximate projection I - G L^-1 D is no projector where the WLS Laplacian L is not D G:
on random dam-break columns one step amplified modes at close pairs and free corners by up to
6.7% whatever dt (docs/design-notes.md, "Stability: the velocity filter"). The filter leaves
quadratic velocity fields (rigid motion, shear, Poiseuille flow) as they are and damps what the
fit cannot follow; filtering v* before the projection does not help (the projection makes
those modes).
"""
import numpy as np

from ..geometry import FLUID
from ..kernels import get as kernels
from ..parallel import global_sum
from .base import Part


def bounded(fitted, v_l, view):
    """Each component of the fitted centre values (n_owned, dim) held within the range of the
    row's own value and its fluid neighbours' (v_l: local values, owned first): a fit through
    five or six fluid neighbours can interpolate them with coefficients of 1e5 (the median row's
    sum of |r_ij| is 1.6), and one such row of the metre-scale dam break's front took a
    particle from 6 to 780 m/s in one step (docs/design-notes.md, "Fluid too thin to hold a
    pressure"). Where the fit is sound its centre value lies in that range but at extrema,
    which the row's own value bounds."""
    nbrs = view.neighbours
    out = np.empty_like(fitted)
    for axis in range(fitted.shape[1]):
        lo, hi = kernels().marked_range(nbrs.ptr, nbrs.idx, nbrs.n_rows, view.fluid_l,
                                        v_l[:, axis])
        out[:, axis] = np.clip(fitted[:, axis], lo, hi)
    return out


class VelocityFilter(Part):
    name = "velocity_filter"
    physical = False
    stages = {"after_correction": "filter"}

    def __init__(self, comm, epsilon, physics):
        self.comm = comm
        self.epsilon = epsilon
        self.physics = physics
        self.damping = 0.0  # the share of sum |v|^2 over the fluid the last step's filter took

    @classmethod
    def from_scene(cls, scene, setup):
        epsilon = scene.particles["velocity_filter"]
        return cls(setup.comm, epsilon, setup.physics) if epsilon > 0 else None

    def after_correction(self, flow):
        ph, state, view = self.physics, flow.state, flow.view
        fit = view.fluid_fit(ph.h, ph.alpha, flow.ops.min_eig, ph.fallback_eigenvalue)
        v = state["v"]
        v_l = view.extend(v)
        smooth = bounded(fit.values @ v_l, v_l, view)
        fluid = state["kind"] == FLUID
        filtered = fluid & fit.good
        state.arrays["v"] = np.where(filtered[:, None], v - self.epsilon * (v - smooth), v)
        before = global_sum(self.comm, (v[fluid] ** 2).sum())
        after = global_sum(self.comm, (state["v"][fluid] ** 2).sum())
        self.damping = 1.0 - after / before if before > 0 else 0.0

    def report(self, state, info):
        info.filter_damping = self.damping
