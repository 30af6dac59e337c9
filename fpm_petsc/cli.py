"""The command line: `fpm-petsc info` (and, as they land, the other commands).

Arguments that start with a single dash and are not the program's own go to the PETSc options
database unchanged (-log_view, -fpm_pressure_ksp_type bcgs, ...). Only rank 0 prints.
"""
import argparse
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
    return parser


def _init_petsc(petsc_args):
    """Start PETSc with the pass-through options (before anything imports PETSc)."""
    import petsc4py

    petsc4py.init([sys.argv[0]] + petsc_args)
    from petsc4py import PETSc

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
    _init_petsc(rest)
    from mpi4py import MPI

    if args.command == "info":
        return info(MPI.COMM_WORLD)
    return 2


if __name__ == "__main__":
    sys.exit(main())
