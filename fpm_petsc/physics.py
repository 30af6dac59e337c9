"""The settings every part of the step shares: the fluid's density and ambient pressure, the
discretisation (spacing, smoothing length, weight, the stencils' fallback threshold), the
periodic box, if any, and the projection's form."""
from dataclasses import dataclass

from .domain import Domain


@dataclass(frozen=True)
class Physics:
    rho: float
    p0: float
    h: float
    spacing: float
    alpha: float
    fallback_eigenvalue: float  # below it a stencil falls back to a linear gradient
    domain: Domain = None  # the periodic box ([domain]); None: no direction is periodic
    midpoint: bool = False  # pressure.projection = "midpoint" (Stepper.step)

    @classmethod
    def from_scene(cls, scene):
        f, p = scene.fluid, scene.particles
        return cls(rho=f["density"], p0=f["ambient_pressure"], h=p["smoothing_length"],
                   spacing=p["spacing"], alpha=p["alpha"],
                   fallback_eigenvalue=p["fallback_eigenvalue"],
                   domain=Domain.from_scene(scene),
                   midpoint=scene.pressure["projection"] == "midpoint")
