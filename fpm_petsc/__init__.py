"""fpm-petsc: the MPI-parallel Finite Pointset Method (Tiwari & Kuhnert) on PETSc."""
import os
import sys

__version__ = "0.1.0"

_DEBIAN_PETSC_DIR = "/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real"


def _find_debian_petsc4py():
    """Debian's petsc4py lives under $PETSC_DIR/lib/python3/dist-packages and is put on sys.path
    by a .pth file only when PETSC_DIR is set (or /usr/lib/petsc exists) at start-up. Set both
    here when neither is, so that `fpm-petsc` and the tests need no environment. A cluster's own
    PETSC_DIR is left as it is."""
    if "PETSC_DIR" in os.environ or os.path.exists("/usr/lib/petsc"):
        return
    if os.path.isdir(_DEBIAN_PETSC_DIR):
        os.environ["PETSC_DIR"] = _DEBIAN_PETSC_DIR
        path = os.path.join(_DEBIAN_PETSC_DIR, "lib", "python3", "dist-packages")
        if os.path.isdir(path) and path not in sys.path:
            sys.path.append(path)


_find_debian_petsc4py()
