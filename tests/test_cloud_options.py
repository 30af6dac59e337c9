"""The scene options that make hard clouds (cases/hard/): a share of the particles displaced by a
fixed distance in random directions (particles.displaced_fraction, displacement), and fluid
particles allowed closer to a wall than 0.9 spacings (particles.wall_clearance). Both are
rank-independent: the same particles with the same ids for any number of ranks."""
import os

import numpy as np
import pytest

from fpm_petsc.geometry import FLUID, initial_particles, nearest_wall
from fpm_petsc.scene import SceneError, load, parse
from fpm_petsc.simulation import Simulation

from scenes import drop_text

TANK = """
[scene]
name = "near_wall"
dimension = 2
end_time = 0.01
[fluid]
gravity = [0.0, -9.81]
[particles]
spacing = 0.1
smoothing_length = 0.31
layout = "lattice"
{extra}
[[body]]
shape = "box"
min = [0.01, 0.01]
max = [0.61, 0.61]
[[wall]]
polyline = [[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
"""


def _fluid(scene, size=1):
    """(ids, positions) of the scene's fluid particles made by `size` ranks together, by id."""
    parts = [initial_particles(scene, rank, size) for rank in range(size)]
    ids = np.concatenate([p.ids[p.kind == FLUID] for p in parts])
    x = np.concatenate([p.x[p.kind == FLUID] for p in parts])
    order = np.argsort(ids)
    return ids[order], x[order]


def _drop(extra="", layout="jittered"):
    """The test drop (R = 1, spacing 0.1) with extra [particles] lines."""
    text = drop_text(layout=layout).replace(f'layout = "{layout}"',
                                            f'layout = "{layout}"\n{extra}')
    return parse(text, "drop.toml")


@pytest.mark.parametrize("layout", ["lattice", "jittered", "random"])
def test_a_tenth_of_the_particles_move_by_half_a_spacing(layout):
    ids0, x0 = _fluid(_drop(layout=layout))
    ids, x = _fluid(_drop("displaced_fraction = 0.1", layout))
    assert np.array_equal(ids, ids0)
    moved = np.linalg.norm(x - x0, axis=1)
    picked = moved > 1e-12
    assert np.allclose(moved[picked], 0.05, rtol=1e-12)  # displacement 0.5 x spacing 0.1
    assert 0.07 < picked.mean() < 0.13  # 10% of about 370 particles, picked at random
    directions = (x - x0)[picked] / 0.05
    assert abs(directions.mean(axis=0)).max() < 0.25  # random directions, no preferred one
    ids2, x2 = _fluid(_drop("displaced_fraction = 0.1\ndisplacement = 0.3", layout))
    assert np.array_equal(np.linalg.norm(x2 - x0, axis=1) > 1e-12, picked)  # same picks
    assert np.allclose(np.linalg.norm(x2 - x0, axis=1)[picked], 0.03, rtol=1e-12)


@pytest.mark.parametrize("size", [2, 3, 5])
def test_displaced_particles_are_the_same_on_any_number_of_ranks(size):
    scene = _drop("displaced_fraction = 0.1", "random")
    ids1, x1 = _fluid(scene)
    ids, x = _fluid(scene, size)
    assert np.array_equal(ids, ids1) and np.array_equal(x, x1)


def test_wall_clearance_keeps_the_particles_a_tenth_of_a_spacing_from_the_walls():
    default = parse(TANK.format(extra=""), "tank.toml")
    near = parse(TANK.format(extra="wall_clearance = 0.05"), "tank.toml")
    _, x_default = _fluid(default)
    _, x_near = _fluid(near)
    _, d_default, _ = nearest_wall(default.walls, x_default)
    _, d_near, _ = nearest_wall(near.walls, x_near)
    assert d_default.min() >= 0.9 * 0.1 - 1e-12
    assert d_near.min() == pytest.approx(0.01, abs=1e-12)
    assert (np.abs(d_near - 0.01) < 1e-12).sum() == 13  # the bottom row and the left column
    assert len(x_near) == len(x_default) + 13


def test_a_body_wholly_within_the_clearance_is_refused(comm):
    text = TANK.format(extra="wall_clearance = 1.0").replace("max = [0.61, 0.61]",
                                                             "max = [0.05, 0.05]")
    with pytest.raises(SceneError, match="within 1 spacings of a wall"):
        Simulation(comm, parse(text, "tank.toml"), quiet=True)


def test_a_cloud_mostly_without_second_order_neighbourhoods_is_refused(comm, tmp_path):
    """The filament two particles thick starts with every fluid row on the linear fallback:
    refused, naming the share; the wedge (8 of 198 at its tip) starts."""
    hard = os.path.join(os.path.dirname(__file__), "..", "cases", "hard")
    with pytest.raises(SceneError, match=r"82 of the 82 fluid particles \(100%\) start without"):
        Simulation(comm, load(os.path.join(hard, "cloud_filament.toml")), quiet=True,
                   output=str(tmp_path / "filament"))
    wedge = Simulation(comm, load(os.path.join(hard, "cloud_wedge.toml")), quiet=True,
                       output=str(tmp_path / "wedge"))
    assert wedge.particle_totals()["fluid"] == 198
