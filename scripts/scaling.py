#!/usr/bin/env python3
"""Scaling of a step over ranks: the paper's dam break (cases/dam_break.toml, the scene of
scripts/bench_step.py) scaled to N particles, each (N, ranks) its own `mpirun -n R` job.

Per stage and per rank it records the wall and CPU seconds per step, what the rank asked of MPI
through mpi4py (collectives, point-to-point messages sent, bytes sent: fpm_petsc.parallel.traffic)
and what PETSc's log counted (its messages sent and received, their bytes, its reductions), and
per rank the owned and ghost particles; per job the machine's MPI latency and bandwidth (an 8-byte
allreduce, a 1 MB exchange). With `--monitor` each job runs twice, with `--steps` and twice as
many steps, under Open MPI's pml monitoring, and the difference divided by the extra steps is a
step's whole MPI traffic per rank, hypre's included (which neither count above sees).

    .venv/bin/python scripts/scaling.py --particles 1e4 1e5 1e6 --ranks 1 2 --output out/scaling
    .venv/bin/python scripts/scaling.py --particles 1e4 1e5 --ranks 2 3 4 8 --monitor \
        --output out/scaling_counts
    .venv/bin/python scripts/scaling.py --choose 1e3 1e4 1e5 --output out/scaling_counts
    .venv/bin/python scripts/scaling.py --model --output out/scaling \
        --records out/scaling_counts/scaling.json

append to out/scaling/scaling.json (`--choose`: the seconds of management's choice of K
candidates on one rank, what a rank pays for its own and its peers'); `--model` fits
docs/scaling.md's model to the records there and writes out/scaling/scaling.md (the measured
tables, the fit, its check against the 2-rank runs and its predictions for 64 and 1024 ranks at
1e6 to 1e8 particles).
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_step import loop_step, peak_rss_bytes, scaled_scene, worker_records  # noqa: E402


def _arguments():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=float, nargs="+", default=[1e4, 1e5])
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=5, help="measured steps")
    parser.add_argument("--warmup", type=int, default=2, help="steps before the measured ones")
    parser.add_argument("--h-factor", type=float, default=3.0, help="h in spacings")
    parser.add_argument("--monitor", action="store_true",
                        help="also a step's whole MPI traffic (Open MPI's pml monitoring)")
    parser.add_argument("--choose", type=float, nargs="+", metavar="K",
                        help="time management's choice of K fill candidates instead (one rank)")
    parser.add_argument("--model", action="store_true", help="fit and predict from the records")
    parser.add_argument("--records", nargs="+", default=[],
                        help="with --model: more scaling.json files to fit to")
    parser.add_argument("--output", default="out/scaling")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return parser.parse_args()


def worker(args):
    """Inside mpirun: one job; rank 0 prints the record (per-rank lists) as one JSON line."""
    import fpm_petsc  # noqa: F401  (puts Debian's petsc4py on the path)
    import petsc4py

    petsc4py.init([sys.argv[0]])
    from mpi4py import MPI
    from petsc4py import PETSc

    from fpm_petsc.parallel.traffic import COUNTS, CountingComm
    from fpm_petsc.simulation import Simulation

    from fpm_petsc.effects import management

    candidates, received = [], []  # this rank's own management candidates, and its peers'

    def counted(comm, peers, own, wanted, exchange=management.peer_candidates):
        theirs = exchange(comm, peers, own, wanted)
        candidates.append(len(own[0]))
        received.append(sum(len(at) for _, at in theirs.values()))
        return theirs

    management.peer_candidates = counted
    PETSc.Log.begin()
    world = MPI.COMM_WORLD
    comm = CountingComm(world)
    directory = world.bcast(tempfile.mkdtemp(prefix="scaling_") if world.rank == 0 else None)
    n_target = args.particles[0]
    scene = scaled_scene(n_target, args.h_factor, directory)
    wall0 = time.perf_counter()
    sim = Simulation(comm, scene, output=directory, quiet=True)
    setup_wall = time.perf_counter() - wall0
    for _ in range(args.warmup):
        loop_step(sim)
    sim.timers.reset()
    sim.timers.cpu, sim.timers.meter = True, comm.read
    iterations, candidates[:], received[:] = [], [], []
    world.Barrier()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(args.steps):
        iterations.append(loop_step(sim).pressure_iterations)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    world.Barrier()
    view = sim.stepper.views.current(sim.state)
    steps = args.steps
    rank = dict(
        owned=len(sim.state["x"]), fluid=int((sim.state["kind"] == 0).sum()),
        ghosts=view.halo.n_ghost, step_wall_s=wall / steps, step_cpu_s=cpu / steps,
        wall_s={k: v / steps for k, v in sim.timers.seconds.items()},
        cpu_s={k: v / steps for k, v in sim.timers.cpu_seconds.items()},
        mpi4py={k: dict(zip(COUNTS, (v / steps).tolist())) for k, v in sim.timers.counted.items()},
        petsc={k: dict(zip(("messages", "bytes", "reductions"), (v / steps).tolist()))
               for k, v in sim.timers.petsc_traffic().items()},
        peak_rss_bytes=peak_rss_bytes(), peer_candidates=sum(received) / steps)
    ranks = world.gather(rank)
    all_candidates = world.allreduce(sum(candidates))
    latency, bandwidth = _machine(world)
    if world.rank == 0:
        record = dict(ranks=world.size, n_target=n_target, particles=sum(r["owned"] for r in ranks),
                      steps=steps, warmup=args.warmup, setup_wall_s=setup_wall,
                      pressure_iterations=iterations, per_rank=ranks,
                      management_candidates_per_step=all_candidates / steps,
                      allreduce_latency_s=latency, bandwidth_bytes_s=bandwidth,
                      time=sim.state.time)
        print("RECORD " + json.dumps(record), flush=True)
        subprocess.run(["rm", "-rf", directory], check=False)


def _machine(comm, repeats=2000, megabyte=1 << 20):
    """(seconds of an 8-byte allreduce, bytes per second of a 1 MB exchange between ranks 0
    and 1) on this job's ranks; bandwidth None on one rank."""
    import numpy as np
    from mpi4py import MPI

    one = np.zeros(1)
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(repeats):
        comm.Allreduce(MPI.IN_PLACE, one)
    latency = (time.perf_counter() - t0) / repeats
    if comm.size < 2:
        return latency, None
    block = np.zeros(megabyte // 8)
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(20):
        if comm.rank == 0:
            comm.Send(block, dest=1)
            comm.Recv(block, source=1)
        elif comm.rank == 1:
            comm.Recv(block, source=0)
            comm.Send(block, dest=0)
    seconds = (time.perf_counter() - t0) / 40
    return latency, comm.bcast(megabyte / seconds)


def choice_seconds(counts, separation=0.042, spacing=0.05):
    """{"choose": [[K, seconds], ...]}: management's choice (effects.management._choose_fills) of
    K fill candidates scattered one per spacing^2 (one rank): what a rank does with its own and
    its peers' candidates."""
    import fpm_petsc  # noqa: F401
    import numpy as np
    from mpi4py import MPI

    from fpm_petsc.effects.management import Hole, _choose_fills

    timed = []
    for k in counts:
        k = int(k)
        rng = np.random.default_rng(1)
        side = math.sqrt(k) * spacing
        candidates = [Hole(rng.uniform(0, side, 2), float(rng.uniform(1, 2)), (i, i + 1, i + 2),
                           np.full(3, 1 / 3)) for i in range(k)]
        t0 = time.perf_counter()
        _choose_fills(MPI.COMM_SELF, [], candidates, {}, separation, 2.0)
        timed.append([k, time.perf_counter() - t0])
        print(f"  {k} candidates: {timed[-1][1]:.3f} s", flush=True)
    return {"choose": timed}


def monitored_traffic(ranks, arguments, steps, what):
    """A step's MPI traffic per rank, everything included: (point-to-point messages, their bytes,
    collective operations) per rank, from two monitored jobs of `steps` and 2 `steps` steps."""
    totals = []
    for count in (steps, 2 * steps):
        prefix = os.path.join(tempfile.mkdtemp(prefix="scaling_monitor_"), "prof")
        options = ["--mca", "pml_monitoring_enable", "2", "--mca",
                   "pml_monitoring_enable_output", "3", "--mca", "pml_monitoring_filename", prefix]
        worker_records(__file__, ranks, [*arguments, "--steps", str(count)], what, options)
        totals.append([_monitoring_file(f"{prefix}.{r}.prof") for r in range(ranks)])
    return [[(b - a) / steps for a, b in zip(once, twice)] for once, twice in zip(*totals)]


def _monitoring_file(path):
    """(messages, bytes, collective operations) this rank sent, from Open MPI's pml monitoring
    file: the 'E' lines (point to point) and the 'O2A', 'A2O', 'A2A' lines of every
    communicator (collective operations)."""
    messages = size = collectives = 0
    with open(path) as f:
        for line in f:
            fields = line.split("\t")
            if fields[0] == "E":
                size += int(fields[3].split()[0])
                messages += int(fields[4].split()[0])
            elif fields[0] in ("O2A", "A2O", "A2A"):
                collectives += int(fields[3].split()[0])
    return messages, size, collectives


def main():
    args = _arguments()
    if args.worker:
        return worker(args)
    os.makedirs(args.output, exist_ok=True)
    path = os.path.join(args.output, "scaling.json")
    records = json.load(open(path)) if os.path.exists(path) else []
    if args.model:
        from scaling_model import report

        for more in args.records:
            records += json.load(open(more))
        with open(os.path.join(args.output, "scaling.md"), "w") as f:
            f.write(report(records))
        print(f"model in {os.path.join(args.output, 'scaling.md')}")
        return
    if args.choose:
        records.append(choice_seconds(args.choose))
        with open(path, "w") as f:
            json.dump(records, f, indent=1)
        print(f"records in {path}")
        return
    for n in args.particles:
        for ranks in args.ranks:
            what = f"N {n:g}, {ranks} ranks"
            print(f"{what} ...", flush=True)
            arguments = ["--particles", str(n), "--warmup", str(args.warmup),
                         "--h-factor", str(args.h_factor)]
            record = worker_records(__file__, ranks, [*arguments, "--steps", str(args.steps)],
                                    what)[0]
            if args.monitor:
                record["monitored"] = monitored_traffic(ranks, arguments, args.steps, what)
            records.append(record)
            print(_line(record), flush=True)
            with open(path, "w") as f:
                json.dump(records, f, indent=1)
    print(f"records in {path}")


def _line(record):
    per_rank = record["per_rank"]
    wall = max(r["step_wall_s"] for r in per_rank)
    ghosts = max(r["ghosts"] for r in per_rank)
    text = (f"  {record['particles']} particles, {record['ranks']} ranks: {wall:.3f} s a step "
            f"(slowest rank), ghosts per rank at most {ghosts}, pressure iterations "
            f"{record['pressure_iterations']}")
    if "monitored" in record:
        m = record["monitored"]
        text += (f"; MPI per step per rank (all): messages {max(r[0] for r in m):.0f}, "
                 f"bytes {max(r[1] for r in m):.0f}, collectives {max(r[2] for r in m):.0f}")
    return text


if __name__ == "__main__":
    main()
