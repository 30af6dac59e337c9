"""Free-surface detection and curvature."""
import os

import numpy as np
import pytest

from fpm_petsc.kernels import compiled, reference
from fpm_petsc.manufactured import disk_part
from fpm_petsc.neighbours import find_neighbours
from fpm_petsc.effects.free_surface import WALL_MARGIN
from fpm_petsc.surface import circle_fit, curvature, detect, moment_normals

CASES = os.path.join(os.path.dirname(__file__), "..", "cases")


def _disk(n_side=41):
    cloud = disk_part(n_side, jitter=0.25)
    return cloud.x, cloud.kind != 0, 2.0 / (n_side - 1)


def test_detection_finds_exactly_the_outer_ring_of_a_jittered_disk():
    x, ring, dx = _disk()
    h = 3 * dx
    flags = detect(x, np.arange(len(x)), np.ones(len(x), bool), np.zeros(len(x), bool),
                   np.zeros_like(x), 0.75 * h)
    assert np.array_equal(flags, ring)


def test_compiled_detection_matches_reference():
    x, _, dx = _disk(25)
    role = np.ones(len(x), np.int8)
    role[:5] = 2  # a few "walls" with arbitrary normals exercise the wall arcs
    angle = np.arange(len(x)) * 1.3
    normal = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    rows = np.arange(len(x))
    ptr, idx = compiled.neighbours_of(x, x, 1.5 * 3 * dx)
    for radius, margin in ((0.6 * 3 * dx, 0.0), (0.75 * 3 * dx, 0.0), (0.75 * 3 * dx, dx)):
        assert np.array_equal(
            compiled.free_surface(x, rows, ptr, idx, role, normal, radius, margin),
            reference.free_surface(x, rows, ptr, idx, role, normal, radius, margin))


def test_a_wall_hides_no_contact_line_particle():
    # A row of fluid particles a spacing above a floor, fluid to the left: the rightmost is on
    # the free surface (nothing beyond it), the others are covered by the fluid above them.
    dx = 0.1
    g = np.stack(np.meshgrid(np.arange(6) * dx, (np.arange(5) + 1) * dx), -1).reshape(-1, 2)
    floor = np.stack([np.arange(-3, 12) * dx, np.zeros(15)], axis=1)
    x = np.concatenate([g, floor])
    walls = np.arange(len(x)) >= len(g)
    normal = np.where(walls[:, None], [0.0, -1.0], 0.0)
    toe = np.argmax(g[:, 0] - g[:, 1])  # the bottom-right particle
    inner = (g[:, 0] > 0.5 * dx) & (g[:, 0] < 4.5 * dx) & (g[:, 1] < 3.5 * dx)
    for margin in (0.0, WALL_MARGIN * dx):  # the step's circles keep a spacing off the wall
        flags = detect(x, np.arange(len(g)), ~walls, walls, normal, 0.75 * 3 * dx, margin)
        assert flags[toe]
        assert not flags[inner].any()


@pytest.mark.serial  # a serial computation (COMM_SELF)
@pytest.mark.parametrize("seed", [3, 4])
def test_gaps_of_a_random_fill_along_the_walls_are_no_free_surface(seed, monkeypatch):
    """The dam-break column as the case fills it (seeds 3 and 4): the random fill leaves gaps
    up to 3 spacings wide along the walls; with the test circles' centres allowed up to the wall
    lines, bulk particles beside them were flagged (and held at p0)."""
    import fpm_petsc.effects.free_surface as free_surface
    from mpi4py import MPI

    from fpm_petsc.geometry import FLUID
    from fpm_petsc.scene import parse
    from fpm_petsc.simulation import Simulation

    with open(os.path.join(CASES, "dam_break.toml")) as f:
        scene = parse(f.read().replace("seed = 7", f"seed = {seed}"), "column.toml")

    def bulk_flags():
        sim = Simulation(MPI.COMM_SELF, scene, quiet=True)
        state = sim.state
        sim.stepper.geometry(state)[0].destroy()
        x = state["x"]
        bulk = (state["kind"] == FLUID) & (x[:, 0] < 0.09) & (x[:, 1] < 0.15)
        return int((bulk & state["free_surface"]).sum()), int(state["free_surface"].sum())

    flagged, surface = bulk_flags()
    assert flagged == 0 and surface > 60  # the top and the right side stay surface
    monkeypatch.setattr(free_surface, "WALL_MARGIN", 0.0)
    assert bulk_flags()[0] >= 2


@pytest.mark.parametrize("radius", [1.0, 2.5])
def test_curvature_of_a_circle_is_one_over_its_radius(radius):
    n = int(round(2 * np.pi * radius / 0.1))
    angle = 2 * np.pi * np.arange(n) / n
    ring = radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    h = 0.3
    nbrs = find_neighbours(ring, n, h)
    normals = ring / radius * 0.999  # as moment normals would point
    kappa, normal = curvature(ring, nbrs, np.ones(n, bool), normals, h)
    np.testing.assert_allclose(kappa, 1 / radius, rtol=1e-2)
    np.testing.assert_allclose(normal, ring / radius, atol=1e-6)


def test_curvature_where_the_surface_is_sparse_is_the_circle_through_three_points():
    # A ring whose spacing widens to 0.26 around angle 0 (h = 0.3): the particle there has only
    # its two nearest surface particles within h. kappa = 0 there once fed the underdamped square
    # drop's four-fold mode (docs/design-notes.md, "The curvature where the surface is sparse").
    radius, h = 1.0, 0.3
    angle = np.r_[0.0, np.arange(0.26, 2 * np.pi - 0.26 + 1e-9, 0.1), 2 * np.pi - 0.26]
    ring = radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    nbrs = find_neighbours(ring, len(ring), h)
    assert (nbrs.rows() == 0).sum() == 2
    kappa, _ = curvature(ring, nbrs, np.ones(len(ring), bool), ring * 0.999, h)
    np.testing.assert_allclose(kappa, 1 / radius, rtol=1e-2)


def test_curvature_of_a_straight_edge_is_zero():
    line = np.stack([np.arange(20) * 0.1, np.full(20, 0.3)], axis=1)
    nbrs = find_neighbours(line, 20, 0.3)
    kappa, normal = curvature(line, nbrs, np.ones(20, bool), np.tile([0.0, 1.0], (20, 1)), 0.3)
    assert np.abs(kappa).max() < 1e-8
    np.testing.assert_allclose(normal, np.tile([0.0, 1.0], (20, 1)), atol=1e-8)
    assert circle_fit(line - line[5], np.ones(20))[0] == pytest.approx(0.0, abs=1e-8)


def test_moment_normals_point_out_of_the_fluid():
    x, ring, dx = _disk(31)
    nbrs = find_neighbours(x, len(x), 3 * dx)
    n = moment_normals(x, nbrs, np.ones(len(x), bool), 3 * dx)
    outward = x[ring] / np.linalg.norm(x[ring], axis=1)[:, None]
    # Within 32 degrees on a jittered cloud; the circle fit refines them where curvature is needed.
    assert np.min(np.einsum("ij,ij->i", n[ring], outward)) > 0.85
    only = np.zeros(len(x), bool)
    only[ring] = True
    n_ring = moment_normals(x, nbrs, np.ones(len(x), bool), 3 * dx, rows=only)
    np.testing.assert_array_equal(n_ring[ring], n[ring])
    assert not n_ring[~only].any()


def _two_drops(gap):
    """Two lattice drops of radius 0.5 side by side, `gap` apart (spacing 0.1, h 0.31)."""
    from scenes import TEMPLATE
    from fpm_petsc.scene import parse

    body = ('shape = "disk"\ncenter = [{:.3f}, 0.0]\nradius = 0.5\n\n[[body]]\nshape = "disk"\n'
            'center = [{:.3f}, 0.0]\nradius = 0.5').format(-0.5 - gap / 2, 0.5 + gap / 2)
    return parse(TEMPLATE.format(name="two", end_time=0.1, fluid="surface_tension = 1.0",
                                 layout="lattice", body=body, h=0.31, extra=""), "two.toml")


def _surface_after(comm, scene, steps):
    """Free-surface particles after the geometry of `steps` steps, the particles not moving."""
    from fpm_petsc.simulation import Simulation

    sim = Simulation(comm, scene, quiet=True)
    for _ in range(steps):
        sim.stepper.geometry(sim.state)[0].destroy()
        sim.state.step += 1
    return comm.allreduce(int(sim.state["free_surface"].sum()))


@pytest.mark.parametrize("gap, apart", [(0.2, True), (0.1, False)])
def test_two_surfaces_stay_apart_until_they_touch(comm, gap, apart):
    # Each drop alone: its outline ring is its surface (32 particles at R = 0.5, spacing 0.1).
    ring = _surface_after(comm, _two_drops(gap=3.0), steps=1) // 2
    first = _surface_after(comm, _two_drops(gap), steps=1)  # each body against itself
    later = _surface_after(comm, _two_drops(gap), steps=12)  # full searches at 0 and 10
    assert first == 2 * ring
    if apart:  # 2 spacings apart: the test circle (2.3 spacings) fits nowhere between them
        assert later == 2 * ring
    else:  # 1 spacing apart (< 1.2): they have met
        assert later < 2 * ring


def test_fluid_too_thin_to_hold_a_pressure_takes_the_surface_row(comm):
    """A fluid particle off the surface with fewer than MIN_HELD neighbours off it gets the
    surface's Dirichlet row (the metre-scale dam break's sheet along the floor: two such
    particles took 4e6 Pa in one step): a drop whose particles are all marked surface but one
    id in seven, against a count over all particles within h."""
    from types import SimpleNamespace

    from scenes import drop_scene
    from fpm_petsc.effects.free_surface import MIN_HELD, thin_fluid
    from fpm_petsc.simulation import Simulation
    from fpm_petsc.stepper import PressureConditions
    from fpm_petsc.wls import DIRICHLET

    sim = Simulation(comm, drop_scene(), quiet=True)
    state = sim.state
    view, _, _ = sim.stepper.geometry(state, stencils=False)  # a drop: no pair cut
    state.arrays["free_surface"] = state["ids"] % 7 != 0
    thin = thin_fluid(state, view)
    x_all = np.concatenate(comm.allgather(state["x"]))
    off_all = np.concatenate(comm.allgather(~state["free_surface"]))
    near = np.linalg.norm(state["x"][:, None] - x_all[None], axis=2) < sim.physics.h
    held = (near & off_all[None]).sum(axis=1) - ~state["free_surface"]  # itself excluded
    expected = ~state["free_surface"] & (held < MIN_HELD)
    assert np.array_equal(thin, expected)
    assert comm.allreduce(int(thin.sum())) > 0
    assert comm.allreduce(int((expected ^ ~state["free_surface"]).sum())) > 0  # both kinds
    part = sim.stepper.part("free_surface")
    conditions = PressureConditions.interior(state.n, 0.0)
    part.pressure_conditions(SimpleNamespace(state=state, view=view), conditions)
    assert np.all(conditions.row_kind[thin | state["free_surface"]] == DIRICHLET)
    assert not np.any(conditions.row_kind[~thin & ~state["free_surface"]] == DIRICHLET)
    view.destroy()
