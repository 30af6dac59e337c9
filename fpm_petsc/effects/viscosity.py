"""Viscosity: v* += dt nu Lap v on the fluid (Tiwari & Kuhnert eq. 7), with the WLS Laplacian in
the bulk and, on free-surface particles, the paper's joint fit of u and v with the
zero-tangential-stress row (section 4.2); the viscous normal stress 2 mu n . grad(v*) . n in the
free surface's Dirichlet pressure; and the time-step limit dt <= factor / (nu max |L_ii|).

With `time.viscosity = "implicit"` the step is backward Euler instead: (I - dt nu L) v* = v
with the WLS Laplacian L, one matrix and a solve per velocity component a step (PETSc KSP under
the options prefix fpm_viscosity_, GMRES with block-Jacobi ILU by default) and no viscous limit
on dt; |1 / (1 - dt nu lambda)| <= 1 for every eigenvalue lambda of L with Re lambda <= 0,
whatever dt. Only for a fluid without free surface: the surface rows (the joint fit) have
positive self-coefficients and growing modes, which the backward step amplifies near its pole
dt nu lambda = 1 (a head-on collision ejected particles at 49 m/s; docs/design-notes.md).

On the free surface the one-sided WLS Laplacian is anti-diffusive (docs/design-notes.md: it
broke the square drop); fitting u and v together with t . (grad v + grad v^T) . n = 0 appended
keeps every step's matrix free of growing modes and leaves rigid rotation stress-free.

The joint normal matrix is A = diag(M, M) + s s^T (M the moment matrix of the row, s the stress
row), so A^{-1} follows from M^{-1} by Sherman-Morrison, for all surface rows at once.
"""
import dataclasses

import numpy as np
import scipy.sparse as sp

from ..geometry import FLUID
from ..kernels.taylor import monomials, weight
from ..parallel import global_max
from ..pressure.krylov import KrylovSolver
from ..pressure.system import PoissonSystem
from ..scene import SceneError
from .base import Part

_LAP = np.array([0.0, 0.0, 1.0, 0.0, 1.0])  # xx + yy among the 5 scaled unknowns (2D)
IMPLICIT_PREFIX = "fpm_viscosity_"
IMPLICIT_OPTIONS = {"ksp_type": "gmres", "pc_type": "bjacobi", "sub_pc_type": "ilu",
                    "reuse_preconditioner": False}
IMPLICIT_RTOL = 1e-10  # of the viscous solve: far below the step's own error


class Viscosity(Part):
    name = "viscosity"
    stages = {"accelerate": "viscosity"}

    def __init__(self, comm, mu, viscous_factor, physics, implicit=False):
        self.comm = comm
        self.mu = mu
        self.viscous_factor = viscous_factor
        self.physics = physics
        self.laplacian_diagonal = None  # largest |L_ii| over the fluid of the last stencils
        self.dissipation = None  # this rank's share of the last step's dissipation rate
        self.work = 0.0  # this rank's share of the kinetic energy the last viscous step took
        self.solver = KrylovSolver(comm, rtol=IMPLICIT_RTOL, options=IMPLICIT_OPTIONS,
                                   prefix=IMPLICIT_PREFIX) if implicit else None
        self.solve_info = None  # the last implicit solve's SolveInfo

    @classmethod
    def from_scene(cls, scene, setup):
        mu = scene.fluid["viscosity"]
        if mu <= 0:
            return None
        implicit = scene.time["viscosity"] == "implicit"
        if implicit and not setup.enclosed:
            raise SceneError(scene.path, "time.viscosity",
                             '"implicit" needs a fluid without free surface (enclosed by walls '
                             "and boundaries, or filling a periodic box): on a free surface the "
                             "viscous rows have growing modes that the backward step amplifies "
                             "(docs/design-notes.md, \"Implicit viscosity\")")
        return cls(setup.comm, mu, scene.time["viscous_factor"], setup.physics, implicit=implicit)

    def on_stencils(self, state, view, ops):
        if self.solver:
            return  # no limit to compute
        fluid = view.active & (state["kind"] == FLUID)
        self.laplacian_diagonal = global_max(self.comm, np.abs(ops.laplacian_diagonal()[fluid]),
                                             empty=0.0)

    def time_step_limits(self, state):
        if not self.laplacian_diagonal:
            return {}
        return {"viscous": self.viscous_factor * self.physics.rho
                / (self.mu * self.laplacian_diagonal)}

    def accelerate(self, flow):
        """v* += dt (mu / rho) Lap v, the joint surface fit on the free surface (robust
        fallback rows, whose Laplacian is dropped, excluded); implicit: v* from
        (I - dt (mu / rho) Lap) v* = v* so far, the boundary particles' velocities held."""
        ph, state, ops = self.physics, flow.state, flow.ops
        v_l = flow.viscous_velocity_l()
        dt_nu = flow.dt * self.mu / ph.rho
        before = flow.v_star[flow.fluid]  # a copy (a mask's selection)
        if self.solver:
            self._implicit_step(flow, v_l, dt_nu)
        else:
            rows = np.flatnonzero(state["free_surface"] & (ops.min_eig >= ph.fallback_eigenvalue))
            fit = surface_laplacians(flow.view.x, flow.view.neighbours, rows,
                                     state["normal"][rows], ph.h, ph.alpha) if len(rows) else None
            lap = viscous_laplacian(ops.laplacian, rows, fit, v_l)
            flow.v_star[flow.fluid] += dt_nu * lap[flow.fluid]
        self.dissipation = dissipation_share(state, 2 * self.mu * strain_squared(ops, v_l),
                                             ph.rho)
        self.work = viscous_work_share(state["mass"][flow.fluid], before,
                                       flow.v_star[flow.fluid])

    def _implicit_step(self, flow, v_l, dt_nu):
        """v* from (I - dt nu Lap) v* = v* so far, a solve per component on one matrix (no free
        surface, from_scene: u and v apart); the boundary particles' velocities v_l held."""
        known = np.where(flow.fluid[:, None], flow.v_star, v_l[:flow.state.n])
        coupling, scale = implicit_rows(flow.ops.laplacian, flow.fluid, dt_nu)
        system = PoissonSystem(coupling=coupling, rhs=None, halo=flow.view.halo)
        infos = []
        for c in range(known.shape[1]):
            system.rhs = scale * known[:, c]  # the same system: its set-up is kept
            x, info = self.solver.solve(system, known[:, c])
            flow.v_star[flow.fluid, c] = x[flow.fluid]
            infos.append(info)
        self.solver.release()
        self.solve_info = dataclasses.replace(
            infos[0], iterations=sum(i.iterations for i in infos),
            residual=max(i.residual for i in infos), converged=all(i.converged for i in infos))

    def report(self, state, info):
        info.dissipation = self.dissipation
        # the midpoint step's velocity takes the half step's increment twice (v^{n+1} =
        # 2 v^{n+1/2} - v^n): twice its work, to first order in dt
        info.viscous_work = self.work * (2.0 if self.physics.midpoint else 1.0)
        if self.solve_info:
            info.viscous_iterations = self.solve_info.iterations

    def health(self, state):
        info = self.solve_info
        if info and not info.converged:
            return (f"the implicit viscous solve did not converge ({info.reason} after "
                    f"{info.iterations} iterations, residual {info.residual:.2e})")
        return None

    def pressure_conditions(self, flow, conditions):
        """p += 2 mu n . grad(v*) . n on the free surface (the viscous normal stress)."""
        surface = flow.state["free_surface"]
        if surface.any():
            n = flow.state["normal"][surface]
            v_div_l = flow.divergence_velocity_l()
            grad = [g[surface] @ v_div_l for g in flow.ops.gradient]  # d v / d x_a
            conditions.dirichlet[surface] += 2 * self.mu * normal_strain(grad, n)

    def checkpoint_meta(self):
        return {"laplacian_diagonal": self.laplacian_diagonal or 0.0}

    def restore(self, meta):
        self.laplacian_diagonal = float(meta.get("laplacian_diagonal", 0.0)) or None


def strain_squared(ops, v_l):
    """D : D per owned particle, D = (grad v + grad v^T) / 2 from the WLS gradient of the local
    velocities v_l (n_local, 2)."""
    (uxx, uxy), (uyx, uyy) = [[g @ v_l[:, b] for g in ops.gradient] for b in range(2)]
    shear = 0.5 * (uxy + uyx)  # uxy = d u / d y, uyx = d v / d x
    return uxx ** 2 + uyy ** 2 + 2 * shear ** 2


def normal_strain(grad, n):
    """n . (grad v) . n for grad[a][i] = d v / d x_a at particle i."""
    # (grad v)_{ba} = d v_b / d x_a; n_b (d v_b / d x_a) n_a
    return sum(n[:, a] * (grad[a] * n).sum(axis=1) for a in range(len(grad)))


def surface_laplacians(x_local, neighbours, rows, normals, h, alpha):
    """(owner, neighbour, c_uu, c_uv, c_vu, c_vv) of the joint fit on the listed surface rows:
    per neighbour entry of those rows (owner: its position in `rows`; neighbour: its local
    index), Lap u_i = sum c_uu (u_j - u_i) + c_uv (v_j - v_i) and Lap v_i = sum c_vu (u_j - u_i)
    + c_vv (v_j - v_i), with the tangential stress t . (grad v + grad v^T) . n = 0 fitted
    jointly (docs/method.md)."""
    rows = np.asarray(rows, dtype=np.int64)
    entry, owner = neighbours.entries(rows)  # owner: the position in `rows` of each entry
    idx = neighbours.idx
    counts = np.bincount(owner, minlength=len(rows))
    starts = np.cumsum(counts) - counts
    row_of = rows[owner]
    d = (x_local[idx[entry]] - x_local[row_of]) / h
    w = weight((d * d).sum(axis=1), alpha)
    m = monomials(d)
    moments = np.add.reduceat(w[:, None, None] * m[:, :, None] * m[:, None, :], starts, axis=0)
    m_inv = np.linalg.pinv(moments, rcond=1e-13)
    t = np.stack([-normals[:, 1], normals[:, 0]], axis=1)
    s = np.zeros((len(rows), 10))  # h t . (grad v + grad v^T) . n in the scaled unknowns
    s[:, 0] = 2 * t[:, 0] * normals[:, 0]
    s[:, 1] = s[:, 5] = t[:, 0] * normals[:, 1] + t[:, 1] * normals[:, 0]
    s[:, 6] = 2 * t[:, 1] * normals[:, 1]
    q = np.concatenate([np.einsum("rab,rb->ra", m_inv, s[:, :5]),
                        np.einsum("rab,rb->ra", m_inv, s[:, 5:])], axis=1)  # B^{-1} s
    denominator = 1.0 + (s * q).sum(axis=1)
    lap = m_inv @ _LAP  # M^{-1} (e_xx + e_yy)
    zeros = np.zeros_like(lap)
    # A^{-1} e for the Laplacians of u and of v: B^{-1} e - q (q . e) / (1 + s . q).
    r_u = np.concatenate([lap, zeros], axis=1) - q * ((q[:, :5] @ _LAP) / denominator)[:, None]
    r_v = np.concatenate([zeros, lap], axis=1) - q * ((q[:, 5:] @ _LAP) / denominator)[:, None]
    coefficients = [w * np.einsum("ea,ea->e", m, r[owner, block]) / h ** 2
                    for r, block in ((r_u, slice(0, 5)), (r_u, slice(5, 10)),
                                     (r_v, slice(0, 5)), (r_v, slice(5, 10)))]
    return (owner, idx[entry], *coefficients)


def viscous_laplacian(laplacian, surface_rows, surface_fit, v_local):
    """Lap v (n_owned, 2): the plain WLS Laplacian off the surface, the joint fit on it
    (`surface_fit`: surface_laplacians of the rows `surface_rows`, or None where there are
    none)."""
    lap = laplacian @ v_local
    if surface_fit is None:
        return lap
    owner, j, uu, uv, vu, vv = surface_fit
    rows = np.asarray(surface_rows, dtype=np.int64)
    du, dv = (v_local[j] - v_local[rows[owner]]).T
    lap[rows] = np.stack([np.bincount(owner, weights=uu * du + uv * dv, minlength=len(rows)),
                          np.bincount(owner, weights=vu * du + vv * dv, minlength=len(rows))],
                         axis=1)
    return lap


def implicit_rows(laplacian, fluid, dt_nu):
    """(C, scale) of the backward-Euler viscous step u - dt nu L u = u_old for one velocity
    component of the owned particles, as (I - C) u = scale u_old: on a fluid row
    C_ij = dt nu L_ij scale_i (j != i), scale_i = 1 / (1 - dt nu L_ii); every other row (a
    boundary particle, its velocity held) empty with scale 1. L: the WLS Laplacian (canonical
    CSR, owned x local)."""
    row_of = np.repeat(np.arange(laplacian.shape[0]), np.diff(laplacian.indptr))
    keep = fluid[row_of] & (laplacian.indices != row_of)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(row_of[keep],
                                                        minlength=laplacian.shape[0]))])
    scale = 1.0 / (1.0 - dt_nu * np.where(fluid, laplacian.diagonal(), 0.0))
    data = dt_nu * scale[row_of[keep]] * laplacian.data[keep]
    return sp.csr_matrix((data, laplacian.indices[keep], indptr), shape=laplacian.shape), scale


def dissipation_share(state, density, rho):
    """This rank's share of the viscous dissipation rate, sum over its fluid particles of
    (m_i / rho) Phi_i with Phi = 2 mu D : D (`density`, per owned particle): a number, taken
    when the particles and their masses are those of the step (they may migrate before the
    diagnostics row: the midpoint step's second half moves them)."""
    fluid = state["kind"] == FLUID
    return float(state["mass"][fluid] @ density[fluid]) / rho


def viscous_work_share(mass, before, after):
    """This rank's share of the kinetic energy the viscous step took, W = sum m_i (|v*_i|^2 -
    |v*_i + dv_i|^2) / 2 over its fluid particles (`before` and `after` the step's v*): the
    scheme's own viscous loss, so that total_energy + viscous_work shows what the rest of the
    step adds or takes (the dissipation integral of 2 mu D : D, a second discretisation of the
    same loss, ran 40% ahead of it in a merging collision; at a free surface the viscous normal
    stress also works through the pressure, which W does not see: docs/design-notes.md)."""
    return 0.5 * float(mass @ ((before * before).sum(axis=1) - (after * after).sum(axis=1)))
