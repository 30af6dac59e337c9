#!/usr/bin/env python3
"""The cost of a whole step: the paper's dam break (cases/dam_break.toml) scaled to N particles.

The spacing is scaled so that the scene holds about N particles (fluid and wall), h = 3
spacings, the random layout of the case. Each (N, ranks) runs as its own `mpirun -n R` job of
this script: the run is set up, a few warm-up steps are taken, then `--steps` steps of the
run's loop (time step, step, diagnostics row, health check, the copy of the last good state),
then `--snapshots` snapshots. Per stage it records the wall and the CPU seconds per step
(CPU = time.process_time, what a loaded machine does not inflate), the CPU microseconds per
particle per step (the sum over the ranks: core-microseconds), the peak RSS per particle (the
sum of the ranks' peaks), the pressure iterations and preconditioner set-ups of each step, and
the output's seconds and bytes per snapshot.

    .venv/bin/python scripts/bench_step.py --particles 1e4 4e4 1.6e5 --ranks 1 2 \
        --output out/bench_step

writes out/bench_step/bench_step.json (one record per job, appended to what is there) and
bench_step.md (a table per job and a summary). Extra PETSc options for the worker (e.g.
-fpm_pressure_reuse_preconditioner 0) follow `--petsc`. With `--trace-memory` the worker runs
under tracemalloc and each stage's table row adds the traced memory (NumPy's arrays and
Python's objects, not PETSc's nor hypre's) at the start of its block with the highest peak and
that peak, on the rank with the highest (tracing slows the step: read the times from a run
without it).

Each record also holds the floor the libraries set under the memory (issue 11's target 4):
the peak RSS of the process before the scene is built (Python, NumPy, SciPy, PETSc, MPI), the
largest pressure matrix PETSc held in a step (the CSR of I - C: 8 bytes an entry and 4 for its
column, 4 a row), and the kept BoomerAMG set-up (hypre's copy of its matrix and its levels: the
heap in use that freeing it gives back, after the measured steps; glibc's mallinfo2), each
summed over the ranks.
"""
import argparse
import cProfile
import ctypes
import json
import os
import pstats
import re
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc

CASE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "cases", "dam_break.toml")
FLUID_AREA, WALL_LENGTH = 0.1 * 0.2, 0.4 + 0.6 + 0.4  # of the case: N(s) ~ A / s^2 + L / s
LOOP_STAGES = ("time_step", "diagnostics", "health", "loop_copy")


def _arguments():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=float, nargs="+", default=[1e4, 4e4, 1.6e5])
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=10, help="measured steps")
    parser.add_argument("--warmup", type=int, default=3, help="steps before the measured ones")
    parser.add_argument("--snapshots", type=int, default=2, help="snapshots written after them")
    parser.add_argument("--h-factor", type=float, default=3.0, help="h in spacings")
    parser.add_argument("--output", default="out/bench_step")
    parser.add_argument("--label", default="", help="a name for these runs in the records")
    parser.add_argument("--trace-memory", action="store_true",
                        help="each stage's peak of traced (NumPy and Python) memory")
    parser.add_argument("--profile", action="store_true",
                        help="the measured steps under cProfile: the seconds in compiled code "
                             "(the project's kernels, PETSc and hypre, NumPy and SciPy) and in "
                             "Python")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--petsc", nargs=argparse.REMAINDER, default=[],
                        help="PETSc options for the workers (the rest of the line)")
    return parser.parse_args()


def spacing_for(n):
    """The spacing s at which the dam break holds about n particles: n = A / s^2 + L / s."""
    return (WALL_LENGTH + (WALL_LENGTH ** 2 + 4 * n * FLUID_AREA) ** 0.5) / (2 * n)


def scaled_scene(n, h_factor, directory):
    """The dam break's Scene with about n particles (spacing scaled, h = h_factor spacings)."""
    from fpm_petsc.scene import parse

    with open(CASE) as f:
        text = f.read()
    s = spacing_for(n)
    text = re.sub(r"(?m)^spacing = .*$", f"spacing = {s!r}", text)
    text = re.sub(r"(?m)^smoothing_length = .*$", f"smoothing_length = {h_factor * s!r}", text)
    text = re.sub(r'(?m)^directory = .*$', f"directory = {json.dumps(directory)}", text)
    return parse(text, CASE)


def loop_step(sim):
    """One pass of the run's loop (Simulation.run) without snapshots and checkpoints, the loop's
    own work timed in LOOP_STAGES; returns the StepInfo. The snapshot times pass as in a run
    (none is written), so that the diagnostics measure their geometry at the run's cadence."""
    while sim.state.time >= sim.next_output - 1e-12:
        sim.next_output += sim.scene.output["every"]
    with sim.timers("time_step"):
        dt = sim.time_step()
        sim.health.check_dt(sim.state, dt)
    info = sim.stepper.step(sim.state, dt)
    with sim.timers("diagnostics"):
        row = sim._row(dt, info, 0.0)
    with sim.timers("health"):
        sim.health.check_step(sim.state, row, info)
    with sim.timers("loop_copy"):
        sim.state.copy()  # the loop keeps the last good state
    return info


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kilobytes


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def heap_in_use_bytes():
    """The bytes malloc has handed out and not taken back (glibc's mallinfo2: the arenas'
    allocated blocks and the mapped ones); None where the C library has no mallinfo2."""
    try:
        mallinfo2 = ctypes.CDLL(None).mallinfo2
    except AttributeError:
        return None
    mallinfo2.restype = _MallInfo2
    info = mallinfo2()
    return info.uordblks + info.hblkhd


def count_matrix_bytes(solver, largest):
    """Wrap `solver.prepare` so that largest[0] keeps the most bytes of any pressure matrix it
    built: PETSc's AIJ rows as the compiled kernel writes them (8 + 4 bytes an entry, 4 a
    row)."""
    prepare = solver.prepare

    def counted(system):
        prepare(system)
        matrix = solver._matrix
        entries = int(matrix.getInfo(matrix.InfoType.LOCAL)["nz_used"])
        largest[0] = max(largest[0], 12 * entries + 4 * (matrix.getLocalSize()[0] + 1))
    solver.prepare = counted


def kept_setup_bytes(solver):
    """The heap in use that freeing the solver's kept preconditioner gives back (its last
    set-up: for BoomerAMG hypre's copy of the matrix and the levels); the solver sets up afresh
    if it solves again. None without a kept preconditioner or mallinfo2."""
    kept = getattr(solver, "kept", None)
    before = heap_in_use_bytes()
    if kept is None or before is None:
        return None
    kept.inner.destroy()
    return before - heap_in_use_bytes()


def worker(args):
    """Inside mpirun: one job; rank 0 prints the record as one JSON line."""
    import fpm_petsc  # noqa: F401  (puts Debian's petsc4py on the path)
    import petsc4py

    petsc4py.init([sys.argv[0]] + args.petsc)
    from mpi4py import MPI

    from fpm_petsc.io.outputs import prepare_directory
    from fpm_petsc.simulation import Simulation

    comm = MPI.COMM_WORLD
    directory = comm.bcast(tempfile.mkdtemp(prefix="bench_step_") if comm.rank == 0 else None)
    n_target = args.particles[0]
    scene = scaled_scene(n_target, args.h_factor, directory)
    rss_start = peak_rss_bytes()
    if args.trace_memory:
        tracemalloc.start()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim = Simulation(comm, scene, output=directory, quiet=True)
    matrix_bytes = [0]
    if hasattr(sim.stepper.solver, "_matrix"):
        count_matrix_bytes(sim.stepper.solver, matrix_bytes)
    setup = (time.perf_counter() - wall0, time.process_time() - cpu0)
    rss_setup = peak_rss_bytes()
    for _ in range(args.warmup):
        loop_step(sim)
    sim.timers.reset()
    sim.timers.cpu = True
    sim.timers.memory = args.trace_memory
    iterations, setups = [], []
    comm.Barrier()
    profile = cProfile.Profile() if args.profile else None
    wall0, cpu0 = time.perf_counter(), time.process_time()
    if profile:
        profile.enable()
    for _ in range(args.steps):
        info = loop_step(sim)
        iterations.append(info.pressure_iterations)
        setups.append(getattr(sim.stepper.solver, "setups", None))
    if profile:
        profile.disable()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    stage_wall = sim.timers.totals(comm)
    stage_cpu = sim.timers.cpu_totals(comm)
    stage_cpu_sum = {k: comm.allreduce(sim.timers.cpu_seconds.get(k, 0.0)) for k in stage_cpu}
    n = sim.particle_totals()
    output = _snapshots(comm, sim, directory, args.snapshots, prepare_directory)
    kept = kept_setup_bytes(sim.stepper.solver)
    record = dict(
        label=args.label, ranks=comm.size, n_target=n_target, particles=sum(n.values()),
        kinds=n, spacing=spacing_for(n_target), steps=args.steps, warmup=args.warmup,
        setup_wall_s=comm.allreduce(setup[0], op=MPI.MAX),
        setup_cpu_s=comm.allreduce(setup[1], op=MPI.MAX),
        step_wall_s=comm.allreduce(wall, op=MPI.MAX) / args.steps,
        step_cpu_s=comm.allreduce(cpu, op=MPI.MAX) / args.steps,
        step_cpu_sum_s=comm.allreduce(cpu) / args.steps,
        stages_wall_s={k: v / args.steps for k, v in stage_wall.items()},
        stages_cpu_s={k: v / args.steps for k, v in stage_cpu.items()},
        stages_cpu_sum_s={k: v / args.steps for k, v in stage_cpu_sum.items()},
        pressure_iterations=iterations, pressure_setups=setups,
        peak_rss_bytes=comm.allreduce(peak_rss_bytes()),
        peak_rss_setup_bytes=comm.allreduce(rss_setup), output=output,
        floor_bytes=dict(process=comm.allreduce(rss_start), matrix=comm.allreduce(matrix_bytes[0]),
                         kept_setup=None if kept is None else comm.allreduce(kept)),
        petsc=" ".join(args.petsc), time=sim.state.time,
        traced_bytes=_highest_peaks(comm, sim.timers.memory_peaks),
        profile_s=profile_groups(profile, comm, args.steps) if profile else None)
    if comm.rank == 0:
        print("RECORD " + json.dumps(record), flush=True)
        subprocess.run(["rm", "-rf", directory], check=False)


PROFILE_GROUPS = (("the project's kernels", "fpm_petsc.kernels._compiled"),
                  ("PETSc and hypre", "petsc4py.PETSc"), ("SciPy's compiled code", "scipy."))


def profile_groups(profile, comm, steps):
    """Seconds a step (summed over the ranks) of the profiled steps by where their own time went:
    the compiled calls of PROFILE_GROUPS, NumPy's and Python's other built-ins ("other compiled
    calls"), and the lines of Python; cProfile's cost per Python call inflates the last."""
    seconds = {}
    for (path, _, name), (_, _, own, _, _) in pstats.Stats(profile).stats.items():
        if path != "~":
            group = "Python"
        else:
            group = next((g for g, key in PROFILE_GROUPS if key in name), "other compiled calls")
        seconds[group] = seconds.get(group, 0.0) + own / steps
    every = comm.allgather(seconds)
    return {group: sum(s.get(group, 0.0) for s in every) for group in set().union(*every)}


def _highest_peaks(comm, peaks):
    """stage -> [traced bytes at the start, peak] of the rank with the highest peak (collective;
    empty without --trace-memory)."""
    every = comm.allgather(peaks)
    names = sorted(set().union(*every))
    return {name: list(max((p.get(name, (0, 0)) for p in every), key=lambda p: p[1]))
            for name in names}


def _snapshots(comm, sim, directory, count, prepare_directory):
    """Seconds (wall, CPU, slowest rank) and bytes of each of `count` snapshots (collective)."""
    from mpi4py import MPI

    prepare_directory(comm, directory)
    records = []
    for _ in range(count):
        comm.Barrier()
        wall0, cpu0 = time.perf_counter(), time.process_time()
        sim.snapshots.write(sim.state)
        comm.Barrier()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        index = sim.snapshots.count - 1
        path = os.path.join(directory, "snapshots", f"particles_{index:05d}.h5")
        size = os.path.getsize(path) if comm.rank == 0 else 0
        records.append(dict(wall_s=wall, cpu_s=comm.allreduce(cpu, op=MPI.MAX),
                            bytes=comm.bcast(size)))
    return records


def _mpirun(ranks, n, args):
    command = ["--particles", str(n), "--steps", str(args.steps), "--warmup", str(args.warmup),
               "--snapshots", str(args.snapshots), "--h-factor", str(args.h_factor),
               "--label", args.label] + (["--trace-memory"] if args.trace_memory else []) \
        + (["--profile"] if args.profile else [])
    if args.petsc:
        command += ["--petsc", *args.petsc]
    return worker_records(__file__, ranks, command, f"N {n:g}, {ranks} ranks")[0]


def worker_records(script, ranks, arguments, what, mpirun_options=()):
    """The RECORD lines (JSON) that `mpirun -n ranks script --worker arguments` prints; the
    job's output is shown and the script stops where it fails or prints none."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    command = ["mpirun", "-n", str(ranks), "--oversubscribe", *mpirun_options, sys.executable,
               script, "--worker", *arguments]
    result = subprocess.run(command, stdout=subprocess.PIPE, text=True, env=env)
    records = [json.loads(line[7:]) for line in result.stdout.splitlines()
               if line.startswith("RECORD ")]
    if result.returncode or not records:
        sys.stdout.write(result.stdout)
        raise SystemExit(f"job ({what}) failed (exit {result.returncode})")
    return records


def stage_table(record):
    """A markdown table of one record's stages: CPU and wall seconds per step, the CPU share,
    the CPU core-microseconds per particle per step."""
    cpu, wall, total = record["stages_cpu_s"], record["stages_wall_s"], record["step_cpu_s"]
    summed = record["stages_cpu_sum_s"]
    untimed = total - sum(cpu.values())
    traced = record.get("traced_bytes") or {}
    mib = 2.0 ** 20
    lines = [f"{record['label'] or 'run'}: {record['particles']} particles on "
             f"{record['ranks']} rank(s), {record['steps']} steps after {record['warmup']}; "
             f"{1e6 * record['step_cpu_sum_s'] / record['particles']:.1f} CPU us per particle "
             f"per step (all ranks), peak RSS "
             f"{record['peak_rss_bytes'] / record['particles'] / 1024:.2f} KiB per particle; "
             f"pressure iterations {record['pressure_iterations']}", floor_line(record),
             profile_line(record), "",
             "| stage | CPU s/step (busiest rank) | share | wall s/step (slowest rank) "
             "| CPU us/particle/step (all ranks) |" + (" traced MiB at start | traced peak MiB |"
                                                      if traced else ""),
             "| --- | --- | --- | --- | --- |" + (" --- | --- |" if traced else "")]
    for name in sorted(cpu, key=cpu.get, reverse=True):
        memory = (f" {traced[name][0] / mib:.1f} | {traced[name][1] / mib:.1f} |"
                  if name in traced else " - | - |") if traced else ""
        lines.append(f"| {name} | {cpu[name]:.4f} | {100 * cpu[name] / total:.1f}% | "
                     f"{wall[name]:.4f} | {1e6 * summed[name] / record['particles']:.2f} |"
                     + memory)
    lines.append(f"| (untimed) | {untimed:.4f} | {100 * untimed / total:.1f}% | - | - |"
                 + (" - | - |" if traced else ""))
    step_peak = f" - | {max(p[1] for p in traced.values()) / mib:.1f} |" if traced else ""
    lines.append(f"| **step** | **{total:.4f}** | 100% | **{record['step_wall_s']:.4f}** | "
                 f"**{1e6 * record['step_cpu_sum_s'] / record['particles']:.2f}** |" + step_peak)
    return "\n".join(lines)


def floor_line(record):
    """The floor the libraries set under the memory, in KiB a particle (floor_bytes)."""
    floor = record.get("floor_bytes")
    if not floor:
        return ""
    kib = {k: None if v is None else v / record["particles"] / 1024 for k, v in floor.items()}
    parts = [f"{name} {kib[key]:.2f}" for key, name in (
        ("process", "the process before the scene"), ("matrix", "PETSc's pressure matrix"),
        ("kept_setup", "the kept set-up")) if kib[key] is not None]
    total = sum(v for v in kib.values() if v is not None)
    return f"floor under the memory: {' + '.join(parts)} = {total:.2f} KiB per particle"


def profile_line(record):
    """Where the profiled steps' own time went, in CPU us a particle a step (profile_s)."""
    groups = record.get("profile_s")
    if not groups:
        return ""
    total = sum(groups.values())
    parts = [f"{name} {1e6 * t / record['particles']:.2f} ({100 * t / total:.0f}%)"
             for name, t in sorted(groups.items(), key=lambda item: -item[1])]
    return "under cProfile, us a particle a step: " + ", ".join(parts)


def summary_table(records):
    """One line per record: N, ranks, CPU s and us per particle per step, RSS, output."""
    lines = ["| label | N | ranks | CPU s/step (busiest) | CPU us/particle/step (all ranks) "
             "| wall s/step | pressure its (mean) | peak RSS KiB/particle | snapshot s (MB) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in records:
        its = sum(r["pressure_iterations"]) / max(len(r["pressure_iterations"]), 1)
        snap = r["output"][-1] if r["output"] else None
        snap_text = f"{snap['wall_s']:.3f} ({snap['bytes'] / 1e6:.1f})" if snap else "-"
        lines.append(f"| {r['label']} | {r['particles']} | {r['ranks']} | {r['step_cpu_s']:.3f} | "
                     f"{1e6 * r['step_cpu_sum_s'] / r['particles']:.2f} | "
                     f"{r['step_wall_s']:.3f} | {its:.1f} | "
                     f"{r['peak_rss_bytes'] / r['particles'] / 1024:.2f} | {snap_text} |")
    return "\n".join(lines)


def main():
    args = _arguments()
    if args.worker:
        return worker(args)
    os.makedirs(args.output, exist_ok=True)
    path = os.path.join(args.output, "bench_step.json")
    records = json.load(open(path)) if os.path.exists(path) else []
    for n in args.particles:
        for ranks in args.ranks:
            print(f"N {n:g} on {ranks} rank(s) ...", flush=True)
            records.append(_mpirun(ranks, n, args))
            print(stage_table(records[-1]) + "\n", flush=True)
            with open(path, "w") as f:
                json.dump(records, f, indent=1)
    text = "\n\n".join([summary_table(records)] + [stage_table(r) for r in records]) + "\n"
    with open(os.path.join(args.output, "bench_step.md"), "w") as f:
        f.write(text)
    print(summary_table(records))
    print(f"results in {path} and bench_step.md")


if __name__ == "__main__":
    main()
