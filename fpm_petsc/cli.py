"""The command line: `fpm-petsc run SCENE`, `check SCENE`, `plot DIR`, `export DIR`,
`study STUDY`, `info`.

Arguments that start with a single dash and are not the program's own go to the PETSc options
database unchanged (-log_view, -fpm_pressure_ksp_type bcgs, ...). Only rank 0 prints.
"""
import argparse
import os
import signal
import sys

from . import __version__


def _parser():
    parser = argparse.ArgumentParser(
        prog="fpm-petsc",
        description="MPI-parallel Finite Pointset Method for incompressible free-surface flow. "
                    "Options with a single dash that are not listed here go to PETSc.")
    parser.add_argument("--version", action="version", version=f"fpm-petsc {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands.add_parser("info", help="versions of the program, PETSc, hypre, MPI and HDF5")
    run = commands.add_parser("run", help="run a scene")
    run.add_argument("scene", metavar="SCENE.toml")
    run.add_argument("--output", help="output directory (default: the scene's)")
    run.add_argument("--end-time", type=float, help="simulated time to stop at")
    run.add_argument("--solver", choices=("local", "krylov"), help="pressure solver")
    run.add_argument("--restart", metavar="CHECKPOINT", help="continue from a checkpoint file")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    check = commands.add_parser("check", help="validate a scene and print what would run")
    check.add_argument("scene", metavar="SCENE.toml")
    plot = commands.add_parser("plot", help="PNGs of a run: particles and diagnostics")
    plot.add_argument("directory", metavar="DIR")
    plot.add_argument("--field", default="pressure",
                      help="pressure, speed, curvature, free_surface, kind, rank, ...")
    plot.add_argument("--times", type=float, nargs="+", help="simulated times to show")
    export = commands.add_parser("export", help="convert a run's snapshots for other tools")
    export.add_argument("directory", metavar="DIR")
    export.add_argument("--format", choices=("vtu",), default="vtu")
    study = commands.add_parser("study", help="run a study's variants of a scene and compare "
                                              "their error and cost")
    study.add_argument("study", metavar="STUDY.toml")
    study.add_argument("--output", help="output directory (default: out/NAME)")
    study.add_argument("--list", action="store_true", help="print the variants; run nothing")
    return parser


def plot(comm, args):
    """Write particles_FIELD.png and diagnostics.png into the run's directory (rank 0)."""
    from .plotting import plot_run

    if comm.rank == 0:
        try:
            paths = plot_run(args.directory, args.field, args.times)
        except (OSError, ValueError, KeyError) as error:
            return _fail(comm, f"{args.directory}: cannot plot ({error})")
        print("\n".join(paths))
    return 0


def export(comm, args):
    """Convert each snapshot of the run into DIR/vtu/particles_NNNNN.vtu (rank 0)."""
    from .io.results import export_vtu

    if comm.rank == 0:
        try:
            written = export_vtu(args.directory)
        except (OSError, ValueError, KeyError) as error:
            return _fail(comm, f"{args.directory}: cannot export ({error})")
        if not written:
            return _fail(comm, f"{args.directory}: no snapshots to export")
        print(f"{len(written)} files in {os.path.dirname(written[0][1])}")
    return 0


def study(comm, args):
    """Run or resume a study (one process; every variant starts its own mpirun)."""
    from .scene import SceneError
    from .study.command import run_command

    if comm.size > 1:
        return _fail(comm, "study: start it without mpirun: it runs each variant with "
                           "mpirun -n RANKS itself (study.ranks in the study file)")
    try:
        return run_command(args)
    except SceneError as error:
        return _fail(comm, str(error))
    except OSError as error:
        return _fail(comm, f"{args.study}: {error}")


def _fail(comm, message):
    """One line on stderr (rank 0), status 2: for bad input, never a traceback."""
    if comm.rank == 0:
        print(f"fpm-petsc: {message}", file=sys.stderr, flush=True)
    return 2


def run(comm, args):
    """Run the scene; status 0 when it completed, 1 when it stopped early."""
    from .scene import SceneError, load
    from .simulation import Simulation

    try:
        scene = load(args.scene)
        sim = Simulation(comm, scene, solver=args.solver, end_time=args.end_time,
                         output=args.output, quiet=args.quiet, restart=args.restart)
    except SceneError as error:
        return _fail(comm, str(error))
    if comm.rank == 0 and not args.quiet:
        print(f"{scene.name}: {comm.size} rank(s), effects: {', '.join(sim.effects)}; "
              f"output in {sim.output}", flush=True)
    summary = sim.run()
    if comm.rank == 0 and not args.quiet:
        print(f"{summary['end']} after {summary['steps']} steps, t = {summary['time']:.6g}, "
              f"{summary['wall_seconds']:.1f} s of wall time")
        width = max(len(n) for n in summary["stages"]) if summary["stages"] else 0
        for name, seconds in sorted(summary["stages"].items(), key=lambda kv: -kv[1]):
            print(f"  {name:<{width}}  {seconds:8.2f} s  "
                  f"{1e3 * seconds / max(summary['steps'], 1):8.2f} ms/step")
        _print_quality(summary)
    return 0 if summary["end"] == "completed" else 1


def _print_quality(summary):
    """The run's invariants and accuracy indicators, a line each (rank 0)."""
    inv, acc = summary["invariants"], summary["accuracy"]
    print(f"invariants: volume change {100 * inv['volume_change']:.2f}%, momentum change "
          f"{inv['momentum_change']:.3g} (first |P| {inv.get('first_momentum', 0.0):.3g}), "
          f"angular momentum change {inv['angular_momentum_change']:.3g} (first "
          f"{inv.get('first_angular_momentum', 0.0):.3g}), total + dissipated energy rose by "
          f"{inv['energy_rise']:.3g} (first {inv.get('first_total_energy', 0.0):.3g}), total "
          f"energy + viscous work by {inv.get('work_energy_rise', 0.0):.3g}, "
          f"smallest dt {inv['smallest_dt']:.3g}")
    print(f"accuracy:   |div v| dt after the correction max {acc['divergence_max']:.2e}, mean "
          f"RMS {acc['divergence_rms_mean']:.2e}; pressure residual max "
          f"{acc['pressure_residual_max']:.1e}; fallback rows max {acc['fallback_rows_max']}")


def check(comm, args):
    """Validate the scene and print its particles, effects and stages; no step is taken."""
    from .scene import SceneError, load
    from .simulation import Simulation

    try:
        scene = load(args.scene)
        sim = Simulation(comm, scene, quiet=True)
    except SceneError as error:
        return _fail(comm, str(error))
    counts = sim.particle_totals()
    dt = sim.time_step()
    if comm.rank == 0:
        print(f"scene      {scene.name} ({scene.path})")
        print(f"particles  {', '.join(f'{n} {name}' for name, n in counts.items() if n)}; spacing "
              f"{scene.particles['spacing']:g}, h {scene.particles['smoothing_length']:g}")
        for b, body in enumerate(scene.bodies):
            if body.expressions():
                print(f"{f'body[{b}]':<10} from expressions: " + ", ".join(
                    f"{name} = {e.text}" for name, e in body.expressions()))
        domain = scene.domain
        if domain["periodic"]:
            print("domain     periodic: " + ", ".join(
                f"{name} in [{domain['min'][a]:g}, {domain['max'][a]:g})"
                for a, name in enumerate("xy") if name in domain["periodic"]))
        print(f"effects    {', '.join(sim.effects)}")
        print(f"stages     {', '.join(sim.stepper.stage_names())}")
        sweeps = ""
        if sim.solver_name == "local":
            pressure = scene.pressure
            sweeps = (f" ({pressure['sweep']} sweeps, relaxation {pressure['relaxation']:g}, "
                      f"{pressure['stopping']} stopping test)")
        print(f"pressure   {sim.solver_name}{sweeps}, rtol {scene.pressure['rtol']:g}")
        print(f"first dt   {dt:.3g} s; end time {scene.scene['end_time']:g} s")
        print(f"output     {sim.output}")
    return 0


def _init_petsc(petsc_args):
    """Start PETSc with the pass-through options (before anything imports PETSc)."""
    import petsc4py

    petsc4py.init([sys.argv[0]] + petsc_args)
    from petsc4py import PETSc

    # Output piped into `head` and closed: end quietly like any Unix tool, instead of PETSc's
    # signal handler aborting MPI with a crash report.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    return PETSc


def info(comm):
    """Print the versions of the program and its stack (rank 0)."""
    from .versions import versions

    table = versions()
    if comm.rank == 0:
        width = max(len(name) for name in table)
        for name, version in table.items():
            print(f"{name:<{width}}  {version}")
        print(f"{'ranks':<{width}}  {comm.size}")
    return 0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    args, rest = _parser().parse_known_args(argv)
    unknown = [a for a in rest if a.startswith("--")]
    if unknown:
        _parser().error(f"unrecognised arguments: {' '.join(unknown)}")
    if args.command == "study" and rest:
        _parser().error(f"study: PETSc options ({' '.join(rest)}) belong in the scene's "
                        "pressure.petsc_options, or the study's [set]")
    _init_petsc(rest)
    from mpi4py import MPI

    from .parallel.abort import abort_on_error

    commands = {"info": lambda comm, _: info(comm), "run": run, "check": check, "plot": plot,
                "export": export, "study": study}
    with abort_on_error(MPI.COMM_WORLD):
        return commands[args.command](MPI.COMM_WORLD, args)


if __name__ == "__main__":
    sys.exit(main())
