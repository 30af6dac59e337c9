"""Surface tension: the curvature of the free surface by circle fits (surface.curvature) and
its share of the Dirichlet pressure, p = p0 + sigma kappa (+ the viscous normal stress), with
kappa > 0 where the fluid is convex (Laplace's law; Tiwari & Kuhnert eq. 4); and the capillary
time-step limit dt <= factor sqrt(rho h^3 / (2 pi sigma))."""
import math

import numpy as np

from ..surface import curvature
from .base import Part


class SurfaceTension(Part):
    name = "surface_tension"
    stages = {"shape": "surface_tension"}

    def __init__(self, sigma, capillary_factor, physics):
        self.sigma = sigma
        self.capillary_factor = capillary_factor
        self.physics = physics

    @classmethod
    def from_scene(cls, scene, setup):
        sigma = scene.fluid["surface_tension"]
        if sigma <= 0:
            return None
        return cls(sigma, scene.time["capillary_factor"], setup.physics)

    def shape(self, state, view):
        """kappa and the fitted normal of every owned free-surface particle (0 elsewhere)."""
        surface = state["free_surface"]
        kappa, normal = curvature(view.x, view.neighbours, view.extend(surface),
                                  view.extend(state["normal"]), self.physics.h,
                                  self.physics.alpha)
        state.arrays["curvature"] = np.where(surface, kappa, 0.0)
        state.arrays["normal"] = np.where(surface[:, None], normal, state["normal"])

    def time_step_limits(self, state):
        ph = self.physics
        return {"capillary": self.capillary_factor * math.sqrt(
            ph.rho * ph.h ** 3 / (2 * math.pi * self.sigma))}

    def pressure_conditions(self, flow, conditions):
        surface = flow.state["free_surface"]
        conditions.dirichlet[surface] += self.sigma * flow.state["curvature"][surface]
