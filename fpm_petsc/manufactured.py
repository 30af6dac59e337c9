"""Manufactured Poisson problems on jittered particle clouds: the verification cases of the
WLS pressure rows and both solvers (tests, benchmark, demonstration).

Lap p = f on a unit square or a unit disk with p = sin(2x + 1/2) cosh(3y/2) + x^2 y / 2;
Dirichlet data on part of the boundary (square: top and right sides; disk: upper half) and the
Neumann data n . grad p on the rest. Each rank generates only its share of the lattice, the
particles are then distributed by RCB, so no rank ever holds the whole cloud.
"""
from dataclasses import dataclass

import numpy as np

from .neighbours import find_neighbours
from .parallel import RCB, Halo, migrate
from .pressure import PoissonSystem
from .seeding import hashed_uniform, index_share
from .wls import DIRICHLET, INTERIOR, NEUMANN, derivative_stencils, poisson_rows

SHAPES = ("square", "disk")


def exact(x):
    """The manufactured pressure p(x, y)."""
    return np.sin(2 * x[:, 0] + 0.5) * np.cosh(1.5 * x[:, 1]) + 0.5 * x[:, 0] ** 2 * x[:, 1]


def exact_laplacian(x):
    """f = Lap p = (9/4 - 4) sin(2x + 1/2) cosh(3y/2) + y."""
    return -1.75 * np.sin(2 * x[:, 0] + 0.5) * np.cosh(1.5 * x[:, 1]) + x[:, 1]


def exact_gradient(x):
    """grad p."""
    s, c = np.sin(2 * x[:, 0] + 0.5), np.cos(2 * x[:, 0] + 0.5)
    return np.stack([2 * c * np.cosh(1.5 * x[:, 1]) + x[:, 0] * x[:, 1],
                     1.5 * s * np.sinh(1.5 * x[:, 1]) + 0.5 * x[:, 0] ** 2], axis=1)


@dataclass
class Cloud:
    """Owned particles of one rank: positions, permanent ids, row kinds, outward normals."""

    x: np.ndarray
    ids: np.ndarray
    kind: np.ndarray
    normal: np.ndarray

    def arrays(self):
        return {"x": self.x, "ids": self.ids, "kind": self.kind, "normal": self.normal}



def square_part(n_side, rank=0, size=1, jitter=0.25, seed=1):
    """This rank's share of an n_side x n_side jittered lattice on [0, 1]^2 with its boundary
    particles on the sides (jittered along them) and the corners fixed."""
    dx = 1.0 / (n_side - 1)
    k = index_share(n_side * n_side, rank, size)
    i, j = k % n_side, k // n_side
    x = np.stack([i * dx, j * dx], axis=1)
    shift = jitter * dx * (2 * np.stack([hashed_uniform(seed, k, 0), hashed_uniform(seed, k, 1)],
                                        axis=1) - 1)
    on_x = (i == 0) | (i == n_side - 1)
    on_y = (j == 0) | (j == n_side - 1)
    shift[on_x, 0] = 0.0
    shift[on_y, 1] = 0.0
    shift[on_x & on_y] = 0.0
    x += shift
    normal = np.zeros_like(x)
    normal[i == 0, 0], normal[i == n_side - 1, 0] = -1.0, 1.0
    normal[j == 0, 1], normal[j == n_side - 1, 1] = -1.0, 1.0
    length = np.linalg.norm(normal, axis=1)
    boundary = length > 0
    normal[boundary] /= length[boundary, None]
    kind = np.full(len(k), INTERIOR, dtype=np.int8)
    kind[boundary] = NEUMANN
    kind[(i == n_side - 1) | (j == n_side - 1)] = DIRICHLET
    return Cloud(x=x, ids=k, kind=kind, normal=normal)


def disk_part(n_side, rank=0, size=1, jitter=0.25, seed=1):
    """This rank's share of a jittered lattice (spacing 2 / (n_side - 1)) in the unit disk, kept
    half a spacing inside, and a ring of boundary particles on the circle at about the spacing."""
    dx = 2.0 / (n_side - 1)
    k = index_share(n_side * n_side, rank, size)
    x = np.stack([-1 + (k % n_side) * dx, -1 + (k // n_side) * dx], axis=1)
    x += jitter * dx * (2 * np.stack([hashed_uniform(seed, k, 0), hashed_uniform(seed, k, 1)],
                                     axis=1) - 1)
    inside = np.linalg.norm(x, axis=1) <= 1 - 0.5 * dx
    n_ring = int(round(2 * np.pi / dx))
    r = index_share(n_ring, rank, size)
    angle = 2 * np.pi * r / n_ring
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    ring_kind = np.where(ring[:, 1] > 0, DIRICHLET, NEUMANN).astype(np.int8)
    return Cloud(x=np.concatenate([x[inside], ring]),
                 ids=np.concatenate([k[inside], n_side * n_side + r]),
                 kind=np.concatenate([np.full(inside.sum(), INTERIOR, np.int8), ring_kind]),
                 normal=np.concatenate([np.zeros((inside.sum(), 2)), ring]))


def spacing(shape, n_side):
    """The lattice spacing of a cloud of the given shape and resolution."""
    return (1.0 if shape == "square" else 2.0) / (n_side - 1)


def distributed_cloud(comm, shape, n_side, jitter=0.25, seed=1, decomposition=None):
    """The cloud spread over comm by RCB (or the given decomposition) (collective)."""
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r} (expected one of {SHAPES})")
    make = square_part if shape == "square" else disk_part
    part = make(n_side, comm.rank, comm.size, jitter=jitter, seed=seed)
    decomposition = decomposition or RCB.build(comm, part.x)
    moved = migrate(comm, decomposition.owner(part.x), part.arrays())
    return Cloud(**moved), decomposition


@dataclass
class PoissonCase:
    """A manufactured problem ready to solve: the system, its halo and the exact solution."""

    cloud: Cloud
    system: PoissonSystem
    exact: np.ndarray
    timings: dict

    def errors(self, p):
        """(max error, RMS error) over all particles (collective)."""
        from .parallel import global_max, global_sum

        comm = self.system.halo.comm
        e = np.abs(p - self.exact)
        n = global_sum(comm, len(e))
        return global_max(comm, e, empty=0.0), float(np.sqrt(global_sum(comm, e @ e) / n))


def poisson_case(comm, shape, n_side, h_factor=3.0, jitter=0.25, seed=1, decomposition=None,
                 backend="compiled"):
    """Distribute the cloud, build halo, neighbours, stencils and the Poisson system with the
    manufactured data (collective). timings: seconds for "stencil" (halo, neighbours,
    derivative stencils) and "rows" (the Poisson rows and right side)."""
    import time

    cloud, decomposition = distributed_cloud(comm, shape, n_side, jitter, seed, decomposition)
    h = h_factor * spacing(shape, n_side)
    t0 = time.perf_counter()
    halo = Halo.build(comm, decomposition, cloud.x, cloud.ids, h, backend=backend)
    x_local = np.concatenate([cloud.x, halo.ghost_x])
    nbrs = find_neighbours(x_local, len(cloud.x), h, backend=backend)
    derivative_stencils(x_local, nbrs, h, ids=cloud.ids, backend=backend)
    t1 = time.perf_counter()
    rows = poisson_rows(x_local, nbrs, h, cloud.kind, cloud.normal, backend=backend)
    g = np.einsum("ij,ij->i", exact_gradient(cloud.x), cloud.normal)
    rhs = rows.rhs(exact_laplacian(cloud.x), g, exact(cloud.x))
    system = PoissonSystem(coupling=rows.coupling, rhs=rhs, halo=halo)
    t2 = time.perf_counter()
    return PoissonCase(cloud=cloud, system=system, exact=exact(cloud.x),
                       timings={"stencil": t1 - t0, "rows": t2 - t1})
