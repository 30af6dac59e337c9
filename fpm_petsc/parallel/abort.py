"""An error on one rank ends every rank.

A Python exception that escapes on one rank leaves the others waiting in their next collective,
and the failed rank itself waits in MPI_Finalize: the job hangs until its wall-time limit (seen
in a management bug: two ranks spinning for eight minutes). Expected failures (a bad scene, a
diverging run) are decided collectively and stop every rank cleanly; this is for the rest.
"""
import sys
import traceback
from contextlib import contextmanager


@contextmanager
def abort_on_error(comm):
    """Run the block; an exception escaping it on one rank prints its traceback with the rank
    and aborts every rank (MPI_Abort, status 1). On one rank the exception propagates as usual;
    SystemExit passes through."""
    try:
        yield
    except Exception:
        if comm.size == 1:
            raise
        sys.stderr.write(f"fpm-petsc: internal error on rank {comm.rank} of {comm.size}; "
                         "aborting every rank:\n")
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(1)
