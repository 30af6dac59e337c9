"""Test set-up: the same suite runs serially and under `mpirun -n 2`.

Tests assert on reduced values, so every rank reaches the same verdict. Only rank 0 reports.
Under MPI a failing test prints its report from the rank it failed on and aborts the job, so
that no rank waits forever in a collective the failed rank will never reach.
"""
import os
import sys
import tempfile

import fpm_petsc  # noqa: F401  (puts Debian's petsc4py on the path)
import pytest
from mpi4py import MPI


@pytest.hookimpl(tryfirst=True)  # before -m selects by marker
def pytest_collection_modifyitems(config, items):
    """multirank tests are parallel tests; on one rank they could not fail: deselect them."""
    for item in items:
        if item.get_closest_marker("multirank"):
            item.add_marker(pytest.mark.parallel)
    if MPI.COMM_WORLD.size > 1:
        return
    compared = [item for item in items if item.get_closest_marker("multirank")]
    if compared:
        config.hook.pytest_deselected(items=compared)
        items[:] = [item for item in items if item not in compared]


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    world = MPI.COMM_WORLD
    if world.size > 1 and report.failed:
        sys.stderr.write(f"\n[rank {world.rank} of {world.size}] {item.nodeid} failed "
                         f"({call.when}):\n{report.longreprtext}\n")
        sys.stderr.flush()
        world.Abort(1)


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    config.addinivalue_line("markers", "serial: runs only in the serial pass (subprocesses)")
    config.addinivalue_line("markers", "multirank: could not fail on one rank (it compares all "
                                       "ranks with one, or needs several): deselected on one")
    config.addinivalue_line("markers", "parallel: about parallel results; make test also runs "
                                       "these on 3 ranks")
    world = MPI.COMM_WORLD
    if world.size > 1 and not config.option.basetemp:
        # One temporary tree per rank: ranks cleaning a shared one race each other.
        config.option.basetemp = os.path.join(tempfile.gettempdir(),
                                              f"fpm-pytest-{os.getuid()}-rank{world.rank}")
    if MPI.COMM_WORLD.rank > 0:
        reporter = config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            config.pluginmanager.unregister(reporter)
