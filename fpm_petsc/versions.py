"""Versions of the program and of the libraries it runs on (for `fpm-petsc info` and summaries)."""
import ctypes

from . import __version__


def petsc_version():
    from petsc4py import PETSc

    return "%d.%d.%d" % PETSc.Sys.getVersion()


def hypre_version():
    """hypre's version, asked from the library PETSc loads for -pc_type hypre."""
    from petsc4py import PETSc

    if not PETSc.Sys.hasExternalPackage("hypre"):
        return "not available"
    pc = PETSc.PC().create(comm=PETSc.COMM_SELF)
    pc.setType("hypre")  # loads libHYPRE
    pc.destroy()
    with open("/proc/self/maps") as maps:
        libraries = sorted({line.split()[-1] for line in maps if "libHYPRE" in line})
    if not libraries:
        return "linked (version unknown)"
    numbers = [ctypes.c_int() for _ in range(4)]
    ctypes.CDLL(libraries[0]).HYPRE_VersionNumber(*[ctypes.byref(n) for n in numbers])
    return "%d.%d.%d" % tuple(n.value for n in numbers[:3])


def mpi_version():
    from mpi4py import MPI

    return MPI.Get_library_version().split(",")[0].strip()


def hdf5_version():
    import h5py

    return f"{h5py.version.hdf5_version} (h5py {h5py.version.version}, " \
           f"{'parallel' if h5py.get_config().mpi else 'serial'} build)"


def versions():
    """name -> version string of the program and its stack (local)."""
    import numpy
    import petsc4py
    import mpi4py

    return {
        "fpm-petsc": __version__,
        "PETSc": petsc_version(),
        "petsc4py": petsc4py.__version__,
        "hypre": hypre_version(),
        "MPI": mpi_version(),
        "mpi4py": mpi4py.__version__,
        "HDF5": hdf5_version(),
        "numpy": numpy.__version__,
    }
