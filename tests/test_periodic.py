"""Periodic boundaries: the ghost layer holds exactly the periodic images within h, on any
number of ranks; the WLS operators work across the seam; a particle crossing a side keeps its
id and is owned once; a uniform flow stays uniform; management fills a hole on the seam and
merges a pair across it; the pressure of a box without Dirichlet rows is pinned (mean zero) by
both solvers; a short Taylor-Green run agrees per id on one and on all ranks."""
import dataclasses
import os

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.diagnostics import _offsets_from_centre, _periodic_sums
from fpm_petsc.domain import Domain
from fpm_petsc.geometry import FLUID
from fpm_petsc.kernels import reference
from fpm_petsc.manufactured import Cloud
from fpm_petsc.neighbours import find_neighbours
from fpm_petsc.parallel import RCB, Halo, global_count, global_max, global_sum, migrate
from fpm_petsc.pressure import PoissonSystem, make_solver
from fpm_petsc.scene import load, parse
from fpm_petsc.seeding import hashed_uniform, index_share
from fpm_petsc.simulation import Simulation
from fpm_petsc.wls import INTERIOR, derivative_stencils, poisson_rows

from clouds import distributed_random_cloud, random_points
from compare import assert_same_per_id, assert_same_state

pytestmark = pytest.mark.parallel

UNIT = dict(lo=(0.0, 0.0), hi=(1.0, 1.0))
HOLE = np.array([0.0, 0.025])  # on the x side: takes out (0.025, 0.025) and (0.975, 0.025)
CASES = os.path.join(os.path.dirname(__file__), "..", "cases")
BOX = """
[scene]
name = "periodic_box"
dimension = 2
end_time = 1.0
[domain]
periodic = ["x", "y"]
min = [0.0, 0.0]
max = [1.0, 1.0]
[fluid]
viscosity = 0.01
[particles]
spacing = 0.05
smoothing_length = 0.155
layout = "lattice"
[[body]]
shape = "box"
min = [0.0, 0.0]
max = [1.0, 1.0]
velocity = [{u}, {v}]
[time]
max_dt = 0.05
"""


def _sorted_rows(ids, x):
    """(id, x, y) rows in lexicographic order."""
    rows = np.column_stack([ids.astype(np.float64), x])
    return rows[np.lexsort(rows.T[::-1])]


@pytest.mark.parametrize("axes", [(True, False), (False, True), (True, True)], ids=str)
def test_periodic_ghosts_are_exactly_the_images_within_h(comm, axes):
    n, h = 1500, 0.07
    domain = Domain(periodic=axes, **UNIT)
    cloud, rcb = distributed_random_cloud(comm, n)
    halo = Halo.build(comm, rcb, cloud.x, cloud.ids, h, domain=domain)
    # The test (not the program) knows the whole cloud: every image x_j + s within h of an
    # owned particle, but an owned particle itself (s = 0).
    everything = random_points(n, 3)
    expected_ids, expected_x = [], []
    for s in domain.shifts():
        candidates = np.arange(n) if s.any() else np.setdiff1d(np.arange(n), cloud.ids)
        ptr, _ = reference.neighbours_of(cloud.x, everything[candidates] + s, h)
        near = candidates[np.diff(ptr) > 0]
        expected_ids.append(near)
        expected_x.append(everything[near] + s)
    expected = _sorted_rows(np.concatenate(expected_ids), np.concatenate(expected_x))
    ok = np.array_equal(_sorted_rows(halo.ghost_ids, halo.ghost_x), expected)
    ok &= np.array_equal(halo.exchange(cloud.ids * 10), halo.ghost_ids * 10)
    owner_global = migrate(comm, halo.ghost_rank, {"g": halo.ghost_global, "i": halo.ghost_index})
    ok &= np.array_equal(owner_global["g"] - halo.offset, owner_global["i"])
    assert comm.allreduce(bool(ok), op=MPI.LAND)
    images = ~np.all(np.isclose(halo.ghost_x, everything[halo.ghost_ids]), axis=1)
    assert global_count(comm, images) > 0
    if comm.size == 1:  # a single rank's images are its own particles
        assert images.all() and (halo.ghost_rank == 0).all()
    halo.destroy()


def _periodic_cloud(comm, n, h, domain):
    cloud, rcb = distributed_random_cloud(comm, n)
    halo = Halo.build(comm, rcb, cloud.x, cloud.ids, h, domain=domain)
    x_local = np.concatenate([cloud.x, halo.ghost_x])
    return cloud, halo, x_local, find_neighbours(x_local, len(cloud.x), h)


def test_wls_operators_work_across_the_seam(comm):
    """Exact for a field quadratic around each row (the quadratic of the images' shifted
    positions), and for a periodic field (values through the halo) as accurate on the rows
    beside the seam as in the bulk."""
    h = 0.08
    domain = Domain(periodic=(True, True), **UNIT)
    cloud, halo, x_local, nbrs = _periodic_cloud(comm, 2000, h, domain)
    ops = derivative_stencils(x_local, nbrs, h, ids=cloud.ids)
    q = lambda x: 1 + 2 * x[:, 0] - 3 * x[:, 1] + 0.7 * x[:, 0] ** 2 - 1.3 * x[:, 0] * x[:, 1] \
        + 2.1 * x[:, 1] ** 2
    x = cloud.x
    gradient = np.stack([2 + 1.4 * x[:, 0] - 1.3 * x[:, 1], -3 - 1.3 * x[:, 0] + 4.2 * x[:, 1]], 1)
    assert global_max(comm, np.abs(ops.grad(q(x_local)) - gradient), empty=0.0) < 1e-10
    assert global_max(comm, np.abs(ops.lap(q(x_local)) - 5.6), empty=0.0) < 1e-10
    seam = nbrs.count_marked(np.arange(len(x_local)) >= len(x)) > 0  # beside an image...
    seam &= (np.minimum(x, 1 - x) < h).any(axis=1)  # ... across a side
    assert global_count(comm, seam) > 0
    k = 2 * np.pi
    f = np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])
    exact = np.stack([k * np.cos(k * x[:, 0]) * np.cos(k * x[:, 1]),
                      -k * np.sin(k * x[:, 0]) * np.sin(k * x[:, 1])], axis=1)
    error = np.abs(ops.grad(halo.extend(f)) - exact).max(axis=1)
    seam_error = global_max(comm, error[seam], empty=0.0)
    bulk_error = global_max(comm, error[~seam], empty=0.0)
    assert seam_error <= 1.5 * bulk_error and bulk_error < 0.05 * k
    halo.destroy()


def _box_scene(u, v, **changes):
    scene = parse(BOX.format(u=u, v=v), "periodic_box.toml")
    return dataclasses.replace(scene, **changes) if changes else scene


def test_a_uniform_flow_crosses_the_seams_and_stays_uniform(comm, tmp_path):
    """Every particle keeps its id and is owned once, the velocity stays uniform to round-off,
    the pressure zero, and each particle is where the flow carried it, wrapped into the box."""
    velocity = np.array([0.7, 0.3])
    sim = Simulation(comm, _box_scene(*velocity), output=comm.bcast(str(tmp_path)), quiet=True)
    assert "periodic" in sim.effects and "free_surface" not in sim.effects
    summary = sim.run()
    state = sim.state
    assert summary["end"] == "completed" and summary["particles"]["fluid"] == 400
    assert summary["particles"]["added"] == summary["particles"]["removed"] == 0
    index = np.stack([state["ids"] % 20, state["ids"] // 20], axis=1)
    carried = Domain(periodic=(True, True), **UNIT).nearest_image(
        state["x"] - (0.05 * (index + 0.5) + velocity * state.time))
    assert global_max(comm, np.abs(carried), empty=0.0) < 1e-12
    assert comm.allreduce(bool(((state["x"] >= 0) & (state["x"] < 1)).all()), op=MPI.LAND)
    assert global_max(comm, np.abs(state["v"] - velocity), empty=0.0) < 1e-12
    assert global_max(comm, np.abs(state["p"]), empty=0.0) < 1e-12
    ids = migrate(comm, state["ids"] % comm.size, {"ids": state["ids"]})["ids"]
    assert comm.allreduce(np.array_equal(np.sort(ids), np.arange(comm.rank, 400, comm.size)),
                          op=MPI.LAND)
    assert state.time == pytest.approx(1.0) and summary["steps"] > 10


def _seam_damaged_box(comm):
    """The periodic lattice box (spacing 0.05) with a hole on its x side (the 2 particles within
    0.03 of HOLE, one on each side of the seam) and a particle 0.24 spacings from
    another across the x side: lattice particle 200 (at (0.025, 0.525)) moved to x = 0.004, a
    new one at (0.992, 0.525)."""
    sim = Simulation(comm, _box_scene(0.0, 0.0), quiet=True)
    state = sim.state
    domain = sim.physics.domain
    keep = np.linalg.norm(domain.nearest_image(state["x"] - HOLE), axis=1) > 0.03
    state.keep(keep)
    state.arrays["x"][state["ids"] == 200, 0] = 0.004
    if comm.rank == 0:
        state.append({"x": np.array([[0.992, 0.525]]), "v": np.zeros((1, 2)), "p": np.zeros(1),
                      "kind": np.array([FLUID], dtype=state["kind"].dtype),
                      "normal": np.zeros((1, 2)), "ids": np.array([state.next_id]),
                      "free_surface": np.zeros(1, dtype=bool), "curvature": np.zeros(1),
                      "mass": np.array([0.05 ** 2])})
    state.next_id += 1
    return sim


def _manage(sim):
    view = sim.stepper.geometry(sim.state, stencils=False)[0]
    changes = sim.stepper.part("management").apply(sim.state, view)
    view.destroy()
    return changes


def test_management_fills_a_hole_on_the_seam_and_merges_across_it(comm):
    sim = _seam_damaged_box(comm)
    first_new = sim.state.next_id
    changes = _manage(sim)
    state, domain = sim.state, sim.physics.domain
    assert changes.removed == 1 and changes.added >= 1
    new = state["ids"] >= first_new
    assert global_count(comm, new) == changes.added
    where = np.linalg.norm(domain.nearest_image(state["x"][new] - HOLE), axis=1)
    assert global_max(comm, where, empty=0.0) < 0.06  # only in the hole
    assert comm.allreduce(bool(((state["x"] >= 0) & (state["x"] < 1)).all()), op=MPI.LAND)
    merged = np.isclose(state["x"], [0.998, 0.525], rtol=0, atol=1e-12).all(axis=1)
    assert global_count(comm, merged & (state["ids"] == 200)) == 1
    assert global_count(comm, state["ids"] == first_new - 1) == 0  # the partner is gone


@pytest.mark.multirank
def test_one_and_all_ranks_manage_the_seam_alike(comm):
    sim, serial = _seam_damaged_box(comm), _seam_damaged_box(MPI.COMM_SELF)
    _manage(sim)
    _manage(serial)
    assert_same_state(comm, sim.state, serial.state, names=("x", "v", "p"), tolerance=1e-12)


def _periodic_poisson(comm, n_side, jitter=0.3, seed=5):
    """Lap p = f in the periodic unit square without any Dirichlet row, p = sin(2 pi x)
    cos(4 pi y) (mean zero), on a jittered n_side^2 lattice at the cells' middles."""
    k = index_share(n_side * n_side, comm.rank, comm.size)
    dx = 1.0 / n_side
    shift = jitter * dx * (2 * np.stack([hashed_uniform(seed, k, a) for a in (0, 1)], 1) - 1)
    x = dx * (np.stack([k % n_side, k // n_side], axis=1) + 0.5) + shift
    rcb = RCB.build(comm, x)
    moved = migrate(comm, rcb.owner(x), {"x": x, "ids": k})
    cloud = Cloud(x=moved["x"], ids=moved["ids"], kind=np.full(len(moved["ids"]), INTERIOR,
                                                                 np.int8),
                  normal=np.zeros_like(moved["x"]))
    h = 3.1 * dx
    halo = Halo.build(comm, rcb, cloud.x, cloud.ids, h, domain=Domain(periodic=(True, True),
                                                                       **UNIT))
    x_local = np.concatenate([cloud.x, halo.ghost_x])
    nbrs = find_neighbours(x_local, len(cloud.x), h)
    rows = poisson_rows(x_local, nbrs, h, cloud.kind, cloud.normal)
    exact = np.sin(2 * np.pi * cloud.x[:, 0]) * np.cos(4 * np.pi * cloud.x[:, 1])
    f = -20 * np.pi ** 2 * exact
    system = PoissonSystem(coupling=rows.coupling, rhs=rows.rhs(f, 0.0, 0.0), halo=halo,
                           floating=np.ones(len(cloud.ids), dtype=bool))
    return cloud, system, exact


SOLVERS = {"krylov": {}, "jacobi": dict(sweep="jacobi"),
           "sor": dict(sweep="gauss-seidel", relaxation=1.5)}


def _pinned_solve(system, solver, rtol=1e-11):
    name = "krylov" if solver == "krylov" else "local"
    s = make_solver(name, system.halo.comm, rtol=rtol, max_iterations=200000, **SOLVERS[solver])
    return s.solve(system, np.zeros(system.n_owned))


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_a_box_without_dirichlet_rows_is_pinned_to_mean_zero(comm, solver):
    """Both solvers converge to P (I - C) p = P d with mean-zero p (the right side is
    inconsistent by c 1 on a jittered cloud, so the residual of (I - C) p = d itself stays
    at c); the error against the exact pressure falls at second order."""
    errors = []
    for n_side in (20, 28, 40):
        cloud, system, exact = _periodic_poisson(comm, n_side)
        p, info = _pinned_solve(system, solver)
        assert info.converged and info.residual <= 1e-11
        assert abs(global_sum(comm, p.sum())) <= 1e-12 * n_side ** 2
        r = system.rhs - system.apply(p)
        c = global_sum(comm, r.sum()) / n_side ** 2
        assert global_max(comm, np.abs(r - c), empty=0.0) <= 1e-10 * system.rhs_norm()
        assert abs(c) * n_side >= 1e-6 * system.rhs_norm()  # inconsistent beyond the tolerance
        error = global_max(comm, np.abs(p - exact), empty=0.0)
        errors.append(error)
        system.halo.destroy()
    order = np.polyfit(np.log([20, 28, 40]), np.log(errors), 1)[0]
    assert -order >= 1.8, errors


def test_both_solvers_pin_the_same_pressure(comm):
    _, system, _ = _periodic_poisson(comm, 28)
    p = {solver: _pinned_solve(system, solver, rtol=1e-10)[0] for solver in SOLVERS}
    scale = global_max(comm, np.abs(p["krylov"]))
    for solver in ("jacobi", "sor"):
        assert global_max(comm, np.abs(p[solver] - p["krylov"]), empty=0.0) <= 1e-7 * scale
    system.halo.destroy()


@pytest.mark.multirank
def test_the_pinned_pressure_is_the_same_on_one_and_all_ranks(comm):
    cloud, system, _ = _periodic_poisson(comm, 28)
    serial_cloud, serial, _ = _periodic_poisson(MPI.COMM_SELF, 28)
    p, _ = _pinned_solve(system, "krylov")
    reference_p, _ = _pinned_solve(serial, "krylov")
    assert_same_per_id(comm, cloud.ids, {"p": p}, serial_cloud.ids, {"p": reference_p}, 1e-9)


def test_the_centre_of_a_body_across_a_seam_is_its_own(comm):
    """A symmetric disk of points around (0.02, 0.97), wrapped into the periodic box: the
    offsets from the circular mean are the disk's own offsets from its centre."""
    g = np.stack(np.meshgrid(np.arange(-10, 11), np.arange(-10, 11)), -1).reshape(-1, 2) * 0.01
    g = g[np.linalg.norm(g, axis=1) <= 0.1]
    mine = index_share(len(g), comm.rank, comm.size)
    domain = Domain(periodic=(True, True), **UNIT)
    x = domain.wrap(g[mine] + [0.02, 0.97])
    offsets = _centre_offsets(comm, x, len(g), domain)
    assert global_max(comm, np.abs(offsets - g[mine]), empty=0.0) < 1e-12
    plain = _centre_offsets(comm, g[mine] + [0.5, 0.5], len(g), None)
    assert global_max(comm, np.abs(plain - g[mine]), empty=0.0) < 1e-12


def _centre_offsets(comm, x, n, domain):
    """The offsets of unit masses x (n over all ranks) from their centre, as measure() takes
    them: the sums over all ranks, then each rank's offsets."""
    mass = np.ones(len(x))
    sums = global_sum(comm, np.concatenate([mass @ x if len(x) else np.zeros(2),
                                            _periodic_sums(x, mass, domain)]))
    return _offsets_from_centre(x, sums[:2] / n, sums[2:], domain)


@pytest.mark.multirank
def test_a_short_taylor_green_run_agrees_on_one_and_all_ranks(comm):
    scene = load(os.path.join(CASES, "taylor_green.toml"))
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-12))
    runs = [Simulation(c, scene, quiet=True) for c in (comm, MPI.COMM_SELF)]
    for _ in range(10):
        dts = [sim.time_step() for sim in runs]
        assert dts[0] == pytest.approx(dts[1], rel=1e-12)
        for sim in runs:
            sim.stepper.step(sim.state, dts[0])
    assert_same_state(comm, runs[0].state, runs[1].state, tolerance=1e-8)


CHANNEL = """
[scene]
name = "periodic_channel"
dimension = 2
end_time = 0.5
[domain]
periodic = ["x"]
min = [0.0, 0.0]
max = [1.0, 1.0]
[fluid]
viscosity = 0.1
gravity = [1.0, 0.0]
[particles]
spacing = 0.05
smoothing_length = 0.155
layout = "lattice"
[[body]]
shape = "box"
min = [0.0, 0.0]
max = [1.0, 1.0]
[[wall]]
polyline = [[0.0, 0.0], [1.0, 0.0]]
[[wall]]
polyline = [[1.0, 1.0], [0.0, 1.0]]
[time]
max_dt = 0.01
"""


def test_a_channel_periodic_along_its_walls_starts_like_poiseuille_flow(comm, tmp_path):
    """Walls across the seam, Neumann rows and no Dirichlet row (the pressure pinned), driven
    by gravity along the channel: at t = 0.5 the velocity is the start-up series of plane
    Poiseuille flow, u = g y (H - y) / (2 nu) - sum over odd n of 4 g H^2 / (nu pi^3 n^3)
    sin(n pi y / H) exp(-n^2 pi^2 nu t / H^2), within 0.5% of its peak (0.15% measured)."""
    sim = Simulation(comm, parse(CHANNEL, "channel.toml"), output=comm.bcast(str(tmp_path)),
                     quiet=True)
    assert sim.effects == ["walls", "periodic", "viscosity", "gravity"]
    summary = sim.run()
    assert summary["end"] == "completed"
    fluid = sim.state["kind"] == FLUID
    y, v = sim.state["x"][fluid, 1], sim.state["v"][fluid]
    n = np.arange(1, 400, 2)[:, None]
    u = 5 * y * (1 - y) - (40 / (np.pi ** 3 * n ** 3) * np.sin(n * np.pi * y)
                           * np.exp(-0.1 * n ** 2 * np.pi ** 2 * sim.state.time)).sum(axis=0)
    peak = global_max(comm, u, empty=0.0)
    assert global_max(comm, np.abs(v[:, 0] - u), empty=0.0) <= 5e-3 * peak
    assert global_max(comm, np.abs(v[:, 1]), empty=0.0) <= 1e-4 * peak
    assert global_count(comm, fluid) == 380
