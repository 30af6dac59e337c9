"""WLS operators on distributed clouds (owned + ghost particles)."""
import numpy as np
import pytest

from fpm_petsc.manufactured import distributed_cloud
from fpm_petsc.neighbours import find_neighbours
from fpm_petsc.parallel import RCB, Halo, global_max
from fpm_petsc.wls import DegenerateStencilError, derivative_stencils, fit_values

from clouds import distributed_random_cloud

pytestmark = pytest.mark.parallel

# q(x, y) = 1 + 2x - 3y + 0.7x^2 - 1.3xy + 2.1y^2 and its derivatives.
def _quadratic(x):
    return 1 + 2 * x[:, 0] - 3 * x[:, 1] + 0.7 * x[:, 0] ** 2 - 1.3 * x[:, 0] * x[:, 1] \
        + 2.1 * x[:, 1] ** 2


def _quadratic_gradient(x):
    return np.stack([2 + 1.4 * x[:, 0] - 1.3 * x[:, 1], -3 - 1.3 * x[:, 0] + 4.2 * x[:, 1]], axis=1)


def _stencils_on(comm, cloud, rcb, h, all_second=False):
    halo = Halo.build(comm, rcb, cloud.x, cloud.ids, h)
    x_local = np.concatenate([cloud.x, halo.ghost_x])
    nbrs = find_neighbours(x_local, len(cloud.x), h)
    return derivative_stencils(x_local, nbrs, h, ids=cloud.ids, all_second=all_second), x_local


@pytest.mark.parametrize("layout", ["random", "jittered"])
def test_operators_reproduce_quadratics(comm, layout):
    if layout == "random":
        cloud, rcb = distributed_random_cloud(comm, 2000)
        h = 0.08
    else:
        cloud, rcb = distributed_cloud(comm, "square", 41, jitter=0.3)
        h = 3.0 / 40
    ops, x_local = _stencils_on(comm, cloud, rcb, h)
    full, _ = _stencils_on(comm, cloud, rcb, h, all_second=True)
    q = _quadratic(x_local)
    x = cloud.x
    errors = {
        "gradient": np.abs(ops.grad(q) - _quadratic_gradient(x)),
        "xx": np.abs(full.second["xx"] @ q - 1.4),
        "xy": np.abs(full.second["xy"] @ q + 1.3),
        "yy": np.abs(full.second["yy"] @ q - 4.2),
        "laplacian": np.abs(ops.lap(q) - 5.6),
        "laplacian of the second derivatives": np.abs(full.lap(q) - 5.6),
        "divergence": np.abs(ops.div(np.stack([q, 2 * q], axis=1))
                             - _quadratic_gradient(x) @ np.array([1.0, 2.0])),
        "fitted value": np.abs(fit_values(x_local, find_neighbours(x_local, len(x), h), h) @ q
                               - q[:len(x)]),
    }
    for name, error in errors.items():
        assert global_max(comm, error, empty=0.0) < 1e-10, name
    for stencils in (ops, full):  # the kernels' layout's last entries, or scipy's own
        assert np.array_equal(stencils.laplacian_diagonal(), stencils.laplacian.diagonal())


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_a_fit_among_some_neighbours_is_the_fit_of_the_lists_without_the_others(comm, backend):
    # The velocity filter fits through the fluid neighbours: weighing the others 0 gives the
    # coefficients of lists without them, to the bit with the compiled kernel (zeros at the
    # others), without the copy of the lists.
    cloud, rcb = distributed_cloud(comm, "square", 17, jitter=0.3)
    _, x_local = _stencils_on(comm, cloud, rcb, 3.0 / 16)
    nbrs = find_neighbours(x_local, len(cloud.x), 3.0 / 16)
    among = np.random.default_rng(comm.rank).random(len(x_local)) < 0.8
    rows = np.random.default_rng(7 + comm.rank).random(nbrs.n_rows) < 0.9
    weighed = fit_values(x_local, nbrs, 3.0 / 16, rows=rows, among=among, backend=backend)
    left_out = fit_values(x_local, nbrs.subset(among[nbrs.idx]), 3.0 / 16, rows=rows,
                          backend=backend)
    others = ~among[nbrs.idx]
    assert others.any() and np.all(weighed.data[others] == 0.0)
    if backend == "compiled":
        assert np.array_equal(weighed.data[~others], left_out.data)
    else:
        assert np.allclose(weighed.data[~others], left_out.data, rtol=1e-12, atol=1e-13)
    assert np.array_equal(weighed.indices[~others], left_out.indices)


def _single_rank_cloud(comm, x):
    """All of x on rank 0 (a tiny hand-made cloud), nothing elsewhere."""
    x = np.asarray(x, dtype=np.float64) if comm.rank == 0 else np.zeros((0, 2))
    ids = np.arange(len(x)) + 100
    rcb = RCB(dim=2, lo=np.array([0, 0, 1]), hi=np.array([comm.size, 1, comm.size]),
              axis=np.zeros(3, np.int64), cut=np.array([1e9, 0, 0]),
              left=np.array([1, -1, -1]), right=np.array([2, -1, -1])) if comm.size > 1 else \
        RCB(dim=2, lo=np.zeros(1, np.int64), hi=np.ones(1, np.int64), axis=np.zeros(1, np.int64),
            cut=np.zeros(1), left=-np.ones(1, np.int64), right=-np.ones(1, np.int64))
    halo = Halo.build(comm, rcb, x, ids, 1.0)
    x_local = np.concatenate([x, halo.ghost_x])
    return x_local, find_neighbours(x_local, len(x), 1.0), ids


def _collective_error(comm, build):
    """The message of the DegenerateStencilError raised on rank 0, shared with all ranks."""
    try:
        build()
        message = None
    except DegenerateStencilError as error:
        message = str(error)
    return comm.bcast(message, root=0)


def test_too_few_neighbours_is_reported(comm):
    # A lattice of spacing 1 seen with h = 1: interior points have 4 neighbours.
    g = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0)), -1).reshape(-1, 2)
    x_local, nbrs, ids = _single_rank_cloud(comm, g)
    message = _collective_error(comm, lambda: derivative_stencils(x_local, nbrs, 1.0, ids=ids))
    assert message is not None
    assert message.startswith("particle 100 at (0.0, 0.0): 2 neighbours within h = 1")
    assert "needs at least 5" in message


def test_collinear_neighbours_are_reported(comm):
    line = np.stack([np.linspace(0, 1, 12), 0.5 * np.linspace(0, 1, 12)], axis=1)
    x_local, nbrs, ids = _single_rank_cloud(comm, line)
    message = _collective_error(comm, lambda: derivative_stencils(x_local, nbrs, 1.0, ids=ids))
    assert message is not None
    assert "are degenerate (collinear" in message
    assert "(and 11 more)" in message
