"""Gravity: v* += dt g on the fluid (Tiwari & Kuhnert eq. 7), and g . n along the boundary
particles' normals, from which the walls' Neumann rows take dp/dn = rho g . n (the consistent
wall condition of docs/method.md: with dp/dn = 0 a tank at rest showed twice its hydrostatic
pressure)."""
import numpy as np

from .base import Part


class Gravity(Part):
    name = "gravity"
    stages = {"accelerate": "gravity"}

    def __init__(self, g):
        self.g = np.array(g, dtype=np.float64)

    @classmethod
    def from_scene(cls, scene, setup):
        g = scene.fluid["gravity"]
        return cls(g) if any(c != 0.0 for c in g) else None

    def accelerate(self, flow):
        flow.v_star[flow.fluid] += flow.dt * self.g

    def normal_acceleration(self, state):
        return state["normal"] @ self.g
