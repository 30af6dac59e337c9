"""Periodic boundaries ([domain] periodic): a particle that leaves the box through one side
comes back through the other, x_a <- x_a - floor((x_a - lo_a) / L_a) L_a in each periodic
direction, after the move and before the particles are distributed; it keeps its id, velocity
and pressure. Everything else sees the periodic images in the ghost layer (parallel/halo.py):
neighbour lists, stencils, the free surface, management and the diagnostics."""
from .base import Part


class Periodic(Part):
    name = "periodic"
    stages = {"after_move": "move"}

    def __init__(self, domain):
        self.domain = domain

    @classmethod
    def from_scene(cls, scene, setup):
        domain = setup.physics.domain
        return cls(domain) if domain is not None else None

    def after_move(self, state):
        """Wrap the moved positions into the box (walls included: those on a seam)."""
        state.arrays["x"] = self.domain.wrap(state["x"])
        return {}
