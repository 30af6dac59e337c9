"""The parts of the projection step: each physical effect of docs/scenes.md and each numerical part
in a module of its own (base.py says what a part may add to a step). PARTS lists them in the
order the step calls them; a part the scene does not call for is never built. A new effect is a
new module and one line in PARTS."""
from dataclasses import dataclass

import numpy as np

from .base import Part
from .conservation import MomentumCorrection
from .free_surface import FreeSurface
from .gravity import Gravity
from .inflow import Inflow
from .management import Management
from .outflow import Outflow
from .periodic import Periodic
from .strain_limit import StrainLimit
from .surface_tension import SurfaceTension
from .velocity_filter import VelocityFilter
from .viscosity import Viscosity
from .volume_correction import VolumeCorrection
from .walls import Walls

PARTS = (VolumeCorrection, Inflow, Management, Walls, Outflow, Periodic, FreeSurface,
         SurfaceTension, Viscosity, Gravity, VelocityFilter, MomentumCorrection, StrainLimit)


@dataclass(frozen=True)
class Setup:
    """What a run starts with, for the parts to decide on: the communicator, the first state,
    the shared settings, the first permanent id of each body (and the end of the last), and
    whether walls and boundaries enclose all the fluid (no free surface)."""

    comm: object
    state: object
    physics: object
    body_starts: np.ndarray
    enclosed: bool


def parts_for(scene, setup):
    """The parts the scene calls for, in step order (collective)."""
    parts = (kind.from_scene(scene, setup) for kind in PARTS)
    return [part for part in parts if part is not None]


def effect_names(parts):
    """The physical effects among the parts (summary.json's "effects")."""
    return [part.name for part in parts if part.physical]


__all__ = ["PARTS", "Part", "Setup", "effect_names", "parts_for"]
