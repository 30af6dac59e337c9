"""One comparison for the tests that hold a run on all ranks to a reference of every particle
(a serial run, or a record), per permanent id."""
import numpy as np

from fpm_petsc.parallel import global_all, global_count, global_max


def assert_same_per_id(comm, ids, values, reference_ids, reference, tolerance):
    """The ranks together hold each reference particle once (by permanent id), and every owned
    value (name -> array, in the order of `ids`) equals the reference's (name -> array over all
    particles, in the order of reference_ids) within tolerance * max(|reference|, 1)."""
    order = np.argsort(reference_ids)
    k = np.minimum(np.searchsorted(reference_ids[order], ids), len(order) - 1)
    assert global_all(comm, np.array_equal(reference_ids[order][k], ids))
    assert global_count(comm, len(ids)) == len(reference_ids)
    k = order[k]
    for name, owned in values.items():
        ref = np.asarray(reference[name])
        if ref.dtype.kind in "iub":
            assert global_all(comm, np.array_equal(owned, ref[k])), name
            continue
        size = max(float(np.abs(ref).max(initial=0.0)), 1.0)
        error = global_max(comm, np.abs(owned - ref[k]), empty=0.0)
        assert error <= tolerance * size, f"{name}: {error:.3e} against {size:.3e}"


def assert_same_state(comm, state, serial_state, names=("x", "v", "p"), tolerance=1e-6):
    """A run's state on all ranks against the same run on one rank."""
    assert_same_per_id(comm, state["ids"], {n: state[n] for n in names}, serial_state["ids"],
                       {n: serial_state[n] for n in names}, tolerance)
