"""A run: the scene's particles, the projection steps to the end time, and the outputs
(diagnostics.csv, summary.json, particle snapshots). The numerical core below it knows nothing
of files; this module is the only one in the time loop that writes any."""
import csv
import json
import math
import os
import signal
import time

import numpy as np
from mpi4py import MPI

from . import __version__
from .diagnostics import COLUMNS, measure
from .geometry import (FLUID, INFLOW, OUTFLOW, WALL, _winding_inside, body_id_starts,
                       closed_loops, initial_particles, nearest_wall)
from .io import write_particles
from .io.checkpoint import read_checkpoint, write_checkpoint
from .io.xdmf import entries_from_files, write_index, write_single
from .parallel import RCB, first_given, global_max, migrate, owned_offset
from .management import Management
from .pressure import make_solver
from .scene import SceneError
from .stepper import STATE_FIELDS, Physics, State, Stepper
from .wls import DegenerateStencilError, derivative_stencils


VOLUME_COLLAPSE = 0.5  # a closed fluid measured below this fraction of its first volume stopped
PARTICLE_COUNTS = ("particles_added", "particles_removed", "particles_entered", "particles_left")


class RunStopped(RuntimeError):
    """A run that went wrong: the reason goes into summary.json."""


def physics_of(scene):
    f, p = scene.fluid, scene.particles
    no_slip = all(w.condition == "no-slip" for w in scene.walls)
    return Physics(rho=f["density"], mu=f["viscosity"], sigma=f["surface_tension"],
                   gravity=np.array(f["gravity"], dtype=np.float64), p0=f["ambient_pressure"],
                   h=p["smoothing_length"], spacing=p["spacing"], alpha=p["alpha"],
                   beta=p["surface_circle"], detect_every=p["detect_every"],
                   fallback_eigenvalue=p["fallback_eigenvalue"],
                   no_slip=no_slip, velocity_filter=p["velocity_filter"])


def management_of(scene):
    """The scene's particle management settings, or None where it is switched off."""
    m = scene.management
    if not m["enabled"]:
        return None
    return Management(every=m["every"], fill_gap=m["fill_gap"], fill_edge=m["fill_edge"],
                      merge_distance=m["merge_distance"])


def effects_of(comm, scene, state):
    """The scene's effects; the free surface only where some fluid is not enclosed by walls and
    boundaries joined into closed loops (collective)."""
    effects = scene.effects()
    closed = closed_loops([w.polyline for w in scene.walls + scene.boundaries])
    if closed:
        fluid = state["x"][state["kind"] == FLUID]
        enclosed = np.zeros(len(fluid), dtype=bool)
        for line in closed:
            enclosed |= _winding_inside(line, fluid)
        if comm.allreduce(bool(enclosed.all()), op=MPI.LAND):
            effects.remove("free_surface")
    return effects


def initial_state(comm, scene):
    """The scene's particles spread over comm by RCB, with its checks (collective)."""
    try:
        part, failure = initial_particles(scene, comm.rank, comm.size), None
    except SceneError as error:  # a body's expression not finite here: every rank stops
        part, failure = None, (error.where, error.message)
    failure = first_given(comm, failure)
    if failure is not None:
        raise SceneError(scene.path, *failure)
    n = len(part.ids)
    arrays = dict(part.arrays(),
                  free_surface=np.zeros(n, dtype=bool), curvature=np.zeros(n))
    _check_bodies(comm, scene, arrays)
    rcb = RCB.build(comm, arrays["x"])
    next_id = comm.allreduce(int(arrays["ids"].max()) + 1 if n else 0, op=MPI.MAX)
    return State(migrate(comm, rcb.owner(arrays["x"]), arrays), next_id=next_id), rcb


def _check_bodies(comm, scene, arrays):
    fluid = arrays["kind"] == FLUID
    count = comm.allreduce(int(fluid.sum()))
    if count == 0:
        raise SceneError(scene.path, "body", "the bodies hold no fluid particle (all lie within "
                                             "0.9 spacings of a wall, or are too small)")
    if scene.walls:
        behind, _, _ = nearest_wall(scene.walls, arrays["x"][fluid])
        worst = global_max(comm, behind, empty=-np.inf)
        if worst > 0:
            raise SceneError(scene.path, "body", f"fluid lies behind a wall (up to {worst:.3g} "
                                                 "beyond it): bodies must be on the walls' "
                                                 "fluid side (on the left walking along them)")


class Simulation:
    """The time loop over a scene (collective). Rank 0 writes the CSV, the summary and prints."""

    def __init__(self, comm, scene, solver=None, end_time=None, output=None, quiet=False,
                 restart=None):
        self.comm = comm
        self.scene = scene
        self.solver_name = solver or scene.pressure["solver"]
        self.end_time = scene.scene["end_time"] if end_time is None else end_time
        self.output = output or scene.output["directory"]
        self.quiet = quiet
        self.physics = physics_of(scene)
        self.next_output, self.snapshot_index, self.restarted = 0.0, 0, restart is not None
        self.particle_counts = dict.fromkeys(PARTICLE_COUNTS, 0)  # in this run
        self.initial_volume = None  # the fluid volume after the first step
        if restart is None:
            self.state, rcb = initial_state(comm, scene)
        else:
            self.state, rcb, meta = self._restart(restart)
        self.effects = effects_of(comm, scene, self.state)
        pressure = scene.pressure
        self.solver = make_solver(self.solver_name, comm, rtol=pressure["rtol"],
                                  max_iterations=pressure["max_iterations"],
                                  petsc_options=pressure["petsc_options"],
                                  stopping=pressure["stopping"],
                                  relaxation=pressure["relaxation"],
                                  sweep=pressure["sweep"])
        self.stepper = Stepper(comm, self.physics, self.effects, scene.walls, self.solver,
                               management_of(scene), boundaries=scene.boundaries,
                               body_starts=body_id_starts(scene))
        self.stepper.decomposition = rcb
        self._check_stencils()
        self._snapshots = []  # (time, file, datasets) of the snapshots written, for the index
        if restart is not None:
            self.stepper.laplacian_diagonal = meta["laplacian_diagonal"]
            self.initial_volume = float(meta.get("initial_volume", 0.0)) or None
            self.next_output, self.snapshot_index = meta["next_output"], int(meta["snapshot"])
            if comm.rank == 0:
                self._snapshots = entries_from_files(self.output, self.snapshot_index)

    def _restart(self, path):
        """(state, decomposition, meta) from a checkpoint (collective)."""
        try:
            arrays, meta, rcb = read_checkpoint(self.comm, path, STATE_FIELDS)
        except (OSError, KeyError) as error:
            raise SceneError(path, "", f"cannot be read as a checkpoint ({error})") from None
        # Checkpoints written before particle management have no next_id: any unused id does.
        next_id = int(meta["next_id"]) if "next_id" in meta else self.comm.allreduce(
            int(arrays["ids"].max()) + 1 if len(arrays["ids"]) else 0, op=MPI.MAX)
        state = State(arrays, time=float(meta["time"]), step=int(meta["step"]), next_id=next_id)
        return state, rcb, meta

    def checkpoint(self, state=None):
        """Write a checkpoint of `state` (the current one by default) (collective)."""
        state = state or self.state
        meta = {"time": state.time, "step": state.step, "next_id": state.next_id,
                "next_output": self.next_output,
                "snapshot": self.snapshot_index,
                "laplacian_diagonal": self.stepper.laplacian_diagonal or 0.0,
                "initial_volume": self.initial_volume or 0.0}
        return write_checkpoint(self.comm, self.output, state.arrays, meta,
                                self.stepper.decomposition, self.scene.checkpoint["keep"])

    def _check_stencils(self):
        """Every fluid particle must start with a full second-order neighbourhood (collective)."""
        st = self.stepper
        local = st._local_view(self.state)
        fluid = self.state["kind"] == FLUID
        try:
            ops = derivative_stencils(local.x, local.neighbours, self.physics.h,
                                      alpha=self.physics.alpha, ids=self.state["ids"],
                                      checked=fluid)
            message = None
        except DegenerateStencilError as error:
            message, ops = str(error), None
        messages = [m for m in self.comm.allgather(message) if m]
        local.halo.destroy()
        if messages:
            raise SceneError(self.scene.path, "particles", messages[0] + " (raise "
                             "smoothing_length or lower spacing)")
        diag = np.abs(ops.laplacian.diagonal()[fluid])
        st.laplacian_diagonal = global_max(self.comm, diag, empty=0.0)

    # -- time step ----------------------------------------------------------------------------

    def time_step(self):
        """min(cfl h / max speed, viscous, capillary, max_dt) or the fixed dt (collective)."""
        ph, t = self.physics, self.scene.time
        fluid = self.state["kind"] == FLUID
        speed = global_max(self.comm, np.linalg.norm(self.state["v"][fluid], axis=1), empty=0.0)
        limits = {"max_dt": t["max_dt"]}
        if speed > 0:
            limits["cfl"] = t["cfl"] * ph.h / speed
        if "viscosity" in self.effects and self.stepper.laplacian_diagonal:
            limits["viscous"] = t["viscous_factor"] * ph.rho / (ph.mu * self.stepper.laplacian_diagonal)
        if "surface_tension" in self.effects:
            limits["capillary"] = t["capillary_factor"] * math.sqrt(
                ph.rho * ph.h ** 3 / (2 * math.pi * ph.sigma))
        dt = min(limits.values())
        if t["dt"] is not None:
            dt = min(dt, t["dt"])
        return dt

    # -- the loop -----------------------------------------------------------------------------

    def run(self):
        """Step to the end time; returns the summary (collective). Every run ends with a
        checkpoint of its last good step."""
        comm = self.comm
        if comm.rank == 0:
            os.makedirs(os.path.join(self.output, "snapshots"), exist_ok=True)
        comm.Barrier()
        start = time.perf_counter()
        writer = _CsvWriter(comm, os.path.join(self.output, "diagnostics.csv"),
                            append=self.restarted)
        every = self.scene.output["every"]
        cadence = self.scene.checkpoint
        last_checkpoint = start
        end, steps = "completed", 0
        t_start = self.state.time
        good = self._copy_state()
        signals = _SignalFlag()
        try:
            while self.state.time < self.end_time - 1e-12 * self.end_time:
                if self.state.time >= self.next_output - 1e-12:
                    with self.stepper.timers("output"):
                        self._snapshot(self.snapshot_index)
                    self.snapshot_index += 1
                    self.next_output += every
                dt = min(self.time_step(), self.end_time - self.state.time)
                if dt < self.scene.time["min_dt"]:
                    raise RunStopped(f"dt {dt:.3g} fell below time.min_dt at step "
                                     f"{self.state.step}, t = {self.state.time:.6g}; "
                                     f"{self._culprit()}")
                info = self.stepper.step(self.state, dt)
                steps += 1
                with self.stepper.timers("diagnostics"):
                    row = self._row(dt, info, time.perf_counter() - start)
                    writer.write(row)
                self._check_health(row, info)
                good = self._copy_state()
                caught = comm.allreduce(signals.caught, op=MPI.MAX)
                if caught:
                    raise RunStopped(f"stopped by {signal.Signals(caught).name} after step "
                                     f"{self.state.step}, t = {self.state.time:.6g}")
                if self._checkpoint_due(cadence, last_checkpoint):
                    self.checkpoint()
                    last_checkpoint = time.perf_counter()
                if not self.quiet and comm.rank == 0 and (
                        self.state.time >= self.next_output - 1e-12 or steps == 1):
                    print(f"step {row['step']:6d}  t {row['time']:.5g}  dt {dt:.3g}  "
                          f"fluid {row['n_fluid']}  surface {row['n_free_surface']}  "
                          f"p-its {row['pressure_iterations']}  res {row['pressure_residual']:.1e}"
                          f"  max|v| {row['max_speed']:.3g}  wall {row['wall_seconds']:.1f} s"
                          f"  left ~{self._eta(row, t_start):.0f} s", flush=True)
            self._snapshot(self.snapshot_index)
            self.snapshot_index += 1
        except RunStopped as error:
            end = str(error)
        finally:
            writer.close()
            signals.restore()
        self.checkpoint(good)
        return self._summary(end, steps, time.perf_counter() - start)

    def _eta(self, row, t_start):
        """Wall seconds left at the average rate so far."""
        done = row["time"] - t_start
        return row["wall_seconds"] * (self.end_time - row["time"]) / done if done > 0 else 0.0

    def _copy_state(self):
        return State({k: v.copy() for k, v in self.state.arrays.items()}, time=self.state.time,
                     step=self.state.step, next_id=self.state.next_id)

    def _checkpoint_due(self, cadence, last):
        by_steps = cadence["every_steps"] and self.state.step % cadence["every_steps"] == 0
        minutes = cadence["every_minutes"]
        by_clock = minutes and (time.perf_counter() - last) / 60.0 >= minutes
        return bool(self.comm.allreduce(bool(by_steps or by_clock), op=MPI.LOR))

    def _row(self, dt, info, wall):
        row = measure(self.comm, self.state, self.stepper.last_local, self.physics)
        row.update(step=self.state.step, time=self.state.time, dt=dt,
                   n_free_surface=info.n_free_surface,
                   pressure_iterations=info.pressure_iterations,
                   pressure_residual=info.pressure_residual,
                   fallback_rows=info.fallback_rows, wall_seconds=wall)
        for name in PARTICLE_COUNTS:
            row[name] = getattr(info, name)
            self.particle_counts[name] += row[name]
        return row

    def _check_health(self, row, info):
        """Stop on non-finite values, an escaped particle, a solve that did not converge, or a
        closed fluid whose volume fell below half its first value (the cloud scattered)."""
        values = [row[c] for c in COLUMNS if c != "front_x"]
        if not all(math.isfinite(float(v)) for v in values):
            bad = [c for c in COLUMNS if c != "front_x" and not math.isfinite(float(row[c]))]
            raise RunStopped(f"non-finite {', '.join(bad)} at step {row['step']}, "
                             f"t = {row['time']:.6g}; {self._culprit()}")
        escaped = self._escaped()
        if escaped:
            raise RunStopped(f"{escaped} escaped every wall at step {row['step']}, "
                             f"t = {row['time']:.6g}")
        if self.initial_volume is None:
            self.initial_volume = row["volume"]
        open_flow = {"inflow", "outflow"} & set(self.effects)
        if not open_flow and row["volume"] < VOLUME_COLLAPSE * self.initial_volume:
            share = 100 * row["volume"] / self.initial_volume
            raise RunStopped(f"the fluid volume fell to {share:.0f}% of its first value at step "
                             f"{row['step']}, t = {row['time']:.6g} (the particles scattered); "
                             f"{self._culprit()}")
        if not info.pressure_converged:
            raise RunStopped(f"the pressure solver did not converge at step {row['step']}, "
                             f"t = {row['time']:.6g} (residual {info.pressure_residual:.2e}); "
                             f"{self._culprit()}")

    def _escaped(self):
        """'particle ID at (x, y)' for a fluid particle farther from the walls' bounding box than
        its size, or None (collective; None without walls)."""
        if not self.scene.walls:
            return None
        points = np.concatenate([np.array(w.polyline) for w in self.scene.walls])
        lo, hi = points.min(axis=0), points.max(axis=0)
        margin = (hi - lo).max()
        s = self.state
        x = s["x"]
        out = (s["kind"] == FLUID) & ((x < lo - margin) | (x > hi + margin)).any(axis=1)
        text = None
        if out.any():
            k = int(np.flatnonzero(out)[0])
            text = f"particle {int(s['ids'][k])} at ({x[k, 0]:.6g}, {x[k, 1]:.6g})"
        found = [t for t in self.comm.allgather(text) if t]
        return found[0] if found else None

    def _culprit(self):
        """'particle ID at (x, y), speed S': the fastest fluid particle, a non-finite one first
        (collective)."""
        s = self.state
        fluid = s["kind"] == FLUID
        speed = np.linalg.norm(s["v"], axis=1)
        speed = np.where(np.isfinite(speed) & np.isfinite(s["p"]), speed, np.inf)
        speed = np.where(fluid, speed, -1.0)
        k = int(np.argmax(speed)) if s.n else -1
        mine = (float(speed[k]) if k >= 0 else -2.0, self.comm.rank)
        best = self.comm.allreduce(mine, op=MPI.MAXLOC)
        text = None
        if self.comm.rank == best[1] and k >= 0:
            x = s["x"][k]
            text = f"particle {int(s['ids'][k])} at ({x[0]:.6g}, {x[1]:.6g}), speed {speed[k]:.3g}"
        return self.comm.bcast(text, root=best[1]) or "no fluid particle"

    def _snapshot(self, index):
        """Particles into snapshots/particles_NNNNN.h5 (all ranks) and the XDMF index that
        ParaView opens, particles.xdmf, with one XDMF file per snapshot beside it for tools
        that read single grids, such as meshio (rank 0). Vectors get a zero z, as ParaView
        wants."""
        s = self.state
        chosen = {"velocity": _xyz(s["v"]), "pressure": s["p"],
                  "free_surface": s["free_surface"].astype(np.int8),
                  "normal": _xyz(s["normal"]), "curvature": s["curvature"]}
        fields = {k: v for k, v in chosen.items() if k in self.scene.output["fields"]}
        fields.update(position=_xyz(s["x"]), kind=s["kind"], id=s["ids"],
                      rank=np.full(s.n, self.comm.rank, np.int32),
                      vertex=owned_offset(self.comm, s.n)[0] + np.arange(s.n, dtype=np.int64))
        name = f"particles_{index:05d}.h5"
        write_particles(self.comm, os.path.join(self.output, "snapshots", name), fields,
                        attributes={"time": s.time, "step": s.step})
        total = self.comm.allreduce(s.n)
        self._snapshots.append((s.time, f"snapshots/{name}",
                                {k: ((total,) + v.shape[1:], v.dtype) for k, v in fields.items()}))
        if self.comm.rank == 0:
            write_index(os.path.join(self.output, "particles.xdmf"), self._snapshots)
            time_, _, datasets = self._snapshots[-1]
            write_single(os.path.join(self.output, "snapshots", name.replace(".h5", ".xdmf")),
                         time_, name, datasets)

    def _summary(self, end, steps, wall):
        from .versions import petsc_version

        comm = self.comm
        kinds = self.state["kind"]
        summary = {
            "scene": self.scene.name, "ranks": comm.size,
            "particles": {"fluid": comm.allreduce(int((kinds == FLUID).sum())),
                          "wall": comm.allreduce(int((kinds == WALL).sum())),
                          "inflow": comm.allreduce(int((kinds == INFLOW).sum())),
                          "outflow": comm.allreduce(int((kinds == OUTFLOW).sum())),
                          **{k.replace("particles_", ""): v
                             for k, v in self.particle_counts.items()}},
            "steps": steps, "time": self.state.time,
            "solver": {"name": self.solver_name, "rtol": self.scene.pressure["rtol"],
                       "max_iterations": self.scene.pressure["max_iterations"],
                       "petsc_options": self.scene.pressure["petsc_options"]},
            "effects": list(self.effects),
            "stages": self.stepper.timers.totals(comm),
            "wall_seconds": comm.allreduce(wall, op=MPI.MAX),
            "versions": {"fpm-petsc": __version__, "PETSc": petsc_version()},
            "end": end,
        }
        if comm.rank == 0:
            with open(os.path.join(self.output, "summary.json"), "w") as f:
                json.dump(summary, f, indent=1)
        return summary


class _SignalFlag:
    """SIGINT and SIGTERM (Ctrl-C, a batch system's end of time) only set a flag: the run
    finishes its step, writes a checkpoint and stops cleanly. The handlers are put back after."""

    def __init__(self):
        self.caught = 0
        self._previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._catch)
            except ValueError:  # not the main thread: leave signals alone
                pass

    def _catch(self, number, frame):
        self.caught = int(number)

    def restore(self):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _xyz(vectors):
    """(n, 2) vectors as (n, 3) with z = 0."""
    return np.concatenate([vectors, np.zeros((len(vectors), 1))], axis=1)


class _CsvWriter:
    """diagnostics.csv, written by rank 0 one row per step (appended to after a restart)."""

    def __init__(self, comm, path, append=False):
        append = append and os.path.exists(path)
        self.file = open(path, "a" if append else "w", newline="") if comm.rank == 0 else None
        if self.file:
            self.writer = csv.DictWriter(self.file, fieldnames=COLUMNS, extrasaction="ignore")
            if not append:
                self.writer.writeheader()

    def write(self, row):
        if self.file:
            self.writer.writerow({k: (f"{v:.12g}" if isinstance(v, float) else v)
                                  for k, v in row.items()})

    def close(self):
        if self.file:
            self.file.close()
