"""Particle management: holes are filled, crowded pairs merged, new particles get interpolated
values, an intact cloud is left alone, and 1 and 2 ranks make the same particles."""
import os

import numpy as np
import pytest
from mpi4py import MPI
from scipy.spatial import cKDTree

from fpm_petsc.geometry import FLUID
from fpm_petsc.simulation import Simulation

from scenes import drop_scene
from compare import assert_same_state

CASES = os.path.join(os.path.dirname(__file__), "..", "cases")
HOLE_CENTRE, HOLE = np.array([0.1, 0.05]), 0.06  # takes out two neighbouring lattice particles
CROWDED = (0.52, 0.5)  # a particle put 0.2 spacings from the lattice particle at (0.5, 0.5)


def _manage(sim):
    """One management pass on the positions as they are."""
    changes = sim.stepper.part("management").apply(sim.state,
                                                   sim.stepper.views.current(sim.state))
    sim.stepper.views.forget()
    return changes


def _gather(comm, state, name):
    return np.concatenate(comm.allgather(state[name]))


def _damaged_drop(comm, velocity=lambda x: np.zeros_like(x), pressure=lambda x: np.zeros(len(x))):
    """A lattice drop (R = 1, spacing 0.1) with a hole at its centre and one crowded pair."""
    sim = Simulation(comm, drop_scene(), quiet=True)
    state = sim.state
    keep = np.linalg.norm(state["x"] - HOLE_CENTRE, axis=1) > HOLE
    state.arrays = {k: v[keep] for k, v in state.arrays.items()}
    if comm.rank == 0:
        extra = {"x": np.array([CROWDED]), "v": np.zeros((1, 2)), "p": np.zeros(1),
                 "kind": np.array([FLUID], dtype=state["kind"].dtype), "normal": np.zeros((1, 2)),
                 "ids": np.array([state.next_id]), "free_surface": np.zeros(1, dtype=bool),
                 "curvature": np.zeros(1), "mass": np.array([0.01])}
        state.arrays = {k: np.concatenate([v, extra[k]]) for k, v in state.arrays.items()}
    state.next_id += 1
    state.arrays["v"] = velocity(state["x"])
    state.arrays["p"] = pressure(state["x"])
    state.arrays["mass"] = np.where(state["kind"] == FLUID, 0.01, 0.0)  # the lattice's spacing^2
    sim.stepper.views.forget()  # the particles changed
    return sim


def test_a_hole_is_filled_and_a_crowded_pair_merged(comm):
    sim = _damaged_drop(comm)
    before = comm.allreduce(sim.state.n)
    first_new = sim.state.next_id
    changes = _manage(sim)
    x, ids = _gather(comm, sim.state, "x"), _gather(comm, sim.state, "ids")
    assert changes.removed == 1
    assert changes.added >= 1
    assert len(x) == before + changes.added - changes.removed
    assert len(np.unique(ids)) == len(ids)
    new = ids >= first_new
    assert new.sum() == changes.added
    assert (np.linalg.norm(x[new] - HOLE_CENTRE, axis=1) < 2 * HOLE).all()  # only in the hole
    # The hole is gone: no point of it is farther than fill_gap spacings from a particle.
    grid = HOLE_CENTRE + np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 21),
                                              np.linspace(-0.1, 0.1, 21)), axis=-1).reshape(-1, 2)
    gap, _ = cKDTree(x).query(grid)
    assert gap.max() <= 0.1 * sim.scene.management["fill_gap"] * 1.05
    # The crowded pair became one particle at its midpoint.
    nearest, _ = cKDTree(x).query(x, k=2)
    assert nearest[:, 1].min() > 0.5 * 0.1
    assert np.isclose(np.linalg.norm(x - [0.51, 0.5], axis=1).min(), 0.0)


@pytest.mark.multirank
def test_one_and_all_ranks_make_the_same_particles(comm):
    sim, serial = _damaged_drop(comm), _damaged_drop(MPI.COMM_SELF)
    _manage(sim)
    _manage(serial)
    assert_same_state(comm, sim.state, serial.state, names=("x", "v", "p"), tolerance=1e-12)


def _riddled(comm, periodic=False):
    """The lattice drop (or the periodic box of tests/test_periodic.py) with an eighth of its
    particles taken out (by id, the same on every rank count) and a crowded partner 0.22
    spacings from every 13th: many holes and pairs, near one another and across the ranks'
    boundaries (and the box's seams)."""
    from test_periodic import _box_scene

    sim = Simulation(comm, _box_scene(0.0, 0.0) if periodic else drop_scene(), quiet=True)
    spacing = sim.physics.spacing
    state = sim.state
    ids = state["ids"]
    state.arrays = {k: v[(ids * 2654435761) % 8 != 0] for k, v in state.arrays.items()}
    fluid = state["kind"] == FLUID
    crowded = np.flatnonzero(fluid & (state["ids"] % 13 == 5))
    extra = {k: v[crowded] for k, v in state.arrays.items()}
    extra["x"] = extra["x"] + np.array([0.2, 0.11]) * spacing
    if periodic:
        extra["x"] = sim.physics.domain.wrap(extra["x"])
    extra["ids"] = state.next_id + extra["ids"]
    state.arrays = {k: np.concatenate([v, extra[k]]) for k, v in state.arrays.items()}
    state.next_id = 2 * state.next_id
    state.arrays["v"] = np.stack([state["x"][:, 1], -state["x"][:, 0]], axis=1)
    state.arrays["mass"] = np.where(state["kind"] == FLUID, spacing ** 2, 0.0)
    sim.stepper.views.forget()
    return sim


@pytest.mark.multirank
@pytest.mark.parametrize("periodic", [False, True])
def test_a_riddled_cloud_is_managed_alike_on_one_and_all_ranks(comm, periodic):
    """Each rank decides its own candidates with its peers' near its box only
    (parallel.ordered); the choice, the new particles' ids and every value are the one-rank
    run's, and a second pass too (the pairs of the first pass's fills)."""
    sim, serial = _riddled(comm, periodic), _riddled(MPI.COMM_SELF, periodic)
    for _ in range(2):
        changes, alone = _manage(sim), _manage(serial)
        assert (changes.added, changes.removed) == (alone.added, alone.removed)
        assert_same_state(comm, sim.state, serial.state, names=("x", "v", "p", "mass"),
                          tolerance=1e-12)
        assert sim.state.next_id == serial.state.next_id
    assert changes.added + alone.added > 0  # the second pass has work too


def test_a_rank_decides_with_its_neighbours_only(comm):
    """The peers of a rank are the ranks whose boxes come within the reach of a candidate's
    conflicts (management.peer_distance: 3.9 spacings by default), not every rank: a strip 60
    spacings long cut into a box a rank (20 spacings wide on 3 ranks) gives each box its two
    neighbours at most."""
    from fpm_petsc.effects.management import peer_distance

    strip = 'shape = "box"\nmin = [0.0, 0.0]\nmax = [6.0, 0.5]'
    sim = Simulation(comm, drop_scene(body=strip), quiet=True)
    view = sim.stepper.views.current(sim.state)
    distance = peer_distance(sim.stepper.part("management").thresholds)
    assert 3.88 < distance < 3.89
    peers = view.peers(distance * 0.1)
    assert set(peers) <= {comm.rank - 1, comm.rank + 1} - {-1, comm.size}
    assert comm.allreduce(len(peers)) == 2 * (comm.size - 1)  # the peers name each other


def test_new_particles_get_the_linear_fit_of_their_neighbours(comm):
    velocity = lambda x: np.stack([1.0 + 2.0 * x[:, 0] - x[:, 1], 0.5 * x[:, 1]], axis=1)
    pressure = lambda x: 3.0 - x[:, 0] + 4.0 * x[:, 1]
    sim = _damaged_drop(comm, velocity, pressure)
    first_new = sim.state.next_id
    _manage(sim)
    new = sim.state["ids"] >= first_new
    x = sim.state["x"][new]
    error_v = np.abs(sim.state["v"][new] - velocity(x)).max(initial=0.0)
    error_p = np.abs(sim.state["p"][new] - pressure(x)).max(initial=0.0)
    assert comm.allreduce(error_v, op=MPI.MAX) < 1e-10
    assert comm.allreduce(error_p, op=MPI.MAX) < 1e-10
    assert comm.allreduce(int(new.sum())) >= 1


def test_an_intact_drop_is_left_alone(comm):
    sim = Simulation(comm, drop_scene(), quiet=True)
    x0 = _gather(comm, sim.state, "x")
    changes = _manage(sim)
    assert (changes.added, changes.removed) == (0, 0)
    assert len(_gather(comm, sim.state, "x")) == len(x0)


def test_management_can_be_switched_off(comm, tmp_path):
    scene = drop_scene(extra="[management]\nenabled = false")
    sim = Simulation(comm, scene, output=comm.bcast(str(tmp_path)), quiet=True)
    assert sim.stepper.part("management") is None
    assert "management" not in sim.stepper.stage_names()


def test_management_keeps_the_mass_its_centre_and_the_momentum(comm):
    """A fill takes its mass from its corners in the proportions of its point's barycentric
    coordinates; a merge keeps its pair's mass, centre of mass and momentum. In a linear
    velocity field (where the new particle's fit is exact, as the corners' own interpolation
    is) the pass keeps sum m, sum m x and sum m v to round-off, and only takes kinetic energy
    (a fill sum_c share_c |v_c - v_new|^2 / 2). Equal shares of the corners' masses moved the
    mass's centre by M (q - centroid) and the momentum by M A (q - centroid)."""
    from fpm_petsc.parallel import global_sum

    field = lambda x: np.stack([0.3 + 2.0 * x[:, 0] - x[:, 1], -0.7 + 1.5 * x[:, 0]], axis=1)
    sim = _damaged_drop(comm, velocity=field)

    def totals(state):
        m, x, v = state["mass"], state["x"], state["v"]
        return (global_sum(comm, m.sum()), global_sum(comm, m @ x), global_sum(comm, m @ v),
                global_sum(comm, 0.5 * m @ (v * v).sum(axis=1)))

    before = totals(sim.state)
    changes = _manage(sim)
    assert changes.added >= 1 and changes.removed == 1
    after = totals(sim.state)
    assert after[0] == pytest.approx(before[0], rel=1e-12)
    assert np.abs(after[1] - before[1]).max() < 1e-14
    assert np.abs(after[2] - before[2]).max() < 1e-14
    assert 0 < before[3] - after[3] < 1e-3 * before[3]
    assert global_sum(comm, (sim.state["mass"] <= 0).sum() * 1.0) == 0


def test_a_fills_mass_comes_from_the_corners_that_have_mass():
    """The corners give in the barycentric proportions; a wall corner (no mass) gives nothing
    and the others make up its part; a light corner gives at most MAX_GIVEN of its own."""
    from fpm_petsc.effects.management import FILL_SHARE, MAX_GIVEN, Hole, _mass_shares

    index = {10: 0, 11: 1, 12: 2}
    fill = Hole(point=None, gap=None, corners=(10, 11, 12), weights=np.array([0.2, 0.3, 0.5]))
    shares = _mass_shares(fill, np.array([1.0, 1.0, 1.0]), index)
    assert np.allclose(shares, FILL_SHARE * 3 * np.array([0.2, 0.3, 0.5]))
    shares = _mass_shares(fill, np.array([0.0, 1.0, 1.0]), index)  # a wall corner
    assert shares[0] == 0 and np.allclose(shares[1:], FILL_SHARE * 2 * np.array([0.375, 0.625]))
    light = np.array([1.0, 1.0, 0.4])
    shares = _mass_shares(fill, light, index)
    assert shares[2] == MAX_GIVEN * 0.4 and np.allclose(shares[:2], FILL_SHARE * 2.4 *
                                                          np.array([0.2, 0.3]))
    assert (_mass_shares(fill, np.zeros(3), index) == 0).all()  # no mass, none to give


def test_fills_beside_the_walls_take_mass(comm):
    """The paper's dam break over its first 20 steps (fills from the first pass on, some with a
    wall corner): every fluid particle keeps a mass above 5% of the median (the lightest are the
    tank's corner particles, a quarter cell: 0.24 of it). A rule that let a massless corner cap
    the whole share gave new particles beside the walls no mass from the first pass on."""
    from fpm_petsc.scene import load

    sim = Simulation(comm, load(os.path.join(CASES, "dam_break.toml")), quiet=True)
    first_new = sim.state.next_id
    for _ in range(20):
        sim.stepper.step(sim.state, sim.time_step())
    fluid = sim.state["kind"] == FLUID
    mass = np.concatenate(comm.allgather(sim.state["mass"][fluid]))
    assert sim.state.next_id - first_new > 10  # fills happened
    assert mass.min() > 0.05 * np.median(mass)


def _view_of_a_drop_with_a_hole(comm):
    sim = Simulation(comm, drop_scene(layout="random"), quiet=True)
    state = sim.state
    keep = np.linalg.norm(state["x"] - HOLE_CENTRE, axis=1) > HOLE
    state.arrays = {k: v[keep] for k, v in state.arrays.items()}
    sim.stepper.views.forget()
    return sim.stepper.views.current(state), sim.physics.spacing


def _every_triangle(view):
    """Qhull's triangulation of every local particle (moved as the view's triangles are)."""
    from fpm_petsc.view import _delaunay

    return np.sort(_delaunay(view._moved()), axis=1)


@pytest.mark.parametrize("spacings", [0.6, 0.8, 1.0])
def test_the_large_triangles_are_those_of_the_whole_triangulation(comm, spacings):
    """LocalView.large_triangles (the rims of empty discs triangulated alone) gives the
    triangles of the Delaunay triangulation of every local particle whose circumradius exceeds
    LARGE r, on a random drop with a hole, on every rank."""
    from fpm_petsc.view import LARGE, circumcircles

    view, _ = _view_of_a_drop_with_a_hole(comm)
    radius = spacings * 0.1
    every = _every_triangle(view)
    _, circumradius = circumcircles(view._moved()[every])
    expected = every[circumradius > LARGE * radius]
    found = view.large_triangles(radius)
    assert {tuple(sorted(t)) for t in found.tolist()} == \
        {tuple(sorted(t)) for t in expected.tolist()}
    assert comm.allreduce(len(expected)) > 0


@pytest.mark.parametrize("spacings", [0.6, 0.8])
def test_the_triangles_are_those_of_the_whole_triangulation(comm, spacings):
    """LocalView.triangles (the stars of the particles for circumradii up to r, the cells
    reaching farther triangulated alone) gives the triangles of Qhull's triangulation of every
    local particle that have an owned corner, each once, on a random drop with a hole whose
    triangles have circumradii on both sides of r, on every rank."""
    from fpm_petsc.view import circumcircles

    view, spacing = _view_of_a_drop_with_a_hole(comm)
    radius = spacings * spacing
    every = _every_triangle(view)
    expected = every[(every < view.n_owned).any(axis=1)]
    found = view.triangles(radius)
    assert len({tuple(t) for t in found.tolist()}) == len(found)
    assert {tuple(t) for t in found.tolist()} == {tuple(t) for t in expected.tolist()}
    circumradius = circumcircles(view._moved()[expected])[1]
    assert comm.allreduce(int((circumradius > radius).sum())) > 0
    assert comm.allreduce(int((circumradius <= radius).sum())) > 0


@pytest.mark.parametrize("periodic", [False, True])
def test_the_fills_chosen_are_the_sequential_choice(comm, periodic):
    """_choose_fills (candidate pairs found once by a tree) chooses exactly what the plain rule
    does: in order of gap, each candidate unless one chosen before lies within the separation
    (nearest images in a periodic box) or a corner merges now."""
    from fpm_petsc.domain import Domain
    from fpm_petsc.effects.management import Hole, _choose_fills

    rng = np.random.default_rng(8 + comm.rank)
    domain = Domain(periodic=(True, True), lo=(0.0, 0.0), hi=(1.0, 1.0)) if periodic else None
    mine = [Hole(rng.uniform(0, 1, 2), float(rng.choice([0.5, 0.6, 0.7])),
                 tuple(int(i) for i in sorted(rng.choice(500, 3, replace=False))),
                 np.full(3, 1 / 3)) for _ in range(150)]
    merging = {7, 8, 9, 100}
    others = [q for q in range(comm.size) if q != comm.rank]  # the points lie anywhere
    every_one = {q: np.arange(len(mine)) for q in others}
    chosen, added = _choose_fills(comm, others, mine, every_one, 0.08, 0.75, merging, domain)
    every = sorted(((g, k, p, r) for r, part in enumerate(comm.allgather(mine))
                    for p, g, k, _ in part), key=lambda c: (-round(c[0], 12), c[1]))
    expected = []
    for gap, key, point, rank in every:
        if set(key) & merging:
            continue
        d = np.array([point - e[0] for e in expected]).reshape(-1, 2)
        d = domain.nearest_image(d) if periodic else d
        if (np.hypot(d[:, 0], d[:, 1]) >= 0.08).all():
            expected.append((point, gap, key, rank, len(expected)))
    # every rank knows every fill here; a fill's place among all (its id) only where it is own
    got = {(c.rank, c.hole.corners): (tuple(c.hole.point), c.hole.gap, c.order) for c in chosen}
    want = {(e[3], e[2]): (tuple(e[0]), e[1], e[4] if e[3] == comm.rank else -1)
            for e in expected}
    same = got == want and len(chosen) == added
    assert comm.allreduce(same, op=MPI.LAND) and 10 < len(chosen) < 150 * comm.size
