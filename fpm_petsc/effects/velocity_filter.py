"""The velocity filter: after the correction, v_i -= epsilon (v_i - (R v)_i) on the fluid, R the
centre value of the second-order WLS fit through the fluid neighbours alone (wls.fit_values;
rows with a weak fluid neighbourhood are left as they are).

The approximate projection I - G L^-1 D is no projector where the WLS Laplacian L is not D G:
on random dam-break columns one step amplified modes at close pairs and free corners by up to
6.7% whatever dt (docs/design-notes.md, "Stability: the velocity filter"). The filter leaves
quadratic velocity fields (rigid motion, shear, Poiseuille flow) as they are and damps what the
fit cannot follow; filtering v* before the projection does not help (the projection makes
those modes).
"""
import numpy as np

from ..geometry import FLUID
from ..parallel import global_sum
from .base import Part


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
        smooth = fit.values @ view.extend(v)
        fluid = state["kind"] == FLUID
        filtered = fluid & fit.good
        state.arrays["v"] = np.where(filtered[:, None], v - self.epsilon * (v - smooth), v)
        before = global_sum(self.comm, (v[fluid] ** 2).sum())
        after = global_sum(self.comm, (state["v"][fluid] ** 2).sum())
        self.damping = 1.0 - after / before if before > 0 else 0.0

    def report(self, state, info):
        info.filter_damping = self.damping
