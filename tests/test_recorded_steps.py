"""The first 50 steps of every case give the recorded positions, velocities and pressures per
permanent id (tests/steps_record.py) on one rank and on all ranks: a refactor of the step
changes no number beyond the solver's tolerance."""
import os

import numpy as np
import pytest

from fpm_petsc.parallel import global_max, global_sum

from steps_record import CASES, record_path, run_steps


@pytest.mark.parametrize("path", CASES, ids=os.path.basename)
def test_first_steps_match_the_record(comm, path):
    record = np.load(record_path(path))
    state, dts = run_steps(comm, path)
    assert np.allclose(dts, record["dt"], rtol=1e-9, atol=0.0)
    k = np.searchsorted(record["ids"], state["ids"])
    assert global_sum(comm, len(k)) == len(record["ids"])
    assert np.array_equal(record["ids"][np.minimum(k, len(record["ids"]) - 1)], state["ids"])
    assert np.array_equal(record["kind"][k], state["kind"])
    for name in ("x", "v", "p"):
        size = max(float(np.abs(record[name]).max()), 1.0)
        error = global_max(comm, np.abs(state[name] - record[name][k]), empty=0.0)
        assert error <= 1e-6 * size, f"{name}: {error:.3e} against {size:.3e}"
