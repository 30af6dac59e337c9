"""Particle clouds for the tests, distributed over the communicator like a real run."""
import numpy as np

from fpm_petsc.manufactured import Cloud
from fpm_petsc.seeding import index_share
from fpm_petsc.parallel import RCB, migrate
from fpm_petsc.seeding import hashed_uniform
from fpm_petsc.wls import INTERIOR


def random_points(n, seed, index=None, lo=0.0, hi=1.0, dim=2):
    """Points uniformly random in [lo, hi]^dim, drawn per index (the same on any rank count)."""
    index = np.arange(n) if index is None else index
    return lo + (hi - lo) * np.stack([hashed_uniform(seed, index, a) for a in range(dim)], axis=1)


def distributed_random_cloud(comm, n, seed=3, dim=2):
    """n random particles in the unit square (cube), spread over comm by RCB."""
    ids = index_share(n, comm.rank, comm.size)
    x = random_points(n, seed, ids, dim=dim)
    rcb = RCB.build(comm, x)
    moved = migrate(comm, rcb.owner(x), {"x": x, "ids": ids})
    m = len(moved["ids"])
    return Cloud(x=moved["x"], ids=moved["ids"], kind=np.full(m, INTERIOR, np.int8),
                 normal=np.zeros((m, dim))), rcb
