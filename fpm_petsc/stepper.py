"""The projection step (Chorin; Tiwari & Kuhnert eqs. 6-10), composed from the scene's effects.

    move x += dt v -> distribute -> ghosts, neighbours -> free surface, normals, curvature ->
    stencils -> v* = v + dt (nu Lap v + g) -> Lap p = rho div v* / dt with dp/dn on walls and
    p = p0 + sigma kappa + 2 mu n.grad(v*).n on the free surface -> v = v* - dt grad p / rho

Only the effects the scene calls for become stages; an absent effect computes nothing. Each
stage is timed (wall seconds, slowest rank) and is a PETSc log stage for -log_view.
"""
import time
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc
from scipy.spatial import Delaunay, QhullError

from .boundaries import drain_outflow, feed_inflow
from .geometry import FLUID, INFLOW, OUTFLOW, WALL, inflow_layers, nearest_wall
from .kernels.taylor import weight
from .management import manage
from .neighbours import Neighbours, find_neighbours
from .parallel import RCB, Halo, global_max, migrate, needs_rebalance
from .pressure import PoissonSystem
from .surface import curvature, detect, facing_particles, moment_normals
from .viscous import viscous_laplacian
from .wls import DIRICHLET, INTERIOR, NEUMANN, derivative_stencils, fit_values, poisson_rows

STATE_FIELDS = ("x", "v", "p", "kind", "normal", "ids", "free_surface", "curvature")
MIN_FLUID_NEIGHBOURS_OF_WALL = 3  # bulk fluid neighbours a wall particle needs to take part
CONTACT = 1.2  # spacings: surfaces closer than this (ahead of a surface particle) have met
# spacings: the centres of the free-surface test circles stay this far inside the walls' lines
# (the gaps a random fill leaves along a wall are no free surface; README, free-surface detection)
WALL_MARGIN = 1.0


@dataclass
class State:
    """The owned particles of one rank (arrays named as STATE_FIELDS) and the time."""

    arrays: dict
    time: float = 0.0
    step: int = 0
    next_id: int = 0  # the permanent id the next new particle gets (the same on every rank)

    def __getitem__(self, name):
        return self.arrays[name]

    @property
    def n(self):
        return len(self.arrays["ids"])


class StageTimers:
    """Wall seconds per stage (as this rank saw them) and a PETSc log stage for each."""

    def __init__(self):
        self.seconds = {}
        self._petsc = {}

    def __call__(self, name):
        return _Stage(self, name)

    def totals(self, comm):
        """Seconds per stage on the slowest rank (collective)."""
        names = sorted(comm.allreduce(set(self.seconds), op=MPI.BOR) if comm.size > 1
                       else self.seconds)
        return {n: comm.allreduce(self.seconds.get(n, 0.0), op=MPI.MAX) for n in names}


class _Stage:
    def __init__(self, timers, name):
        self.timers, self.name = timers, name

    def __enter__(self):
        stage = self.timers._petsc.get(self.name)
        if stage is None:
            stage = self.timers._petsc[self.name] = PETSc.Log.Stage(self.name)
        stage.push()
        self.start = time.perf_counter()

    def __exit__(self, *exc):
        self.timers.seconds[self.name] = self.timers.seconds.get(self.name, 0.0) + \
            time.perf_counter() - self.start
        self.timers._petsc[self.name].pop()


@dataclass
class StepInfo:
    """What a step reports to the diagnostics."""

    pressure_iterations: int = 0
    pressure_residual: float = 0.0
    pressure_converged: bool = True
    n_free_surface: int = 0
    fallback_rows: int = 0
    particles_added: int = 0  # by management (fills)
    particles_removed: int = 0  # by management (merges)
    particles_entered: int = 0  # through inflow boundaries
    particles_left: int = 0  # through outflow boundaries
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Physics:
    """The scene's physical settings, as the step needs them."""

    rho: float
    mu: float
    sigma: float
    gravity: np.ndarray
    p0: float
    h: float
    spacing: float
    alpha: float
    beta: float
    detect_every: int
    fallback_eigenvalue: float
    no_slip: bool
    velocity_filter: float = 0.0  # epsilon of the projection's velocity filter (0: none)


class Stepper:
    """One projection step at a time over the owned particles of this rank (collective)."""

    def __init__(self, comm, physics, effects, walls, solver, management=None, boundaries=(),
                 body_starts=None):
        self.comm = comm
        self.body_starts = body_starts  # first id of each body (and the end): the first test
        self.inflows = tuple(b for b in boundaries if b.kind == "inflow")
        self.outflows = tuple(b for b in boundaries if b.kind == "outflow")
        self.inflow_layers = inflow_layers(physics.h, physics.spacing)
        self.management = management  # Management settings, or None: the cloud is left alone
        self.physics = physics
        self.effects = tuple(effects)
        self.walls = walls
        self.solver = solver
        self.timers = StageTimers()
        self.decomposition = None
        self.laplacian_diagonal = None  # largest |L_ii| of the last step (viscous dt limit)
        self.last_local = None  # the last step's LocalView (halo kept until the next step)

    def has(self, effect):
        return effect in self.effects

    def stage_names(self):
        """The stages of a step, in order: the fixed ones and those of the active effects."""
        optional = ("inflow", "outflow", "free_surface", "surface_tension", "viscosity", "gravity")
        order = ["inflow", "management", "move", "outflow", "distribute", "neighbours",
                 "free_surface", "surface_tension", "stencils", "viscosity", "gravity", "pressure",
                 "correction", "filter"]
        return [s for s in order if (s not in optional or self.has(s))
                and (s != "management" or self.management)
                and (s != "filter" or self.physics.velocity_filter > 0)]

    # -- the step -----------------------------------------------------------------------------

    def step(self, state, dt):
        """Advance `state` by dt in place; returns the StepInfo (collective)."""
        counts = dict(particles_added=0, particles_removed=0, particles_entered=0,
                      particles_left=0)
        if self.has("inflow"):
            view = self._current_view(state)
            with self.timers("inflow"):
                counts["particles_entered"] = feed_inflow(self.comm, state, view, self.inflows,
                                                          self.inflow_layers, self.physics.spacing)
            self._forget_view()
        if self.management and state.step % self.management.every == 0:
            changes = self.manage(state)
            counts.update(particles_added=changes.added, particles_removed=changes.removed)
        with self.timers("move"):
            self._move(state, dt)
        if self.has("outflow"):
            with self.timers("outflow"):
                counts["particles_left"] = drain_outflow(self.comm, state, self.outflows,
                                                         self.physics.h)
        self._forget_view()
        local, ops, info = self.geometry(state)
        info = self.advance_velocity(state, local, ops, dt, info)
        for name, count in counts.items():
            setattr(info, name, count)
        self.last_local = local  # the positions have not moved since: the diagnostics reuse it
        state.time += dt
        state.step += 1
        return info

    def manage(self, state):
        """Fill the holes and merge the crowded pairs (management.py) on the positions as they
        are; on a run's first step the geometry (flags, normals) is computed for it first
        (collective). Returns the Changes."""
        view = self._current_view(state)
        with self.timers("management"):
            changes = manage(self.comm, state, view, self.management, self.physics,
                             self.walls + self.inflows + self.outflows)
        self._forget_view()
        return changes

    def _current_view(self, state):
        """The LocalView of the positions as they are (the last step's, or computed now)."""
        if self.last_local is None:
            self.last_local = self.geometry(state)[0]
        return self.last_local

    def _forget_view(self):
        """The particles moved or changed: the last view is stale."""
        if self.last_local is not None:
            self.last_local.halo.destroy()
        self.last_local = None

    def geometry(self, state):
        """Everything that depends on the positions only: distribution, ghosts, neighbours, free
        surface, curvature, stencils (collective). Returns (local view, operators, StepInfo)."""
        with self.timers("distribute"):
            self._distribute(state)
        with self.timers("neighbours"):
            local = self._local_view(state)
        info = StepInfo()
        if self.has("free_surface"):
            with self.timers("free_surface"):
                self._free_surface(state, local)
        if self.walls or self.has("inflow") or self.has("outflow"):
            self._drop_uncovered_walls(state, local)
        if self.has("surface_tension"):
            with self.timers("surface_tension"):
                self._curvature(state, local)
        with self.timers("stencils"):
            ops, info.fallback_rows = self._stencils(local)
        return local, ops, info

    def advance_velocity(self, state, local, ops, dt, info):
        """v* = v + dt (nu Lap v + g), the pressure, v = v* - dt grad p / rho, with the positions
        as they are (collective)."""
        ph = self.physics
        fluid = state["kind"] == FLUID
        v_star = state["v"].copy()
        if self.has("viscosity"):
            with self.timers("viscosity"):
                v_wall = self._wall_velocity_for_viscosity(state, local)
                v_star[fluid] += dt * ph.mu / ph.rho * self._viscous(state, local, ops,
                                                                      v_wall)[fluid]
        if self.has("gravity"):
            with self.timers("gravity"):
                v_star[fluid] += dt * ph.gravity
        with self.timers("pressure"):
            p, solve = self._pressure(state, local, ops, v_star, dt)
        with self.timers("correction"):
            grad_p = ops.grad(local.halo.extend(p))
            buffers = (state["kind"] == INFLOW) | (state["kind"] == OUTFLOW)
            kept = np.where(buffers[:, None], state["v"], 0.0)
            state.arrays["v"] = np.where(fluid[:, None], v_star - dt / ph.rho * grad_p, kept)
            state.arrays["p"] = p
        if ph.velocity_filter > 0:
            with self.timers("filter"):
                self._filter_velocity(state, local, ops)
        info.pressure_iterations, info.pressure_residual = solve.iterations, solve.residual
        info.pressure_converged = solve.converged
        info.n_free_surface = int(self.comm.allreduce(int(state["free_surface"].sum())))
        return info

    def _filter_velocity(self, state, local, ops):
        """v_i -= epsilon (v_i - (R v)_i) on the fluid, R the second-order WLS fit through the
        fluid neighbours alone (wls.fit_values; rows with a weak fluid neighbourhood kept).

        The approximate projection I - G L^-1 D is no projector where the WLS Laplacian L is
        not D G: on random dam-break columns one step amplified modes at close pairs and free
        corners by up to 6.7% whatever dt (README, "stability"). The filter leaves quadratic
        velocity fields (rigid motion, shear, Poiseuille flow) as they are and damps what the
        fit cannot follow; filtering v* before the projection does not help (the projection
        makes those modes)."""
        ph = self.physics
        fluid = state["kind"] == FLUID
        fit = local.fluid_fit(ph.h, ph.alpha, ops.min_eig, ph.fallback_eigenvalue)
        v = state["v"]
        smooth = fit.values @ local.halo.extend(v)
        filtered = fluid & fit.good
        state.arrays["v"] = np.where(filtered[:, None], v - ph.velocity_filter * (v - smooth), v)

    def _move(self, state, dt):
        """x^{n+1} = x^n + dt v^n for fluid and buffer (inflow, outflow) particles; no fluid
        particle ends closer than a quarter spacing to a wall or behind it (pushed back along the
        wall normal, normal velocity removed)."""
        fluid = state["kind"] == FLUID
        x, v = state["x"], state["v"]
        moving = fluid | (state["kind"] == INFLOW) | (state["kind"] == OUTFLOW)  # the buffers
        x[moving] += dt * v[moving]
        if not self.walls or not fluid.any():
            return
        idx = np.flatnonzero(fluid)
        behind, _, normal = nearest_wall(self.walls, x[idx])
        limit = -0.25 * self.physics.spacing
        push = behind > limit
        if push.any():
            k = idx[push]
            x[k] -= (behind[push] - limit)[:, None] * normal[push]
            vn = np.einsum("ij,ij->i", v[k], normal[push])
            v[k] -= np.maximum(vn, 0.0)[:, None] * normal[push]

    def _distribute(self, state):
        if self.decomposition is None or needs_rebalance(self.comm, state.n):
            self.decomposition = RCB.build(self.comm, state["x"])
        state.arrays = migrate(self.comm, self.decomposition.owner(state["x"]), state.arrays)

    def _local_view(self, state):
        """Halo, local (owned + ghost) arrays and the neighbour lists of the active particles."""
        ph = self.physics
        # The empty-circle test looks 2 beta h far, the stencils h.
        width = max(ph.h, 2 * ph.beta * ph.h) if self.has("free_surface") else ph.h
        if self.management:
            width = max(width, self.management.halo_width(ph.spacing))
        halo = Halo.build(self.comm, self.decomposition, state["x"], state["ids"], width)
        x_l = np.concatenate([state["x"], halo.ghost_x])
        kind_l = halo.extend(state["kind"])
        nbrs = find_neighbours(x_l, state.n, ph.h)
        fluid_l = kind_l == FLUID
        return LocalView(halo=halo, x=x_l, kind=kind_l, normal=halo.extend(state["normal"]),
                         neighbours=nbrs, active=np.ones(state.n, dtype=bool), fluid_l=fluid_l)

    def _drop_uncovered_walls(self, state, local):
        """Wall and boundary particles take part in the step only where at least
        MIN_FLUID_NEIGHBOURS_OF_WALL of their neighbours are bulk (not free-surface) fluid and,
        for walls, no empty test circle fits on them (the free surface meets the wall there: with
        those walls active, their extrapolated pressure fell below p0 at the dam break's left
        wall and pulled the fluid up it); the others leave every stencil.
        Giving uncovered walls p0 instead contradicts hydrostatics (a tank at rest sank at its
        top corners), and letting them take part made the floor ahead of a front a pressure
        source (DESIGN.md section 7)."""
        covered = self._covered(state, local) & ~self._exposed(state, local)
        active = (state["kind"] == FLUID) | covered
        local.neighbours = local.neighbours.subset(local.halo.extend(active)[local.neighbours.idx])
        local.active = active
        local._fluid_weights = local._fluid_fit = None  # of the old lists

    def _free_surface(self, state, local):
        """Flags and outward normals of the owned fluid particles on the free surface. Every
        detect_every steps (and the first) all fluid particles are tested, in between only those
        on or next to the last step's surface."""
        ph = self.physics
        fluid = state["kind"] == FLUID
        if state.step % ph.detect_every == 0:
            candidates = np.flatnonzero(fluid)
        else:
            was = local.halo.extend(state["free_surface"])
            nbrs = local.neighbours
            near = np.bincount(nbrs.rows(), weights=was[nbrs.idx], minlength=state.n) > 0
            candidates = np.flatnonzero(fluid & (near | state["free_surface"]))
        surface = np.zeros(state.n, dtype=bool)
        ids_l = np.concatenate([state["ids"], local.halo.ghost_ids])
        for rows, blocks in self._detection_groups(state, candidates, ids_l, local.fluid_l):
            flags = detect(local.x, rows, blocks, ~local.fluid_l, local.normal, ph.beta * ph.h,
                           wall_margin=WALL_MARGIN * ph.spacing)
            surface[rows[flags]] = True
        surface |= self._still_apart(state, local, surface)
        normals = moment_normals(local.x, local.neighbours, local.fluid_l, ph.h, ph.alpha)
        state.arrays["free_surface"] = surface
        state.arrays["normal"] = np.where(surface[:, None], normals,
                                          np.where((state["kind"] == FLUID)[:, None], 0.0,
                                                   state["normal"]))

    def _detection_groups(self, state, candidates, ids_l, fluid_l):
        """(rows, blocking particles) of the empty-circle test: all candidates against all fluid,
        except on a run's first step with several bodies, when each body's particles are tested
        against their own body (and particles made since): bodies given apart are apart, however
        close, until they touch (see _still_apart)."""
        starts = self.body_starts
        if state.step > 0 or starts is None or len(starts) <= 2:
            return [(candidates, fluid_l)]
        body_l = np.searchsorted(starts, ids_l, side="right") - 1
        body_l[ids_l >= starts[-1]] = -1  # made after the start: any body
        body = body_l[:state.n][candidates]
        groups = [(candidates[body == b], fluid_l & ((body_l == b) | (body_l == -1)))
                  for b in range(len(starts) - 1)]
        return groups + [(candidates[body == -1], fluid_l)]

    def _still_apart(self, state, local, surface):
        """Last step's surface particles that the test circle now misses, but with no fluid
        particle nearer than CONTACT spacings ahead of them (in the 60-degree cone around their
        last normal): another surface approaches, and two surfaces stay apart until they touch.
        Without this, two drops coupled across a gap as wide as the test circle (1.5 h) and kept
        the gas lens between them (the off-centre collision grew by 3%)."""
        rows = np.flatnonzero(state["free_surface"] & ~surface & (state["kind"] == FLUID))
        kept = np.zeros(state.n, dtype=bool)
        apart = ~facing_particles(local.x, rows, state["normal"][rows], local.fluid_l,
                                  CONTACT * self.physics.spacing)
        kept[rows[apart]] = True
        return kept

    def _curvature(self, state, local):
        surface_l = local.halo.extend(state["free_surface"])
        normal_l = local.halo.extend(state["normal"])
        kappa, normal = curvature(local.x, local.neighbours, surface_l, normal_l, self.physics.h,
                                  self.physics.alpha)
        surface = state["free_surface"]
        state.arrays["curvature"] = np.where(surface, kappa, 0.0)
        state.arrays["normal"] = np.where(surface[:, None], normal, state["normal"])

    def _stencils(self, local):
        """Derivative operators with the robust fallback (DESIGN.md section 7): rows whose
        normalised moment matrix has its smallest eigenvalue below the fallback threshold get a
        linear gradient and no Laplacian (no gradient either where even that is degenerate)."""
        ph = self.physics
        ops = derivative_stencils(local.x, local.neighbours, ph.h, alpha=ph.alpha, eig_floor=-1.0)
        weak = np.flatnonzero((ops.min_eig < ph.fallback_eigenvalue) & local.active)
        dead = np.flatnonzero(~local.active)
        _linear_fallback(ops, local, weak, ph)
        _zero_rows(ops, local.neighbours, dead)
        diag = np.abs(ops.laplacian.diagonal()[local.active & (local.kind[:len(local.active)] == FLUID)])
        self.laplacian_diagonal = global_max(self.comm, diag, empty=0.0)
        return ops, int(self.comm.allreduce(len(weak)))

    def _viscous(self, state, local, ops, v_local):
        """Lap v with the joint surface fit on the free surface (robust fallback rows, whose
        Laplacian is dropped, excluded)."""
        ph = self.physics
        surface = state["free_surface"] & (ops.min_eig >= ph.fallback_eigenvalue)
        rows = np.flatnonzero(surface)
        return viscous_laplacian(ops.laplacian, local.x, local.neighbours, rows,
                                 state["normal"][rows], ph.h, ph.alpha, v_local)

    def _wall_velocity_for_viscosity(self, state, local):
        """Local velocities for the viscous term: no-slip walls at rest, free-slip walls with the
        tangential velocity of the fluid beside them, inflow particles with the inflow velocity,
        outflow particles with the velocity of the fluid beside them (dv/dn = 0)."""
        kind = state["kind"]
        v = np.where(((kind == FLUID) | (kind == INFLOW))[:, None], state["v"], 0.0)
        if not self.physics.no_slip or self.has("outflow"):
            v = self._boundaries_follow_fluid(state, local, v, normal_part=None,
                                              walls=not self.physics.no_slip)
        return local.halo.extend(v)

    def _boundaries_follow_fluid(self, state, local, v_owned, normal_part, walls=True):
        """Owned velocities with each wall particle (if `walls`) given the tangential part of the
        weighted mean of its fluid neighbours' v_owned, each outflow particle that whole mean,
        and walls and inflow particles `normal_part` (per particle) along their normals."""
        v_l = local.halo.extend(v_owned)
        rows, w, total = local.fluid_weights(self.physics.h, self.physics.alpha)
        idx = local.neighbours.idx
        mean = np.stack([np.bincount(rows, weights=w * v_l[idx, a], minlength=state.n)
                         for a in range(2)], axis=1) / np.maximum(total, 1e-300)[:, None]
        kind = state["kind"]
        n = state["normal"]
        out = v_owned.copy()
        if walls:
            tangential = mean - np.einsum("ij,ij->i", mean, n)[:, None] * n
            out[kind == WALL] = tangential[kind == WALL]
        out[kind == OUTFLOW] = mean[kind == OUTFLOW]
        if normal_part is not None:
            pushed = (kind == WALL) | (kind == INFLOW)
            out[pushed] += normal_part[pushed, None] * n[pushed]
        return out

    def _exposed(self, state, local):
        """Owned wall particles on which an empty test circle fits on the fluid side (the free
        surface meets the wall there); False everywhere without a free surface. No WALL_MARGIN
        here: with it the dam break (seed 7) lost a particle through the floor at t = 0.094."""
        exposed = np.zeros(state.n, dtype=bool)
        if not self.has("free_surface"):
            return exposed
        rows = np.flatnonzero(state["kind"] == WALL)
        if len(rows):
            exposed[rows] = detect(local.x, rows, local.fluid_l, ~local.fluid_l, local.normal,
                                   self.physics.beta * self.physics.h)
        return exposed

    def _covered(self, state, local):
        """Owned particles with at least MIN_FLUID_NEIGHBOURS_OF_WALL fluid neighbours that are
        not on the free surface."""
        bulk_l = local.fluid_l & ~local.halo.extend(state["free_surface"])
        nbrs = local.neighbours
        count = np.bincount(nbrs.rows(), weights=bulk_l[nbrs.idx], minlength=state.n)
        return count >= MIN_FLUID_NEIGHBOURS_OF_WALL

    def _pressure(self, state, local, ops, v_star, dt):
        """Solve Lap p = rho div v* / dt; walls and inflow: dp/dn = (rho / dt) (v* - v_b).n with
        (v* - v_b).n = dt g.n; free surface: p = p0 + sigma kappa + 2 mu n.grad(v*).n; outflow:
        its prescribed pressure (kept in state p). In div v*, a wall carries its own velocity (at
        rest if no-slip, the tangential velocity of the fluid beside it if free-slip) plus the
        tangential part of the fluid's increment v* - v beside it: with the fluid's whole
        tangential v* on no-slip walls, the channel's fluid spread by 2.4% where the flow
        develops (the wall's velocity falling along it counted as compression); with the walls
        at rest also for the increment, a column at rest was 14% off hydrostatic."""
        ph = self.physics
        kind = state["kind"]
        g_normal = state["normal"] @ ph.gravity if self.has("gravity") else np.zeros(state.n)
        v_div = v_star
        if (kind != FLUID).any():
            v_div = self._boundaries_follow_fluid(state, local, state["v"], normal_part=None,
                                                  walls=not ph.no_slip) + \
                self._boundaries_follow_fluid(state, local, v_star - state["v"],
                                              normal_part=dt * g_normal)
        v_div_l = local.halo.extend(v_div)
        source = ph.rho / dt * ops.div(v_div_l)
        row_kind = np.full(state.n, INTERIOR, dtype=np.int8)
        row_kind[((kind == WALL) | (kind == INFLOW)) & local.active] = NEUMANN
        outflow = kind == OUTFLOW
        # Inactive rows are decoupled identity rows.
        row_kind[state["free_surface"] | outflow | ~local.active] = DIRICHLET
        dirichlet = np.where(outflow, state["p"], ph.p0)
        surface = state["free_surface"]
        if self.has("surface_tension"):
            dirichlet[surface] += ph.sigma * state["curvature"][surface]
        if self.has("viscosity") and surface.any():
            n = state["normal"][surface]
            grad = [g[surface] @ v_div_l for g in ops.gradient]  # d v / d x_a
            dirichlet[surface] += 2 * ph.mu * _normal_strain(grad, n)
        rows = poisson_rows(local.x, local.neighbours, ph.h, row_kind, state["normal"],
                            alpha=ph.alpha)
        rhs = rows.rhs(source, ph.rho * g_normal, dirichlet)
        system = PoissonSystem(coupling=rows.coupling, rhs=rhs, halo=local.halo)
        self.solver.prepare(system)
        p, info = self.solver.solve(system, state["p"])
        p[outflow] = dirichlet[outflow]  # exactly, so that the prescribed value never drifts
        return p, info


@dataclass
class LocalView:
    """One step's view of the particles: halo, local arrays, neighbours of the active ones."""

    halo: Halo
    x: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    neighbours: Neighbours
    active: np.ndarray
    fluid_l: np.ndarray
    _triangles: np.ndarray = None
    _fluid_weights: tuple = None
    _fluid_fit: "FluidFit" = None

    def fluid_weights(self, h, alpha):
        """(row, weight, row total) of the neighbour entries, the weight w(r) for fluid
        neighbours and 0 for the others, computed once per view (the walls' velocities for the
        viscous term and the divergence use them up to three times a step)."""
        if self._fluid_weights is None:
            nbrs = self.neighbours
            rows = nbrs.rows()
            d = self.x[nbrs.idx] - self.x[rows]
            w = weight((d * d).sum(axis=1) / h ** 2, alpha) * self.fluid_l[nbrs.idx]
            self._fluid_weights = (rows, w, np.bincount(rows, weights=w, minlength=nbrs.n_rows))
        return self._fluid_weights

    def fluid_neighbours(self, rows=None):
        """The neighbour lists with the fluid particles only (of the given rows only, a mask;
        the others left empty)."""
        nbrs = self.neighbours
        keep = self.fluid_l[nbrs.idx]
        if rows is not None:
            keep &= rows[nbrs.rows()]
        return nbrs.subset(keep)

    def fluid_fit(self, h, alpha, stencil_quality, weak):
        """The FluidFit of this view (computed once): rows whose fluid neighbourhood's quality
        (the stencils' min_eig where every neighbour is fluid) is below `weak` are not good."""
        if self._fluid_fit is None:
            nbrs = self.neighbours
            others = np.bincount(nbrs.rows(), weights=~self.fluid_l[nbrs.idx],
                                 minlength=nbrs.n_rows) > 0
            good = stencil_quality >= weak
            if others.any():  # the quality of the fluid part of the mixed neighbourhoods
                mixed = self.fluid_neighbours(others)
                quality = derivative_stencils(self.x, mixed, h, alpha=alpha,
                                              eig_floor=-1.0).min_eig
                good[others] = quality[others] >= weak
                nbrs = self.fluid_neighbours()
            self._fluid_fit = FluidFit(values=fit_values(self.x, nbrs, h, alpha=alpha),
                                       good=good)
        return self._fluid_fit

    def triangles(self):
        """The Delaunay triangles of the local particles (corner indices; none where all lie on
        a line), computed once: the diagnostics and particle management share them."""
        if self._triangles is None:
            try:
                self._triangles = Delaunay(self.x).simplices if len(self.x) >= 3 else None
            except QhullError:
                self._triangles = None
            if self._triangles is None:
                self._triangles = np.zeros((0, 3), dtype=np.int64)
        return self._triangles


@dataclass(frozen=True)
class FluidFit:
    """The second-order WLS fit of each owned particle's value through its fluid neighbours:
    values (n_owned x n_local, wls.fit_values) and good (rows whose fluid neighbourhood's
    moment matrix is not weak)."""

    values: object
    good: np.ndarray


def _normal_strain(grad, n):
    """n . (grad v) . n for grad[a][i] = d v / d x_a at particle i."""
    # (grad v)_{ba} = d v_b / d x_a; n_b (d v_b / d x_a) n_a
    return sum(n[:, a] * (grad[a] * n).sum(axis=1) for a in range(len(grad)))


def _row_slices(neighbours, rows):
    for i in rows:
        yield i, slice(neighbours.ptr[i] + i, neighbours.ptr[i + 1] + i), neighbours.ptr[i + 1] + i


def _zero_rows(ops, neighbours, rows):
    for i, entries, diag in _row_slices(neighbours, rows):
        for m in ops.gradient + [ops.laplacian]:
            m.data[entries] = 0.0
            m.data[diag] = 0.0


def _linear_fallback(ops, local, rows, ph):
    """Replace the rows' gradient by a weighted linear fit and drop their Laplacian."""
    nbrs = local.neighbours
    for i, entries, diag in _row_slices(nbrs, rows):
        j = nbrs.idx[nbrs.ptr[i]:nbrs.ptr[i + 1]]
        d = (local.x[j] - local.x[i]) / ph.h
        w = weight((d * d).sum(axis=1), ph.alpha)
        a = (d * w[:, None]).T @ d / max(w.sum(), 1e-300)
        ev = np.linalg.eigvalsh(a) if len(j) else np.zeros(2)
        coef = np.zeros((len(j), 2))
        if len(j) and ev[0] > ph.fallback_eigenvalue:
            coef = (w[:, None] * d) @ np.linalg.inv(a) / (w.sum() * ph.h)
        for axis, m in enumerate(ops.gradient):
            m.data[entries] = coef[:, axis]
            m.data[diag] = -coef[:, axis].sum()
        ops.laplacian.data[entries] = 0.0
        ops.laplacian.data[diag] = 0.0
