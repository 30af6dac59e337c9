"""The first steps (50, or FEWER_STEPS) of every case in cases/, recorded per permanent id: the
reference that the refactors of the step are held to (tests/test_recorded_steps.py).

    .venv/bin/python tests/steps_record.py          # rewrites tests/reference/steps/*.npz

Re-record only for a change that is meant to change the physics, in a commit that says so.
"""
import dataclasses
import glob
import os
import sys

import numpy as np

CASES = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "cases", "*.toml")))
RECORDS = os.path.join(os.path.dirname(__file__), "reference", "steps")
STEPS = 50
# The Taylor-Green vortex is symmetric: its mirror holes have gaps equal but for round-off, and
# from step 45 on 3 ranks (1e-8 apart from one rank by then) management fills them in another
# order, giving the same new particles other ids. Its first 30 steps hold on any rank count.
# The elliptical drop's 5,156 particles took 59 s for 50 steps on 2 ranks: 20 of them.
FEWER_STEPS = {"taylor_green.toml": 30, "elliptical_drop.toml": 20}


def run_steps(comm, path, steps=STEPS, infos=None):
    """(state, dts) after `steps` steps of the case at `path`, pressure solved to 1e-12; each
    step's StepInfo appended to the list `infos` where one is given."""
    from fpm_petsc.scene import load
    from fpm_petsc.simulation import Simulation

    scene = load(path)
    scene = dataclasses.replace(scene, pressure=dict(scene.pressure, rtol=1e-12))
    sim = Simulation(comm, scene, quiet=True)
    dts = []
    for _ in range(steps):
        dts.append(sim.time_step())
        info = sim.stepper.step(sim.state, dts[-1])
        if infos is not None:
            infos.append(info)
    return sim.state, np.array(dts)


def record_path(path):
    return os.path.join(RECORDS, os.path.basename(path).replace(".toml", ".npz"))


def main():
    import fpm_petsc  # noqa: F401
    from mpi4py import MPI

    os.makedirs(RECORDS, exist_ok=True)
    for path in CASES if len(sys.argv) < 2 else sys.argv[1:]:
        state, dts = run_steps(MPI.COMM_SELF, path, FEWER_STEPS.get(os.path.basename(path), STEPS))
        order = np.argsort(state["ids"])
        np.savez_compressed(record_path(path), ids=state["ids"][order], x=state["x"][order],
                            v=state["v"][order], p=state["p"][order], kind=state["kind"][order],
                            dt=dts)
        print(f"{os.path.basename(path)}: {len(order)} particles, t = {dts.sum():.6g}")


if __name__ == "__main__":
    main()
