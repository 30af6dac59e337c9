"""A run: set up (the scene's particles or a checkpoint's, the parts of the step, the pressure
solver), step to the end time (time step, step, diagnostics, outputs, health), end (the last
snapshot, a checkpoint of the last good step, summary.json). The numerical core below it knows
nothing of files; the outputs are io/'s."""
import sys
import time

import numpy as np

from . import __version__
from .diagnostics import Invariants, measure
from .effects import effect_names
from .geometry import KIND_NAMES
from .health import Health, RunStopped
from .io.checkpoint import Checkpoints
from .io.outputs import DiagnosticsFile, Snapshots, prepare_directory, write_summary
from .parallel import global_count, global_max
from .pressure import make_solver
from .scene import SceneError
from .signals import SignalFlag, signal_name
from .start import initial_state, restart_state, step_parts, weigh
from .stepper import Stepper
from .timers import StageTimers
from .timestep import TimeStepControl

PARTICLE_COUNTS = ("particles_added", "particles_removed", "particles_entered", "particles_left",
                   "particles_clamped")
LOOP_STAGES = ("diagnostics", "output")
# A fluid with more than half of its particles on the free surface is thinner than its
# stencils (a few spacings): the rotating square patch at L / dx = 40 and 60 passed it by
# omega t = 5.4 and 6.6 and lost 13% and 5% of its volume, at 80 it stayed at 47% and within
# 1.1%; no other hard case went above 36% (docs/stability.md).
THIN_SURFACE_SHARE = 0.5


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
        self.restarted = restart is not None
        meta = {}
        if restart is None:
            self.state, rcb = initial_state(comm, scene)
        else:
            self.state, rcb, meta = restart_state(comm, restart)
        self.physics, self.parts = step_parts(comm, scene, self.state, rcb)
        self.effects = effect_names(self.parts)
        self.timers = StageTimers()
        self.stepper = Stepper(comm, self.physics, self.parts, self._solver(), rcb, self.timers)
        message = None if self.restarted else self.stepper.check_stencils(self.state)
        if message:  # only the scene's first cloud is checked: a run's may hold lone droplets
            raise SceneError(scene.path, "particles",
                             message + " (raise smoothing_length or lower spacing)")
        weigh(comm, self.state, self.stepper.views.current(self.state), self.physics)
        for part in self.parts if self.restarted else ():
            part.restore(meta)
        self.time_step_control = TimeStepControl(comm, scene.time, self.physics.h, self.parts)
        self.health = Health(comm, self.parts, scene.time["min_dt"],
                             initial_volume=float(meta.get("initial_volume", 0.0)) or None)
        self.next_output = float(meta.get("next_output", 0.0))
        self.snapshots = Snapshots(comm, self.output, scene.output["fields"],
                                   count=int(meta.get("snapshot", 0)))
        self.checkpoints = Checkpoints(comm, self.output, scene.checkpoint)
        self.particle_counts = dict.fromkeys(PARTICLE_COUNTS, 0)  # in this run
        self.dissipated = float(meta.get("dissipated_energy", 0.0))  # int Phi dt so far
        self.viscous_work = float(meta.get("viscous_work", 0.0))  # the viscous steps' loss so far
        self.invariants = Invariants()
        self.geometry_every = scene.output["geometry_every"]
        self.geometry = None  # the last row's Delaunay column (the volume)
        self.accuracy = Accuracy()
        self._warned_thin = False
        g = scene.fluid["gravity"]
        self._energy_terms = dict(gravity=np.array(g) if any(g) else None,
                                  sigma=scene.fluid["surface_tension"])

    def _solver(self):
        pressure = self.scene.pressure
        return make_solver(self.solver_name, self.comm, rtol=pressure["rtol"],
                           max_iterations=pressure["max_iterations"],
                           petsc_options=pressure["petsc_options"], stopping=pressure["stopping"],
                           relaxation=pressure["relaxation"], sweep=pressure["sweep"])

    def stage_names(self):
        """The stages of a step and of the loop, in order."""
        return self.stepper.stage_names() + list(LOOP_STAGES)

    def time_step(self):
        """The next dt (collective)."""
        return self.time_step_control(self.state)

    def run(self):
        """Step to the end time; returns the summary (collective). Every run ends with a
        checkpoint of its last good step."""
        prepare_directory(self.comm, self.output)
        start = time.perf_counter()
        end, steps = "completed", 0
        good = self.state.copy()
        t_start = self.state.time
        every = self.scene.output["every"]
        with DiagnosticsFile(self.comm, self.output, append=self.restarted) as csv, \
                SignalFlag() as signals:
            try:
                while self.state.time < self.end_time - 1e-12 * self.end_time:
                    if self.state.time >= self.next_output - 1e-12:
                        with self.timers("output"):
                            self.snapshots.write(self.state)
                        self.next_output += every
                    dt = min(self.time_step(), self.end_time - self.state.time)
                    self.health.check_dt(self.state, dt)
                    info = self.stepper.step(self.state, dt)
                    steps += 1
                    with self.timers("diagnostics"):
                        row = self._row(dt, info, time.perf_counter() - start)
                        csv.write(row)
                    self.health.check_step(self.state, row, info)
                    self._warn_if_thin(row)
                    good = self.state.copy()
                    self._check_signals(signals)
                    if self.checkpoints.due(self.state.step):
                        self.checkpoint()
                    if self.state.time >= self.next_output - 1e-12 or steps == 1:
                        self._progress(row, t_start)
                self.snapshots.write(self.state)
            except RunStopped as error:
                end = str(error)
        self.checkpoint(good)
        return self._summary(end, steps, time.perf_counter() - start)

    def checkpoint(self, state=None):
        """Write a checkpoint of `state` (the current one by default) (collective)."""
        meta = {"next_output": self.next_output, "snapshot": self.snapshots.count,
                "initial_volume": self.health.initial_volume or 0.0,
                "dissipated_energy": self.dissipated, "viscous_work": self.viscous_work}
        for part in self.parts:
            meta.update(part.checkpoint_meta())
        return self.checkpoints.write(state or self.state, meta, self.stepper.decomposition)

    def _check_signals(self, signals):
        caught = int(global_max(self.comm, [signals.caught]))
        if caught:
            raise RunStopped(f"stopped by {signal_name(caught)} after step {self.state.step}, "
                             f"t = {self.state.time:.6g}")

    def _row(self, dt, info, wall):
        row = measure(self.comm, self.state, self.stepper.views.current(self.state),
                      self.physics, dissipation=info.dissipation, dt=dt,
                      viscous_work=info.viscous_work,
                      held=None if self._geometry_due() else self.geometry,
                      **self._energy_terms)
        self.geometry = {"volume": row["volume"], "lone_volume": row["lone_volume"]}
        self.dissipated += dt * row["dissipation_rate"]
        self.viscous_work += row.pop("viscous_work_step")
        row.update(step=self.state.step, time=self.state.time, dt=dt,
                   n_free_surface=info.n_free_surface,
                   pressure_iterations=info.pressure_iterations,
                   pressure_residual=info.pressure_residual,
                   viscous_iterations=info.viscous_iterations,
                   fallback_rows=info.fallback_rows, thin_rows=info.thin_rows,
                   extrapolating_rows=info.extrapolating_rows,
                   dissipated_energy=self.dissipated,
                   viscous_work=self.viscous_work,
                   divergence_max=info.divergence_max, divergence_rms=info.divergence_rms,
                   filter_damping=info.filter_damping, volume_corrected=info.volume_corrected,
                   wall_seconds=wall)
        for name in PARTICLE_COUNTS:
            row[name] = getattr(info, name)
            self.particle_counts[name] += row[name]
        self.invariants.update(row)
        self.accuracy.update(row)
        return row

    def _geometry_due(self):
        """Whether this row measures the Delaunay columns: every output.geometry_every steps,
        at a run's first row, before each snapshot and at the end (the same on every rank)."""
        return (self.geometry is None or self.state.step % self.geometry_every == 0
                or self.state.time >= self.next_output - 1e-12
                or self.state.time >= self.end_time - 1e-12 * self.end_time)

    def _warn_if_thin(self, row):
        """One warning on stderr (rank 0) the first time most of the fluid is on the free
        surface (THIN_SURFACE_SHARE): its volume and pressure are not resolved there. It reads
        the largest share so far (Accuracy's surface_share_max), which passes the bound at the
        first such row."""
        share = self.accuracy.values["surface_share_max"]
        if share <= THIN_SURFACE_SHARE or self._warned_thin:
            return
        self._warned_thin = True
        if self.comm.rank == 0:
            print(f"warning: at step {row['step']}, t = {row['time']:.6g}, {100 * share:.0f}% "
                  "of the fluid particles are on the free surface: the fluid is thinner than "
                  "its stencils (a few spacings) and its volume and pressure are not resolved "
                  "there; a smaller spacing resolves it (docs/stability.md)", file=sys.stderr,
                  flush=True)

    def _progress(self, row, t_start):
        """One progress line (rank 0, unless quiet): step, time, dt, particles, pressure, speed,
        wall time and the time left at the average rate so far."""
        if self.quiet or self.comm.rank != 0:
            return
        done = row["time"] - t_start
        left = row["wall_seconds"] * (self.end_time - row["time"]) / done if done > 0 else 0.0
        print(f"step {row['step']:6d}  t {row['time']:.5g}  dt {row['dt']:.3g}  "
              f"fluid {row['n_fluid']}  surface {row['n_free_surface']}  "
              f"p-its {row['pressure_iterations']}  res {row['pressure_residual']:.1e}"
              f"  max|v| {row['max_speed']:.3g}  wall {row['wall_seconds']:.1f} s"
              f"  left ~{left:.0f} s", flush=True)

    def particle_totals(self):
        """kind name -> number of particles over all ranks (collective)."""
        kinds = self.state["kind"]
        return {name: global_count(self.comm, kinds == k) for k, name in KIND_NAMES.items()}

    def _summary(self, end, steps, wall):
        from .versions import petsc_version

        pressure = self.scene.pressure
        summary = {
            "scene": self.scene.name, "ranks": self.comm.size,
            "particles": {**self.particle_totals(),
                          **{k.replace("particles_", ""): v
                             for k, v in self.particle_counts.items()}},
            "steps": steps, "time": self.state.time,
            "solver": {"name": self.solver_name, "rtol": pressure["rtol"],
                       "max_iterations": pressure["max_iterations"],
                       "petsc_options": pressure["petsc_options"]},
            "effects": self.effects,
            "stages": self.timers.totals(self.comm),
            "invariants": self.invariants.summary(),
            "accuracy": self.accuracy.summary(),
            "wall_seconds": global_max(self.comm, [wall]),
            "versions": {"fpm-petsc": __version__, "PETSc": petsc_version()},
            "end": end,
        }
        write_summary(self.comm, self.output, summary)
        return summary


class Accuracy:
    """How accurate the run was, without a reference (for summary.json): the largest and the
    mean RMS of the divergence the projection leaves (|div v| dt, a step's relative volume
    error), the largest true residual of the pressure solves, the most fallback stencil rows and
    thin-fluid Dirichlet rows of a step, the most pressure rows that took the fallback row for
    extrapolating, the largest share of sum |v|^2 the velocity filter took
    in a step, the largest share of the fluid particles on the free surface."""

    def __init__(self):
        self.steps = 0
        self.values = {"divergence_max": 0.0, "divergence_rms_mean": 0.0,
                       "pressure_residual_max": 0.0, "fallback_rows_max": 0,
                       "thin_rows_max": 0, "extrapolating_rows_max": 0,
                       "filter_damping_max": 0.0,
                       "surface_share_max": 0.0}

    def update(self, row):
        v = self.values
        self.steps += 1
        v["divergence_max"] = max(v["divergence_max"], row["divergence_max"])
        v["divergence_rms_mean"] += (row["divergence_rms"] - v["divergence_rms_mean"]) / self.steps
        v["pressure_residual_max"] = max(v["pressure_residual_max"], row["pressure_residual"])
        v["fallback_rows_max"] = max(v["fallback_rows_max"], row["fallback_rows"])
        v["thin_rows_max"] = max(v["thin_rows_max"], row["thin_rows"])
        v["extrapolating_rows_max"] = max(v["extrapolating_rows_max"], row["extrapolating_rows"])
        v["filter_damping_max"] = max(v["filter_damping_max"], row["filter_damping"])
        v["surface_share_max"] = max(v["surface_share_max"],
                                     row["n_free_surface"] / max(row["n_fluid"], 1))

    def summary(self):
        return dict(self.values)
