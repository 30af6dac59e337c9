"""The invariants each row reports, measured on flows whose answer is known: a body in uniform
motion, a disk in rigid rotation, a shear flow, a drop's surface, a column at rest."""
import numpy as np
import pytest

from fpm_petsc.diagnostics import boundary_share, measure
from fpm_petsc.effects.viscosity import dissipation_share, strain_squared
from fpm_petsc.geometry import FLUID
from fpm_petsc.scene import parse
from fpm_petsc.simulation import Simulation

from scenes import drop_text
from test_hydrostatic import TANK

MU = 0.1
WEDGE = 'shape = "polygon"\nvertices = [[0.0, 0.0], [3.0, -0.52898], [3.0, 0.52898]]'


def _row(comm, text, velocity=None, gravity=None, sigma=0.0):
    """measure() on the scene's first cloud with the given velocity field (fluid only)."""
    sim = Simulation(comm, parse(text, "invariants.toml"), quiet=True)
    state = sim.state
    if velocity is not None:
        fluid = (state["kind"] == FLUID)[:, None]
        state.arrays["v"] = np.where(fluid, velocity(state["x"]), 0.0)
    view, ops, _ = sim.stepper.geometry(state)
    dissipation = dissipation_share(state, 2 * MU * strain_squared(ops, view.extend(state["v"])),
                                    sim.physics.rho)
    row = measure(comm, state, view, sim.physics, gravity=gravity, sigma=sigma,
                  dissipation=dissipation)
    view.destroy()
    return row


def _field(u, v):
    return lambda x: np.stack([u(x), v(x)], axis=1)


@pytest.mark.parametrize("layout", ["lattice", "random"])
def test_a_body_in_uniform_motion(comm, layout):
    row = _row(comm, drop_text(layout=layout), _field(lambda x: 0.3 + 0 * x[:, 0],
                                                      lambda x: -0.2 + 0 * x[:, 0]))
    mass = row["mass"]
    assert row["momentum_x"] == pytest.approx(0.3 * mass, rel=1e-12)
    assert row["momentum_y"] == pytest.approx(-0.2 * mass, rel=1e-12)
    assert row["kinetic_energy"] == pytest.approx(0.5 * 0.13 * mass, rel=1e-12)
    assert abs(row["angular_momentum"]) < 1e-12
    assert abs(row["dissipation_rate"]) < 1e-20


SKIN_RADIUS = 1.05  # the disk of R = 1 with the half-spacing skin its surface particles stand for


@pytest.mark.parametrize("layout", ["lattice", "random"])
def test_a_disk_in_rigid_rotation(comm, layout):
    """L = rho omega pi R^4 / 2, K = omega L / 2 (R = 1, omega = 1) within 1%: the masses (the
    particles' shares of the fluid triangles) weigh r^2 to the cloud's resolution (measured
    +0.30% lattice, +0.62% random); a rigid rotation dissipates nothing."""
    row = _row(comm, drop_text(layout=layout), _field(lambda x: -x[:, 1], lambda x: x[:, 0]))
    exact = np.pi / 2
    assert row["angular_momentum"] == pytest.approx(exact, rel=0.01)
    assert row["kinetic_energy"] == pytest.approx(exact / 2, rel=0.01)
    # P = omega z x sum m x: the masses' centre is the disk's to 1e-4 R (the outline's particles
    # are not placed symmetrically; measured 1.6e-5 lattice, 7.2e-5 random)
    assert np.hypot(row["momentum_x"], row["momentum_y"]) < 1e-4 * row["mass"]
    assert abs(row["dissipation_rate"]) < 1e-20
    # the inscribed outline polygon with its skin (measured -0.4%)
    assert row["volume"] == pytest.approx(np.pi * SKIN_RADIUS ** 2, rel=0.005)


def test_a_shear_flow_dissipates_mu_gamma_squared_per_volume(comm):
    row = _row(comm, drop_text(), _field(lambda x: 2.0 * x[:, 1], lambda x: 0 * x[:, 1]))
    assert row["dissipation_rate"] == pytest.approx(MU * 2.0 ** 2 * row["mass"], rel=1e-10)


def test_a_drop_has_the_surface_energy_of_its_perimeter(comm):
    row = _row(comm, drop_text(), sigma=2.0)  # sigma 2, R = 1: 4 pi (measured -0.04%)
    assert row["surface_energy"] == pytest.approx(2.0 * 2 * np.pi, rel=0.001)
    assert row["total_energy"] == pytest.approx(row["surface_energy"], rel=1e-12)


BOX = 'shape = "box"\nmin = [{lo}, -0.5]\nmax = [{hi}, 0.5]'


def test_blocks_apart_have_the_surface_energy_of_their_outlines(comm):
    """The surface through the outline particles of a lattice box (side 1: 4.0) and of two
    boxes 2 spacings apart (8.0: nothing bridges the gap before the surfaces meet), exactly."""
    one = _row(comm, drop_text(body=BOX.format(lo=-0.5, hi=0.5)), sigma=1.0)
    two = _row(comm, drop_text(body=BOX.format(lo=-1.1, hi=-0.1) + "\n[[body]]\n"
                               + BOX.format(lo=0.1, hi=1.1)), sigma=1.0)
    assert one["surface_energy"] == pytest.approx(4.0, rel=1e-12)
    assert two["surface_energy"] == pytest.approx(8.0, rel=1e-12)


def test_a_wedge_has_the_surface_energy_of_its_outline_tip_included(comm):
    """The 20-degree wedge of cases/hard/cloud_wedge.toml: the surface through its outline
    particles is the perimeter of their convex hull (7.1505), to round-off. With each
    particle's own tangent the tip's neighbours, 80 degrees off it, were no segment of it."""
    from scipy.spatial import ConvexHull

    text = drop_text(body=WEDGE)
    row = _row(comm, text, sigma=1.0)
    sim = Simulation(comm, parse(text, "wedge.toml"), quiet=True)
    outline = ConvexHull(np.concatenate(comm.allgather(sim.state["x"]))).area
    assert row["surface_energy"] == pytest.approx(outline, rel=1e-12)


def test_a_lattice_box_has_one_volume_on_any_number_of_ranks(comm):
    """The box of side 1 (its outline particles) and the skin: 1.0 + 0.05 x 4.0, however the
    ranks split it (the cocircular cells of the lattice triangulated alike on every rank:
    view.id_jitter; before, 1.21 on 2 ranks)."""
    assert _row(comm, drop_text(body=BOX.format(lo=-0.5, hi=0.5)))["volume"] == \
        pytest.approx(1.2, rel=1e-9)


@pytest.mark.parallel
@pytest.mark.parametrize("body", [None, BOX.format(lo=-0.5, hi=0.5)])
def test_an_area_preserving_stretch_keeps_the_volume(comm, body):
    """The lattice disk of R = 1 and the box, their particles moved by x -> (x e^s, y e^-s) to
    an aspect ratio e^(2 s) of 2.7 and 4.1 (no solver; the exact area stays): the volume stays
    to 1e-9 on any number of ranks, where the old skin of half a spacing times the surface's
    length grew with the length (+1.72% and +3.39% for the disk, +2.13% and +4.25% for the
    box)."""
    text = drop_text(**({} if body is None else {"body": body}))
    volumes, lengths = [], []
    for s in (0.0, 0.5, 0.7):
        sim = Simulation(comm, parse(text, "stretch.toml"), quiet=True)
        state = sim.state
        fluid = state["kind"] == FLUID
        state.arrays["x"][fluid] *= np.exp([s, -s])
        view, _, _ = sim.stepper.geometry(state, stencils=False)
        row = measure(comm, state, view, sim.physics, sigma=1.0)
        view.destroy()
        volumes.append(row["volume"])
        lengths.append(row["surface_energy"])
    assert lengths[2] > 1.25 * lengths[0]  # the outline is 25% longer or more
    assert volumes[1] == pytest.approx(volumes[0], rel=1e-9)
    assert volumes[2] == pytest.approx(volumes[0], rel=1e-9)


def test_a_lone_droplet_counts_its_own_square(comm):
    """A fluid particle in no fluid triangle (a droplet of one particle thrown off a splash, a
    filament one particle thick) counts spacing^2: the box of the test above, 1.2, and one
    particle 2 box widths off, 1.21, on any number of ranks (before, the droplet counted 0)."""
    sim = Simulation(comm, parse(drop_text(body=BOX.format(lo=-0.5, hi=0.5)), "lone.toml"),
                     quiet=True)
    state = sim.state
    if comm.rank == 0:
        droplet = {name: values[:1].copy() for name, values in state.arrays.items()}
        droplet["x"][0, :2] = (2.5, 0.0)
        droplet["ids"][0] = 10 ** 6
        state.append(droplet)
    view, _, _ = sim.stepper.geometry(state)
    row = measure(comm, state, view, sim.physics)
    view.destroy()
    assert row["n_fluid"] == 122
    assert row["volume"] == pytest.approx(1.2 + 0.1 ** 2, rel=1e-9)


def test_neighbouring_ids_are_moved_independently():
    """view.id_jitter: consecutive ids get displacements as far apart as independent uniform
    ones (the mean |difference| of two is a third of the range), so four points of a ring
    with consecutive ids leave their circle (a multiplicative hash gave 9e-6 of the range)."""
    from fpm_petsc.view import JITTER, id_jitter

    jitter = id_jitter(np.arange(1000, 3000), 1.0) / JITTER
    assert np.abs(jitter).max() <= 0.5
    assert np.abs(np.diff(jitter, axis=0)).mean() == pytest.approx(1 / 3, rel=0.05)


@pytest.mark.parallel
def test_a_tank_measures_one_volume_on_any_number_of_ranks(comm):
    """A random column in its tank measures the volume of one rank on all: at the tank's two
    corners a triangle has two wall corners of different normals, and the share it counts
    follows the one of lower id (the first in Qhull's order gave 3e-4 of the paper's dam
    break apart on 1 and 2 ranks)."""
    from mpi4py import MPI

    random = TANK.replace('layout = "lattice"', 'layout = "random"\nseed = 7')
    volume = _row(comm, random)["volume"]
    serial = _row(MPI.COMM_SELF, random)["volume"]
    assert volume == pytest.approx(serial, rel=1e-12)


def test_boundary_share_does_not_hang_on_the_corner_order():
    """A triangle at a tank's corner: a fluid corner and two wall corners whose normals differ;
    every order of its corners gives the same share."""
    corners = np.array([[0.5, 0.6], [0.0, 1.0], [1.0, 0.0]])
    fluid = np.array([True, False, False])
    normals = np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0]])
    ids = np.array([7, 3, 5])
    shares = {round(float(boundary_share(corners[p][None], fluid[p][None], normals[p][None],
                                         ids[p][None], 0.5)[0]), 12)
              for p in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [2, 1, 0], [1, 2, 0], [2, 0, 1])}
    assert len(shares) == 1 and 0.0 < shares.pop() < 1.0


def test_a_column_at_rest_has_its_potential_energy(comm):
    """rho g W H^2 / 2 for the 0.4 x 0.4 column (measured +0.24%: the masses take the whole
    strips to the walls); its volume counts half a spacing beyond its outer particles toward
    the gas and the walls alike: the lattice's particles from 0.02 to 0.38 across and 0.02 to
    0.4 up, (0.36 + 0.02) x (0.38 + 0.02) (measured 0.1519, -0.07%)."""
    row = _row(comm, TANK, gravity=np.array([0.0, -9.81]))
    assert row["potential_energy"] == pytest.approx(1000 * 9.81 * 0.4 * 0.4 ** 2 / 2, rel=0.005)
    assert row["kinetic_energy"] == 0.0
    assert row["volume"] == pytest.approx(0.38 * 0.40, rel=0.01)


def test_a_shear_wave_loses_to_the_viscous_step_what_its_viscosity_takes(comm, tmp_path):
    """u = U sin(k y) in the periodic box (nu = 0.01, k = 2 pi, dt = 0.01): Lap u = -k^2 u, so
    the viscous step takes W' = 2 nu k^2 K a unit time (measured -2.8%: the WLS Laplacian at
    h = 3.1 spacings, 20 particles a wavelength) and the dissipation integral of 2 mu D : D as
    much (measured -7.2%: the square of the WLS gradient's -3.6%); nothing else in the step
    takes energy but the filter (1e-4 of K a step), so K + W never rises above its first value
    and falls by the filter's share only."""
    import csv
    import os

    from test_periodic import BOX as PERIODIC_BOX

    out = comm.bcast(str(tmp_path), root=0)
    text = PERIODIC_BOX.format(u='"0.1*sin(2*pi*y)"', v="0.0")
    text = text.replace("end_time = 1.0", "end_time = 0.1").replace("max_dt = 0.05",
                                                                    "max_dt = 0.01")
    Simulation(comm, parse(text, "shear_wave.toml"), output=out, quiet=True).run()
    rows = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    rows = comm.bcast(rows, root=0)
    first, second = rows[0], rows[1]
    exact = 2 * 0.01 * (2 * np.pi) ** 2 * first["kinetic_energy"]
    work = (second["viscous_work"] - first["viscous_work"]) / second["dt"]
    dissipated = (second["dissipated_energy"] - first["dissipated_energy"]) / second["dt"]
    assert work == pytest.approx(exact, rel=0.04)
    assert dissipated == pytest.approx(exact, rel=0.1)
    budget = np.array([r["kinetic_energy"] + r["viscous_work"] for r in rows])
    assert len(rows) == 10 and rows[-1]["kinetic_energy"] < 0.95 * first["kinetic_energy"]
    assert np.all(np.diff(budget) <= 1e-15) and budget[-1] > budget[0] * (1 - 0.002)


def test_a_falling_drop_keeps_its_total_energy(comm, tmp_path):
    """Free fall: the potential energy taken halfway along the next move makes kinetic +
    potential constant under the step's x^{n+1} = x^n + dt v^n, v^{n+1} = v^n + dt g (at x^{n+1}
    itself it rose by M dt^2 g^2 / 2 a step)."""
    import csv
    import os

    out = comm.bcast(str(tmp_path), root=0)
    text = drop_text(name="falling", end_time=0.2, fluid="gravity = [0.0, -9.81]")
    Simulation(comm, parse(text, "falling.toml"), output=out, quiet=True).run()
    totals = None
    if comm.rank == 0:
        with open(os.path.join(out, "diagnostics.csv")) as f:
            totals = [float(r["total_energy"]) for r in csv.DictReader(f)]
    totals = comm.bcast(totals, root=0)
    assert len(totals) == 20
    assert max(abs(t - totals[0]) for t in totals) < 1e-9 * max(abs(totals[0]), 1.0)
