"""A free fluid (no walls, no open boundaries) keeps its momentum and its angular momentum about
its centre of mass: unequal random drops colliding off-centre, with viscosity and surface
tension (effects/conservation.py)."""
import pytest

from fpm_petsc.scene import parse
from fpm_petsc.simulation import Simulation

UNEQUAL = """
[scene]
name = "unequal_drops"
dimension = 2
end_time = 0.15
[fluid]
viscosity = 0.1
surface_tension = 1.0
[particles]
spacing = 0.1
smoothing_length = 0.31
layout = "random"
seed = 5
outline_jitter = 0.01
{extra}
[[body]]
shape = "disk"
center = [-1.1, 0.3]
radius = 1.0
velocity = [2.0, 0.0]
[[body]]
shape = "disk"
center = [0.75, -0.2]
radius = 0.6
velocity = [-3.0, 0.0]
[time]
max_dt = 0.01
[output]
every = 1.0
"""
BODY_MOMENTUM = 3.14159 * 2.0  # the larger drop's rho pi R^2 U


def _invariants(comm, tmp_path, extra=""):
    out = comm.bcast(str(tmp_path / (extra.split(" ")[0] or "on")), root=0)
    summary = Simulation(comm, parse(UNEQUAL.format(extra=extra), "unequal.toml"), output=out,
                         quiet=True).run()
    assert summary["end"] == "completed" and summary["particles"]["added"] > 0  # they touched
    return summary["invariants"]


def test_unequal_drops_keep_their_momentum_and_angular_momentum(comm, tmp_path):
    kept = _invariants(comm, tmp_path)
    assert kept["momentum_change"] < 1e-12 * BODY_MOMENTUM
    assert kept["angular_momentum_change"] < 1e-12 * abs(kept["first_angular_momentum"])
    drifted = _invariants(comm, tmp_path, "momentum_correction = false")
    # without the correction the stencils' truncation error adds up (measured on 1 and 2
    # ranks: 1.8% of the larger drop's momentum and 1.7% of the angular momentum by t = 0.15;
    # with it 2e-15 and 9e-16)
    assert drifted["momentum_change"] > 5e-3 * BODY_MOMENTUM
    assert drifted["angular_momentum_change"] > 5e-3 * abs(drifted["first_angular_momentum"])
