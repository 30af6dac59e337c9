"""The projection step (Chorin; Tiwari & Kuhnert eqs. 6-10), composed from the scene's parts.

    1. move                x^{n+1} = x^n + dt v^n
    2. on the new positions: distribute, ghosts and neighbours, free surface, curvature,
       which boundary particles take part, the WLS stencils
    3. intermediate        v* = v^n + dt (nu Lap v^n + g)
    4. pressure            Lap p = rho div v* / dt; dp/dn = rho g . n on walls and inflow,
                           p = p0 + sigma kappa + 2 mu n . grad(v*) . n on the free surface
    5. correction          v^{n+1} = v* - dt grad p / rho

The parts (effects/) add what the scene calls for at each of these points (effects/base.py
lists the hooks); the step's own stages are move, distribute, neighbours, stencils, pressure
and correction. Each stage is timed (wall seconds) and is a PETSc log stage for -log_view.
"""
from dataclasses import dataclass

import numpy as np

from .diagnostics import VOLUME_EDGE
from .geometry import FLUID, load_weights
from .kernels.taylor import linear_fits, value_weights
from .neighbours import row_entries
from .parallel import (RCB, first_given, global_count, global_counts, global_max, global_sum,
                       migrate, needs_rebalance)
from .pressure import PoissonSystem
from .view import LocalView
from .wls import (DIRICHLET, INTERIOR, DegenerateStencilError, derivative_stencils,
                  poisson_rows)

# The points of a step, in order; the step's own stages among them.
PHASES = ("before_move", "move", "after_move", "distribute", "neighbours", "shape", "inactive",
          "stencils", "accelerate", "pressure", "correction", "after_correction")
# A cloud where more than this share of the fluid starts below the fallback threshold (a linear
# gradient, no Laplacian) is refused: the paper's and the hard cases start at 4% at most, a
# filament two particles thick at 100% (docs/stability.md, "Degenerate clouds").
MAX_START_FALLBACK_SHARE = 0.25
# A pressure row whose coefficients sum to more than this in magnitude (sum_j |C_ij|; the
# fluid's rows: median 1.000, 99.9th percentile 1.01-1.10 in the dam breaks) extrapolates
# from a one-sided or sparse neighbourhood and takes the robust fallback row
# (_interpolation_rows): such rows beside the floor under the splash gave their particles
# -5e4 to -6e5 Pa and kicks to 24-160 m/s (docs/design-notes.md, "Pressure rows that
# extrapolate"). Every interior row; a wall's Neumann row only beside the free surface
# (_beside_surface).
MAX_COUPLING_SUM = 1.5
OWN_STAGES = ("move", "distribute", "neighbours", "stencils", "pressure", "correction")


def stage_order(parts):
    """The stages of a step with these parts (instances or classes), in step order."""
    names = []
    for phase in PHASES:
        found = [phase] if phase in OWN_STAGES else [p.stages[phase] for p in parts
                                                     if phase in p.stages]
        names += [name for name in found if name not in names]
    return names


@dataclass
class StepInfo:
    """What a step reports to the diagnostics."""

    pressure_iterations: int = 0
    pressure_residual: float = 0.0
    pressure_converged: bool = True
    viscous_iterations: int = 0  # of the implicit viscous solve (0: explicit viscosity)
    n_free_surface: int = 0
    fallback_rows: int = 0
    thin_rows: int = 0  # fluid too thin to hold a pressure: Dirichlet rows off the surface
    extrapolating_rows: int = 0  # pressure rows given the fallback for sum |C_ij| alone
    particles_added: int = 0  # by management (fills)
    particles_removed: int = 0  # by management (merges)
    particles_entered: int = 0  # through inflow boundaries
    particles_left: int = 0  # through outflow boundaries
    particles_clamped: int = 0  # pushed back from a wall
    filter_damping: float = 0.0  # the share of the fluid's sum |v|^2 the velocity filter took
    divergence_max: float = 0.0  # of |div v| dt over the fluid after the correction
    divergence_rms: float = 0.0
    dissipation: float = None  # this rank's sum of (m / rho) 2 mu D : D (viscosity), or None
    viscous_work: float = 0.0  # this rank's share of the kinetic energy the viscous step took
    volume_corrected: float = 0.0  # the dilatation c the volume correction gave the fluid

    def count(self, counts):
        for name, number in counts.items():
            setattr(self, name, getattr(self, name) + number)


class Stepper:
    """One projection step at a time over the owned particles of this rank (collective)."""

    def __init__(self, comm, physics, parts, solver, decomposition, timers):
        self.comm = comm
        self.physics = physics
        self.parts = tuple(parts)
        self.solver = solver
        self.timers = timers
        self._decomposition = decomposition
        self.views = _Views(self)
        # ghosts as far as the stencils, the parts and the diagnostics' triangles reach
        self.halo_width = max([physics.h, VOLUME_EDGE * physics.spacing]
                              + [part.halo_width() for part in self.parts])

    @property
    def decomposition(self):
        return self._decomposition

    def stage_names(self):
        return stage_order(self.parts)

    def part(self, name):
        """The part called `name`, or None where the scene has none."""
        return next((p for p in self.parts if p.name == name), None)

    def _each(self, hook, *args):
        """Call the hook of every part in order, each timed in its stage; returns the values."""
        values = []
        for part in self.parts:
            stage = part.stages.get(hook)
            if stage is None:
                values.append(getattr(part, hook)(*args))
                continue
            with self.timers(stage):
                values.append(getattr(part, hook)(*args))
        return values

    def step(self, state, dt):
        """Advance `state` by dt in place; returns the StepInfo (collective).

        The paper's step (projection = "euler") moves the particles with v^n and projects at
        x^{n+1}: with an exact projection |v^{n+1}|^2 = |v*|^2 - dt^2 |grad p / rho|^2, an
        energy loss first order in dt (the Taylor-Green vortex's 2.7% at t = 0.2 at 50
        across, docs/validation.md). The midpoint step (projection = "midpoint") moves half a
        step, x^{n+1/2} = x^n + dt v^n / 2, projects there with dt / 2,
        v^{n+1/2} = P (v^n + dt nu Lap v^n / 2), reflects, v^{n+1} = 2 v^{n+1/2} - v^n, and
        moves the second half, x^{n+1} = x^{n+1/2} + dt v^{n+1} / 2: second order, and with
        an orthogonal projection the pressure would do no work (|v^{n+1}| = |v^n|); the WLS
        projection is not orthogonal, and an inviscid vortex lost 1.2% of its energy in 5
        midpoint steps against 8.1% in the paper's (tests/test_midpoint.py)."""
        info = StepInfo()
        for counts in self._each("before_move", state, self.views):
            info.count(counts)
        half = self.physics.midpoint
        self._move(state, 0.5 * dt if half else dt, info)
        view, ops, info.fallback_rows = self.geometry(state)
        if half:
            v_n = state["v"].copy()
            self.advance_velocity(state, view, ops, 0.5 * dt, info)
            state.arrays["v"] = 2.0 * state["v"] - v_n
            self._move(state, 0.5 * dt, info)
            moved = True
        else:
            moved = self.advance_velocity(state, view, ops, dt, info)  # a part moved them
        self._each("report", state, info)
        if moved:
            view.destroy()  # the next view is of the particles' new places
        else:
            self.views.keep(view)  # the positions do not move until the next step
        state.time += dt
        state.step += 1
        return info

    def _move(self, state, dt, info):
        """x += dt v (walls are at rest), then the parts' after_move (the walls' push-back, the
        periodic wrap); the views of the old positions are forgotten."""
        with self.timers("move"):
            state.arrays["x"] += dt * state["v"]
        for counts in self._each("after_move", state):
            info.count(counts)
        self.views.forget()

    def geometry(self, state, stencils=True):
        """Everything that depends on the positions only: distribution, ghosts, neighbours, the
        parts' shapes (free surface, curvature), the boundary particles that take part, and
        (with `stencils`) the derivative operators (collective). Returns (view, operators,
        fallback rows over all ranks); no operators without `stencils`."""
        with self.timers("distribute"):
            self._distribute(state)
        with self.timers("neighbours"):
            view = LocalView.build(self.comm, self._decomposition, state, self.physics.h,
                                   self.halo_width, self.physics.domain)
        self._each("shape", state, view)
        inactive = [mask for mask in self._each("inactive", state, view) if mask is not None]
        if inactive:
            view.deactivate(np.logical_or.reduce(inactive))
        if not stencils:
            return view, None, 0
        with self.timers("stencils"):
            ops, fallback_rows = self._stencils(view)
            self._each("on_stencils", state, view, ops)
        return view, ops, fallback_rows

    def advance_velocity(self, state, view, ops, dt, info, release=True):
        """v* = v + dt (nu Lap v + g), the pressure, v = v* - dt grad p / rho, with the positions
        as they are (collective). With `release` the operators' Laplacian goes once v* is made
        (ops.release_laplacian: 7% of the peak memory at 1e6 particles); without it the same
        operators can advance again. Returns whether a part then moved the particles (the
        volume correction), which makes the view stale."""
        flow = Flow(state, view, ops, dt, self.physics, self.parts)
        self._each("accelerate", flow)
        if release:
            ops.release_laplacian()
        with self.timers("pressure"):
            p, solve, info.extrapolating_rows = self._pressure(flow)
        with self.timers("correction"):
            grad_p = ops.grad(view.extend(p))
            v = flow.v_star - dt / self.physics.rho * grad_p
            state.arrays["v"] = np.where(flow.fluid[:, None], v, state["v"])
            state.arrays["p"] = p
        self._each("after_correction", flow)
        info.pressure_iterations, info.pressure_residual = solve.iterations, solve.residual
        info.pressure_converged = solve.converged
        info.divergence_max, info.divergence_rms = self._divergence_left(flow)
        return flow.displaced

    def _divergence_left(self, flow):
        """(max, RMS) over the fluid of |div v| dt after the correction: the relative volume
        error the step leaves, with the boundary particles carrying what they would carry into
        div v* of a step that ends here (no increment, no body force) (collective)."""
        after = Flow(flow.state, flow.view, flow.ops, flow.dt, self.physics, self.parts,
                     body_force=False)  # v* = the new velocity, no increment
        div = np.abs(flow.ops.div(after.divergence_velocity_l())[flow.fluid]) * flow.dt
        n = global_count(self.comm, flow.fluid)
        return (global_max(self.comm, div, empty=0.0),
                float(np.sqrt(global_sum(self.comm, div @ div) / max(n, 1))))

    def check_stencils(self, state):
        """Every fluid particle must start with a full second-order neighbourhood: the first
        degenerate one (in rank order) as a sentence, or None; the parts see the operators
        (collective)."""
        view = LocalView.build(self.comm, self._decomposition, state, self.physics.h,
                               self.halo_width, self.physics.domain)
        fluid = state["kind"] == FLUID
        try:
            ops = derivative_stencils(view.x, view.neighbours, self.physics.h,
                                      alpha=self.physics.alpha, ids=state["ids"], checked=fluid,
                                      eig_cap=self.physics.fallback_eigenvalue)
            message = None
        except DegenerateStencilError as error:
            ops, message = None, str(error)
        message = first_given(self.comm, message)
        if message is None:
            message = self._weak_start(ops, fluid)
        if message is None:
            self._each("on_stencils", state, view, ops)
        view.destroy()
        return message

    def _weak_start(self, ops, fluid):
        """A sentence where more than MAX_START_FALLBACK_SHARE of the fluid would start on the
        linear fallback, else None (collective)."""
        threshold = self.physics.fallback_eigenvalue
        weak = global_count(self.comm, fluid & (ops.min_eig < threshold))
        n = global_count(self.comm, fluid)
        if weak <= MAX_START_FALLBACK_SHARE * n:
            return None
        return (f"{weak} of the {n} fluid particles ({weak / n:.0%}) start without a "
                f"second-order neighbourhood (the smallest eigenvalue of their moment matrix is "
                f"below the fallback threshold {threshold:g}; at most "
                f"{MAX_START_FALLBACK_SHARE:.0%} may): the cloud is too thin or too sparse "
                f"for its smoothing length")

    def _distribute(self, state):
        weights = load_weights(state["kind"])
        if needs_rebalance(self.comm, weights.sum()):
            self._decomposition = RCB.build(self.comm, state["x"], weights)
        state.arrays = migrate(self.comm, self._decomposition.owner(state["x"]), state.arrays)

    def _stencils(self, view):
        """Derivative operators with the robust fallback (docs/method.md): rows whose
        normalised moment matrix has its smallest eigenvalue below the fallback threshold get a
        linear gradient and no Laplacian (no gradient either where even that is degenerate);
        the rows of inactive particles are zero."""
        ph = self.physics
        ops = derivative_stencils(view.x, view.neighbours, ph.h, alpha=ph.alpha, eig_floor=-1.0,
                                  eig_cap=ph.fallback_eigenvalue)
        weak = np.flatnonzero((ops.min_eig < ph.fallback_eigenvalue) & view.active)
        _linear_fallback(ops, view, weak, ph)
        _zero_rows(ops, np.flatnonzero(~view.active))
        return ops, global_count(self.comm, len(weak))

    def _pressure(self, flow):
        """Solve Lap p = rho div v* / dt with the rows the parts set: Neumann rows
        dp/dn = (rho / dt) (v* - v_b) . n = rho a . n (a the body force), Dirichlet rows with
        their values (p0 by default); the rows of inactive particles are decoupled identity
        rows. Without a Dirichlet row among the active ones (a periodic box without free
        surface) the pressure is pinned: mean zero over the active rows. Rows whose stencil is
        weak or whose fit extrapolates (coupling_sum above MAX_COUPLING_SUM: interior rows, and
        Neumann rows beside the free surface) take the robust fallback row. Returns (p,
        SolveInfo, how many rows took it for extrapolating alone) (collective)."""
        ph, state, view = self.physics, flow.state, flow.view
        v_div_l = flow.divergence_velocity_l()
        conditions = PressureConditions.interior(state.n, ph.p0)
        self._each("pressure_conditions", flow, conditions)
        conditions.row_kind[~view.active] = DIRICHLET
        source = ph.rho / flow.dt * flow.ops.div(v_div_l)
        rows = poisson_rows(view.x, view.neighbours, ph.h, conditions.row_kind, state["normal"],
                            alpha=ph.alpha)
        held = conditions.row_kind != DIRICHLET
        weak_stencil = (flow.ops.min_eig < ph.fallback_eigenvalue) & held
        extrapolating = ((rows.coupling_sum > MAX_COUPLING_SUM) & held & ~weak_stencil
                         & ((conditions.row_kind == INTERIOR) | _beside_surface(state, view)))
        _interpolation_rows(rows, view, np.flatnonzero(weak_stencil | extrapolating), ph)
        rhs = rows.rhs(source, ph.rho * flow.normal_acceleration, conditions.dirichlet)
        fixed, extrapolated = global_counts(self.comm, [~held & view.active, extrapolating])
        system = PoissonSystem(coupling=rows.coupling, rhs=rhs, halo=view.halo,
                               floating=None if fixed else view.active.copy())
        self.solver.prepare(system)
        p, solve = self.solver.solve(system, state["p"])
        self._expansion(flow, system, rows)
        self.solver.release()
        p[conditions.exact] = conditions.dirichlet[conditions.exact]
        return p, solve, extrapolated

    def _expansion(self, flow, system, rows):
        """Where a part asks the fluid to dilate by the share c of its volume (the volume
        correction): psi of Lap psi = c on the fluid's rows with the step's own rows and solver,
        psi = 0 on the Dirichlet rows, dpsi/dn = 0 on the Neumann ones, and
        flow.displacement = grad psi, whose divergence is c; None where that solve did not
        converge (collective)."""
        shares = [c for c in (part.expansion(flow) for part in self.parts) if c is not None]
        if not shares:
            return
        n = flow.state.n
        # the same matrix (both solvers read the right side afresh at each solve)
        system.rhs = rows.rhs(np.where(flow.fluid, sum(shares), 0.0), np.zeros(n), np.zeros(n))
        psi, solve = self.solver.solve(system, np.zeros(n), counted=False)
        if solve.converged:  # else nothing moves this time
            flow.displacement = flow.ops.grad(flow.view.extend(psi))


@dataclass
class PressureConditions:
    """The rows of the pressure equation of the owned particles: their kind (INTERIOR, NEUMANN,
    DIRICHLET), the Dirichlet values, and the rows whose pressure is set to its Dirichlet value
    exactly after the solve."""

    row_kind: np.ndarray
    dirichlet: np.ndarray
    exact: np.ndarray

    @classmethod
    def interior(cls, n, p0):
        return cls(row_kind=np.full(n, INTERIOR, dtype=np.int8), dirichlet=np.full(n, p0),
                   exact=np.zeros(n, dtype=bool))


class Flow:
    """One step's fields on the new positions, as the parts see them: the state, the view, the
    derivative operators, dt, v* (built up by the parts' accelerations), the body force along
    each particle's normal, and what the boundary particles carry into the viscous term and
    into div v*."""

    def __init__(self, state, view, ops, dt, physics, parts, body_force=True):
        self.state, self.view, self.ops, self.dt = state, view, ops, dt
        self.physics = physics
        self._parts = parts
        self.fluid = state["kind"] == FLUID
        self.v_n = state["v"]  # the velocities the step starts from (the correction replaces them)
        self.v_star = state["v"].copy()
        forces = [a for a in (p.normal_acceleration(state) for p in parts if body_force)
                  if a is not None]
        self.normal_acceleration = sum(forces) if forces else np.zeros(state.n)
        self._means = {}
        self._v_div_l = None
        self.displacement = None  # grad psi where a part asked for an expansion
        self.displaced = False  # a part moved the particles after the correction

    def fluid_mean(self, of):
        """The weighted mean over each owned boundary particle's fluid neighbours of the
        velocity (`of` = "velocity") or of this step's increment v* - v ("increment"), computed
        once (0 on fluid particles; collective: every rank asks for the same)."""
        if of not in self._means:
            values = self.state["v"] if of == "velocity" else self.v_star - self.state["v"]
            self._means[of] = self.view.fluid_mean(self.view.extend(values), self.physics.h,
                                                   self.physics.alpha)
        return self._means[of]

    def viscous_velocity_l(self):
        """The local velocities of the viscous term: the fluid's, and what the parts give their
        boundary particles (at rest unless a part says otherwise) (collective)."""
        v = np.where(self.fluid[:, None], self.state["v"], 0.0)
        for part in self._parts:
            part.viscous_velocity(self, v)
        return self.view.extend(v)

    def divergence_velocity_l(self):
        """The local velocities whose divergence is the pressure's source: v* on the fluid, what
        the parts give their boundary particles (computed once; collective)."""
        if self._v_div_l is None:
            v_div = self.v_star.copy()
            for part in self._parts:
                part.divergence_velocity(self, v_div)
            self._v_div_l = self.view.extend(v_div)
        return self._v_div_l


class _Views:
    """The view of the positions as they are, for the parts that change particles before they
    move: the last step's view (its positions have not moved since), or one computed when
    asked; forgotten (its halo freed) when the particles change."""

    def __init__(self, stepper):
        self._stepper = stepper
        self._view = None

    def current(self, state):
        if self._view is None:
            self._view = self._stepper.geometry(state, stencils=False)[0]
        return self._view

    def keep(self, view):
        self.forget()
        self._view = view

    def forget(self):
        if self._view is not None:
            self._view.destroy()
        self._view = None


def _zero_rows(ops, rows):
    """Zero the operators' rows `rows` (their neighbour entries and diagonals), found from the
    rows' own offsets (not a mask over every entry: 10 -> 1 ms a step at 1e5 particles)."""
    if not len(rows):
        return
    entries, _ = row_entries(ops.laplacian.indptr, rows)  # every operator has this layout
    for m in ops.gradient + [ops.laplacian]:
        m.data[entries] = 0.0


def _beside_surface(state, view):
    """Owned rows with a free-surface particle among their neighbours (collective). A wall's
    Neumann row whose fit extrapolates takes the fallback row only there, under a splash: where
    the wall meets an inflow or outflow its rows extrapolate across the open end (sum |C_ij|
    1.78-1.92 in the channel) and the fitted row keeps the channel's profile error at 1.25%
    against 1.70% (docs/design-notes.md, "Pressure rows that extrapolate")."""
    return view.count_neighbours(view.extend(state["free_surface"]) & view.fluid_l) > 0


def _interpolation_rows(rows, view, weak, ph):
    """The robust fallback of the pressure rows (docs/method.md): a row whose neighbourhood is
    too weak for the second-order fit with its constraint rows (the stencils' fallback rows)
    says that p_i is the weighted linear fit of its neighbours' pressures (the weighted mean
    where even that is degenerate), with no source: as their stencils drop the Laplacian, the
    equation is not imposed there. Measured: in a metre-scale dam break's splash at a wall, such
    a row with 5 neighbours had coefficients up to 8.8 (sum of |c| 17.9), its pressure went to
    -2.2e6 Pa and the next step's speeds to 168 m/s."""
    nbrs = view.neighbours
    coupling = rows.coupling
    entries, owner = nbrs.entries(weak)
    j, i = nbrs.idx[entries], weak[owner]
    d = (view.x[j] - view.x[i]) / ph.h
    coupling.data[entries] = value_weights(d, owner, len(weak), ph.alpha,
                                           ph.fallback_eigenvalue)  # coupling's CSR is nbrs'
    rows.c_lap[weak] = 0.0
    rows.c_neu[weak] = 0.0


def _linear_fallback(ops, view, rows, ph):
    """Replace the rows' gradient by a weighted linear fit (none where even that is degenerate)
    and drop their Laplacian."""
    nbrs = view.neighbours
    entries, owner = nbrs.entries(rows)
    j, i = nbrs.idx[entries], rows[owner]
    coef, _ = linear_fits((view.x[j] - view.x[i]) / ph.h, owner, len(rows), ph.alpha,
                          ph.fallback_eigenvalue, constant=False)
    coef /= ph.h
    position = entries + i  # the operators' layout: each row's neighbours, then its diagonal
    diagonal = nbrs.ptr[rows + 1] + rows
    for axis, m in enumerate(ops.gradient):
        m.data[position] = coef[:, axis]
        m.data[diagonal] = -np.bincount(owner, weights=coef[:, axis], minlength=len(rows))
    ops.laplacian.data[position] = 0.0
    ops.laplacian.data[diagonal] = 0.0
