"""The first 50 steps (30 for the Taylor-Green vortex, 20 for the elliptical drop) of every
case give the recorded positions, velocities and pressures per permanent id
(tests/steps_record.py) on one rank and on all ranks: a refactor of the step changes no number
beyond the solver's tolerance."""
import os

import numpy as np
import pytest

from compare import assert_same_per_id
from steps_record import CASES, record_path, run_steps

pytestmark = pytest.mark.parallel


@pytest.mark.parametrize("path", CASES, ids=os.path.basename)
def test_first_steps_match_the_record(comm, path):
    record = np.load(record_path(path))
    state, dts = run_steps(comm, path, steps=len(record["dt"]))
    assert np.allclose(dts, record["dt"], rtol=1e-6, atol=0.0)  # as the state
    names = ("x", "v", "p", "kind")
    assert_same_per_id(comm, state["ids"], {n: state[n] for n in names}, record["ids"],
                       {n: record[n] for n in names}, tolerance=1e-6)
