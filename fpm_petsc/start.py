"""How a run starts: the scene's particles (each rank making its share) or a checkpoint's, the
parts of the step the scene calls for, and the checks that stop a bad scene before the first
step."""
import numpy as np

from .diagnostics import fluid_triangles, particle_volumes
from .domain import Domain
from .effects import Setup, parts_for
from .effects.free_surface import WALL_MARGIN
from .geometry import (FLUID, INFLOW, _winding_inside, body_id_starts, closed_loops,
                       initial_particles, load_weights, nearest_wall)
from .io.checkpoint import read_checkpoint
from .parallel import (RCB, first_given, global_all, global_any, global_count, global_max,
                       migrate)
from .physics import Physics
from .scene import SceneError
from .state import STATE_FIELDS, State
from .surface import detect
from .view import LocalView


def initial_state(comm, scene):
    """(state, decomposition): the scene's particles spread over comm by RCB, with the checks
    of the bodies (collective)."""
    try:
        part, failure = initial_particles(scene, comm.rank, comm.size), None
    except SceneError as error:  # a body's expression not finite here: every rank stops
        part, failure = None, (error.where, error.message)
    failure = first_given(comm, failure)
    if failure is not None:
        raise SceneError(scene.path, *failure)
    n = len(part.ids)
    arrays = dict(part.arrays(), free_surface=np.zeros(n, dtype=bool), curvature=np.zeros(n),
                  mass=np.zeros(n))  # weighed once the free surface is known (weigh())
    _check_bodies(comm, scene, arrays)
    rcb = RCB.build(comm, arrays["x"], load_weights(arrays["kind"]))
    next_id = int(global_max(comm, arrays["ids"] + 1, empty=0))
    return State(migrate(comm, rcb.owner(arrays["x"]), arrays), next_id=next_id), rcb


def restart_state(comm, path):
    """(state, decomposition, meta) from a checkpoint (collective). A checkpoint written before
    particles carried their mass has none: the masses are all zero then (weigh() them)."""
    try:
        arrays, meta, rcb = read_checkpoint(comm, path, STATE_FIELDS, optional=("mass",),
                                            weights=lambda a: load_weights(a["kind"]))
    except (OSError, KeyError) as error:
        raise SceneError(path, "", f"cannot be read as a checkpoint ({error})") from None
    if "mass" not in arrays:
        arrays["mass"] = np.zeros(len(arrays["ids"]))
    # Checkpoints written before particle management have no next_id: any unused id does.
    next_id = int(meta["next_id"]) if "next_id" in meta else \
        int(global_max(comm, arrays["ids"] + 1, empty=0))
    state = State(arrays, time=float(meta["time"]), step=int(meta["step"]), next_id=next_id)
    return state, rcb, meta


def step_parts(comm, scene, state, decomposition):
    """The parts of the step that the scene calls for; the free surface only where some fluid
    is not enclosed (collective)."""
    physics = Physics.from_scene(scene)
    setup = Setup(comm=comm, state=state, physics=physics, body_starts=body_id_starts(scene),
                  enclosed=_enclosed(comm, scene, state, decomposition, physics))
    return physics, parts_for(scene, setup)


def _enclosed(comm, scene, state, decomposition, physics):
    """Whether no fluid can have a free surface: walls and boundaries joined into closed loops
    enclose all fluid, or, in a periodic domain, the empty-circle test finds no fluid particle
    of the first state on the free surface (with the periodic images and the walls: a box
    filled across its periods, a channel between walls)."""
    if physics.domain is not None:
        return not _on_free_surface(comm, scene, state, decomposition, physics)
    closed = closed_loops([w.polyline for w in scene.walls + scene.boundaries])
    if not closed:
        return False
    fluid = state["x"][state["kind"] == FLUID]
    inside = np.zeros(len(fluid), dtype=bool)
    for line in closed:
        inside |= _winding_inside(line, fluid)
    return global_all(comm, inside.all())


def _on_free_surface(comm, scene, state, decomposition, physics):
    """True on every rank when the free-surface test finds a fluid particle of `state` on the
    free surface (collective)."""
    beta = scene.particles["surface_circle"]
    view = LocalView.build(comm, decomposition, state, physics.h, 2 * beta * physics.h,
                           physics.domain)
    rows = np.flatnonzero(state["kind"] == FLUID)
    flags = detect(view.x, rows, view.fluid_l, ~view.fluid_l, view.normal, beta * physics.h,
                   wall_margin=WALL_MARGIN * physics.spacing)
    view.destroy()
    return global_any(comm, flags.any())


def _check_bodies(comm, scene, arrays):
    fluid = arrays["kind"] == FLUID
    if global_count(comm, fluid) == 0:
        clearance = scene.particles["wall_clearance"]
        raise SceneError(scene.path, "body", "the bodies hold no fluid particle (all lie within "
                                             f"{clearance:g} spacings of a wall, or are too "
                                             "small)")
    if scene.walls:
        behind, _, _ = nearest_wall(scene.walls, arrays["x"][fluid], Domain.from_scene(scene))
        worst = global_max(comm, behind, empty=-np.inf)
        if worst > 0:
            raise SceneError(scene.path, "body", f"fluid lies behind a wall (up to {worst:.3g} "
                                                 "beyond it): bodies must be on the walls' "
                                                 "fluid side (on the left walking along them)")


def weigh(comm, state, view, physics):
    """Give the particles their masses, where they have none yet (collective): each fluid
    particle rho times its own volume (its share of the fluid's Delaunay triangles,
    diagnostics.particle_volumes, on the view of its positions with the free surface known),
    each inflow buffer particle rho spacing^2 (its rows lie a spacing apart), the others 0.
    From then on the particles carry their masses (management moves mass between them)."""
    if global_any(comm, state["mass"].any()):
        return
    triangles, areas = fluid_triangles(state, view, physics.spacing)
    volumes = particle_volumes(state, view, triangles, areas, physics.spacing)
    kind = state["kind"]
    mass = np.where(kind == FLUID, physics.rho * volumes, 0.0)
    mass[kind == INFLOW] = physics.rho * physics.spacing ** 2
    state.arrays["mass"] = mass