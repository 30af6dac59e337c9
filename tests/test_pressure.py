"""The WLS pressure rows and both solvers on manufactured problems."""
import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from fpm_petsc.manufactured import RCB, poisson_case
from fpm_petsc.parallel import global_max, global_sum
from fpm_petsc.pressure import make_solver
from fpm_petsc.pressure.krylov import REUSE_MARGIN

from compare import assert_same_per_id

pytestmark = pytest.mark.parallel

RESOLUTIONS = {"square": (17, 25, 33), "disk": (21, 31, 41)}


# The solvers by name: "sor" is the local iteration with over-relaxed Gauss-Seidel sweeps.
VARIANTS = {"krylov": ("krylov", {}), "local": ("local", {}),
            "sor": ("local", dict(sweep="gauss-seidel", relaxation=1.5))}


def _solve(case, solver, rtol=1e-11, p0=None, **settings):
    comm = case.system.halo.comm
    solver, variant = VARIANTS[solver]
    s = make_solver(solver, comm, rtol=rtol, max_iterations=200000, **variant, **settings)
    p0 = np.zeros(case.system.n_owned) if p0 is None else p0
    p, info = s.solve(case.system, p0)
    return p, info


@pytest.mark.parametrize("shape", ["square", "disk"])
@pytest.mark.parametrize("solver", ["krylov", "local", "sor"])
def test_poisson_error_falls_with_second_order(comm, shape, solver):
    errors, spacings = [], []
    for n_side in RESOLUTIONS[shape]:
        case = poisson_case(comm, shape, n_side)
        p, info = _solve(case, solver)
        assert info.converged and info.residual <= 1e-11
        errors.append(case.errors(p)[1])
        spacings.append(1.0 / (n_side - 1))
    order = np.polyfit(np.log(spacings), np.log(errors), 1)[0]
    assert order >= 1.8, (errors, order)
    assert all(np.diff(np.log(errors)) / np.diff(np.log(spacings)) >= 1.6)


@pytest.mark.parametrize("shape", ["square", "disk"])
@pytest.mark.parametrize("local", ["local", "sor"])
def test_local_iteration_and_krylov_agree(comm, shape, local):
    case = poisson_case(comm, shape, 25)
    p_local, _ = _solve(case, local, rtol=1e-10)
    p_krylov, _ = _solve(case, "krylov", rtol=1e-10)
    # Both meet ||d - (I - C) p|| <= 1e-10 ||d||, so their difference does in the same measure;
    # pointwise it is 1e-8 (the matrix's conditioning), far below the discretisation error.
    system = case.system
    difference = system.apply(p_local - p_krylov)
    assert np.sqrt(global_sum(comm, difference @ difference)) <= 2e-10 * system.rhs_norm()
    scale = global_max(comm, np.abs(p_krylov))
    assert global_max(comm, np.abs(p_local - p_krylov), empty=0.0) <= 1e-7 * scale
    assert global_max(comm, np.abs(p_local - p_krylov), empty=0.0) <= 1e-3 * case.errors(p_krylov)[0]


@pytest.mark.multirank
@pytest.mark.parametrize("solver", ["krylov", "local", "sor"])
def test_same_pressure_per_id_on_one_and_all_ranks(comm, solver):
    rtol = 1e-13 if solver == "krylov" else 1e-12
    case = poisson_case(comm, "disk", 25)
    p, _ = _solve(case, solver, rtol=rtol)
    serial = poisson_case(MPI.COMM_SELF, "disk", 25)
    p_serial, _ = _solve(serial, solver, rtol=rtol)
    assert_same_per_id(comm, case.cloud.ids, {"p": p}, serial.cloud.ids, {"p": p_serial}, 1e-9)


@pytest.mark.parametrize("solver", ["krylov", "local", "sor"])
def test_warm_start_from_the_solution_needs_no_iteration(comm, solver):
    case = poisson_case(comm, "square", 21)
    p, _ = _solve(case, solver, rtol=1e-12)
    p_again, info = _solve(case, solver, rtol=1e-9, p0=p)
    assert info.iterations == 0 and info.converged
    assert global_max(comm, np.abs(p_again - p), empty=0.0) == 0.0


def test_paper_stopping_test_reports_the_true_residual(comm):
    case = poisson_case(comm, "square", 33)
    p, info = _solve(case, "local", rtol=1e-6, stopping="paper")
    assert info.converged and info.change <= 1e-6
    assert info.residual == pytest.approx(case.system.relative_residual(p), rel=1e-12)
    # The paper's test stops long before the residual test at the same tolerance.
    _, strict = _solve(case, "local", rtol=1e-6, stopping="residual")
    assert strict.iterations > info.iterations and info.residual > 1e-6


def test_over_relaxed_gauss_seidel_sweeps_need_far_fewer_sweeps(comm):
    case = poisson_case(comm, "square", 33)
    _, jacobi = _solve(case, "local", rtol=1e-8)
    _, sor = _solve(case, "sor", rtol=1e-8)
    assert jacobi.converged and sor.converged and sor.residual <= 1e-8
    assert sor.iterations < jacobi.iterations / 3


def test_paper_stopping_test_with_gauss_seidel_sweeps(comm):
    case = poisson_case(comm, "square", 33)
    p, info = _solve(case, "sor", rtol=1e-6, stopping="paper")
    assert info.converged and info.change <= 1e-6
    assert info.residual == pytest.approx(case.system.relative_residual(p), rel=1e-12)


@pytest.mark.parametrize("sweep, relaxation", [("jacobi", 1.2), ("gauss-seidel", 2.0),
                                               ("gauss-seidel", 0.0), ("sideways", 1.0)])
def test_bad_sweep_settings_are_refused(comm, sweep, relaxation):
    with pytest.raises(ValueError, match="sweep|relaxation"):
        make_solver("local", comm, sweep=sweep, relaxation=relaxation)


def test_local_iteration_stops_at_its_time_budget(comm):
    case = poisson_case(comm, "square", 33)
    _, info = _solve(case, "local", rtol=1e-14, time_budget=0.05)
    assert info.reason == "time_budget" and not info.converged and info.residual > 1e-14


def test_krylov_takes_its_method_from_the_options_database(comm):
    options = PETSc.Options()
    options["fpm_pressure_ksp_type"] = "bcgs"
    try:
        case = poisson_case(comm, "square", 21)
        solver = make_solver("krylov", comm, rtol=1e-10)
        p, info = solver.solve(case.system, np.zeros(case.system.n_owned))
        assert solver.ksp.getType() == "bcgs" and solver.pc.getType() == "hypre"
        assert info.converged and info.residual <= 1e-10
    finally:
        options.delValue("fpm_pressure_ksp_type")


def test_solvers_work_with_a_rank_that_owns_nothing(comm):
    # Rank 0 owns all of [x < 10], i.e. everything; the other ranks own empty boxes.
    size = comm.size
    if size == 1:
        rcb = RCB(dim=2, lo=np.zeros(1, np.int64), hi=np.ones(1, np.int64),
                  axis=np.zeros(1, np.int64), cut=np.zeros(1), left=-np.ones(1, np.int64),
                  right=-np.ones(1, np.int64))
    else:
        rcb = RCB(dim=2, lo=np.array([0, 0, 1]), hi=np.array([size, 1, size]),
                  axis=np.zeros(3, np.int64), cut=np.array([10.0, 0, 0]),
                  left=np.array([1, -1, -1]), right=np.array([2, -1, -1]))
    case = poisson_case(comm, "square", 21, decomposition=rcb)
    assert (case.system.n_owned == 0) == (comm.rank > 0)
    balanced = poisson_case(comm, "square", 21)
    for solver in ("krylov", "local"):
        p, info = _solve(case, solver, rtol=1e-12)
        q, _ = _solve(balanced, solver, rtol=1e-12)
        assert info.converged
        assert case.errors(p)[0] == pytest.approx(balanced.errors(q)[0], rel=1e-6)


def _other_cut(comm, shape, n_side):
    """An RCB of the cloud that cuts across the other axis than the usual one: particles change
    ranks and rows between the two."""
    import dataclasses

    from fpm_petsc.manufactured import distributed_cloud

    cloud, rcb = distributed_cloud(comm, shape, n_side)
    turned = RCB.build(comm, cloud.x[:, ::-1])
    return dataclasses.replace(turned, axis=1 - turned.axis)


def _as_the_same_particles(comm, first, other):
    """`other` (a cloud of as many particles) with its ids that `first` lacks relabelled to
    `first`'s ids that it lacks (in order): the kept preconditioner sees the same particles,
    moved (the random clouds of other seeds keep a few particles the first has not, and a new
    particle makes it set up again at once)."""
    ids_first = np.concatenate(comm.allgather(first.system.halo.owned_ids))
    ids_other = np.concatenate(comm.allgather(other.system.halo.owned_ids))
    assert len(ids_first) == len(ids_other)
    new, gone = np.setdiff1d(ids_other, ids_first), np.setdiff1d(ids_first, ids_other)
    owned = np.array(other.system.halo.owned_ids)
    relabel = np.isin(owned, new)
    owned[relabel] = gone[np.searchsorted(new, owned[relabel])]
    other.system.halo.owned_ids = owned
    return other


def test_kept_preconditioner_follows_the_particles(comm):
    # The next step's system: the particles moved a little (another jitter) and, on several
    # ranks, to other ranks and rows; the kept preconditioner finds their rows by id.
    first = poisson_case(comm, "disk", 41, jitter=0.25)
    moved = poisson_case(comm, "disk", 41, jitter=0.23, decomposition=_other_cut(comm, "disk", 41))
    solver = make_solver("krylov", comm, rtol=1e-11)
    solver.solve(first.system, np.zeros(first.system.n_owned))
    p, info = solver.solve(moved.system, np.zeros(moved.system.n_owned))
    p_fresh, fresh = _solve(moved, "krylov")
    assert solver.setups == 1 and info.converged and info.residual <= 1e-11
    assert info.iterations <= fresh.iterations + 1  # as good as a new one
    scale = global_max(comm, np.abs(p_fresh))
    assert global_max(comm, np.abs(p - p_fresh), empty=0.0) <= 1e-8 * scale


@pytest.mark.parametrize("pinned", [False, True])
def test_released_between_solves_the_same_pressure_and_no_matrix_held(comm, pinned):
    # release() after each solve (as a step does) frees the step's matrix and its arrays; the
    # kept preconditioner, on hypre's own copy of the first matrix, gives the next solve the
    # same pressure to the bit as a solver that kept everything.
    import dataclasses
    import weakref

    def cases():
        first = poisson_case(comm, "disk", 41, jitter=0.25)
        moved = poisson_case(comm, "disk", 41, jitter=0.23,
                             decomposition=_other_cut(comm, "disk", 41))
        if pinned:  # the pinned system's path: the shell operator, its own PC matrix
            for case in (first, moved):
                case.system = dataclasses.replace(
                    case.system, floating=np.ones(case.system.n_owned, dtype=bool))
        return first, moved

    results = []
    for release in (False, True):
        first, moved = cases()
        solver = make_solver("krylov", comm, rtol=1e-11)
        solver.solve(first.system, np.zeros(first.system.n_owned))
        if release:
            arrays = weakref.ref(solver._matrix.getAttr("__csr__")[2]) if comm.size == 1 else None
            solver.release()
            assert solver._matrix is None and (arrays is None or arrays() is None)
        p, info = solver.solve(moved.system, np.zeros(moved.system.n_owned))
        assert solver.setups == 1 and info.converged
        results.append((p, info.iterations))
    assert results[0][1] == results[1][1] and np.array_equal(results[0][0], results[1][0])


def test_a_new_preconditioner_once_the_iterations_grow(comm):
    # Another random cloud (other jitters) of the same particles: the kept preconditioner still
    # converges to the same pressure, but with more than REUSE_MARGIN more iterations; the
    # next solve (of another size) sets up a new one.
    first = poisson_case(comm, "disk", 41, seed=1)
    other = _as_the_same_particles(comm, first, poisson_case(comm, "disk", 41, seed=2))
    solver = make_solver("krylov", comm, rtol=1e-11)
    _, info_first = solver.solve(first.system, np.zeros(first.system.n_owned))
    p, info = solver.solve(other.system, np.zeros(other.system.n_owned))
    p_fresh, fresh = _solve(other, "krylov")
    assert solver.setups == 1 and info.converged
    assert info.iterations > info_first.iterations + REUSE_MARGIN
    assert global_max(comm, np.abs(p - p_fresh), empty=0.0) <= 1e-8 * global_max(comm, np.abs(p))
    smaller = poisson_case(comm, "disk", 35)  # fewer particles: a set-up of another size
    _, again = solver.solve(smaller.system, np.zeros(smaller.system.n_owned))
    _, fresh_smaller = _solve(smaller, "krylov")
    assert solver.setups == 2 and again.iterations == fresh_smaller.iterations


def test_a_solve_the_kept_preconditioner_fails_is_done_again(comm):
    first = poisson_case(comm, "disk", 41, seed=1)
    other = _as_the_same_particles(comm, first, poisson_case(comm, "disk", 41, seed=2))
    _, fresh = _solve(other, "krylov")
    limit = fresh.iterations + 3  # less than the kept preconditioner needs (previous test)
    solver = make_solver("krylov", comm, rtol=1e-11, max_iterations=limit)
    solver.solve(first.system, np.zeros(first.system.n_owned))
    p, info = solver.solve(other.system, np.zeros(other.system.n_owned))
    assert info.converged and info.residual <= 1e-11 and solver.setups == 2
    assert info.iterations == limit + fresh.iterations


def test_a_stale_preconditioner_is_given_up_on_at_its_iteration_limit(comm, monkeypatch):
    # With the limit at the fewest iterations since the set-up (STALE_FACTOR 1, STALE_EXTRA 0),
    # the other cloud's solve (it needs more with the kept set-up: the test above) stops there
    # and is done again with a new set-up.
    from fpm_petsc.pressure import krylov

    monkeypatch.setattr(krylov, "STALE_FACTOR", 1)
    monkeypatch.setattr(krylov, "STALE_EXTRA", 0)
    first = poisson_case(comm, "disk", 41, seed=1)
    other = _as_the_same_particles(comm, first, poisson_case(comm, "disk", 41, seed=2))
    _, fresh = _solve(other, "krylov")
    solver = make_solver("krylov", comm, rtol=1e-11)
    _, info_first = solver.solve(first.system, np.zeros(first.system.n_owned))
    p, info = solver.solve(other.system, np.zeros(other.system.n_owned))
    assert info.converged and info.residual <= 1e-11 and solver.setups == 2
    assert info.iterations == info_first.iterations + fresh.iterations


def test_a_new_particle_sets_the_preconditioner_up_at_once(comm):
    # The cloud of another seed has a few particles the first has not (and lacks a few): the
    # solve sets up a new preconditioner before it starts, as many iterations as a fresh one.
    first = poisson_case(comm, "disk", 41, seed=1)
    other = poisson_case(comm, "disk", 41, seed=3)
    solver = make_solver("krylov", comm, rtol=1e-11)
    solver.solve(first.system, np.zeros(first.system.n_owned))
    _, info = solver.solve(other.system, np.zeros(other.system.n_owned))
    _, fresh = _solve(other, "krylov")
    assert solver.setups == 2 and info.iterations == fresh.iterations


def test_without_reuse_every_solve_sets_up_its_preconditioner(comm):
    options = PETSc.Options()
    options["fpm_pressure_reuse_preconditioner"] = "false"
    try:
        first = poisson_case(comm, "disk", 25, jitter=0.25)
        moved = poisson_case(comm, "disk", 25, jitter=0.23)
        solver = make_solver("krylov", comm, rtol=1e-11)
        for case in (first, moved):
            p, info = solver.solve(case.system, np.zeros(case.system.n_owned))
        p_fresh, _ = _solve(moved, "krylov")
        assert solver.kept is None and solver.ksp.getPC().getType() == "hypre"
        assert solver.setups == 2 and info.converged
        assert global_max(comm, np.abs(p - p_fresh), empty=0.0) <= \
            1e-8 * global_max(comm, np.abs(p))
    finally:
        options.delValue("fpm_pressure_reuse_preconditioner")
