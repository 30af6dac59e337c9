"""Scene files: every case in cases/ checks; bad scenes stop with one line, before any output."""
import glob
import os
import subprocess
import sys

import pytest

from fpm_petsc.scene import SceneError, load, parse

CASES = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "cases", "*.toml")))
GOOD = """
[scene]
name = "t"
dimension = 2
end_time = 0.1
[fluid]
gravity = [0.0, -9.81]
[particles]
spacing = 0.1
smoothing_length = 0.3
[[body]]
shape = "box"
min = [0.0, 0.0]
max = [1.0, 1.0]
[[wall]]
polyline = [[-0.1, 2.0], [-0.1, -0.1], [1.5, -0.1], [1.5, 2.0]]
"""

BAD = [
    ("[scene", "not valid TOML"),
    (GOOD.replace('name = "t"', 'name = "t"\ncolour = 3'), "scene.colour: unknown field"),
    (GOOD.replace("end_time = 0.1", 'end_time = "soon"'), "scene.end_time: must be a number"),
    (GOOD.replace("end_time = 0.1", "end_time = -1.0"), "scene.end_time: must be > 0"),
    (GOOD.replace("dimension = 2", "dimension = 3"), "scene.dimension: must be one of 2"),
    (GOOD.replace("smoothing_length = 0.3", "smoothing_length = 0.15"),
     "particles.smoothing_length: h = 0.15 is below 2.35 spacings"),
    (GOOD.replace("smoothing_length = 0.3", "smoothing_length = 0.23"),
     "particles.smoothing_length: h = 0.23 is below 2.35 spacings"),
    (GOOD.replace("[fluid]", "[fluid]\nsurface_tension = 1.0\nviscosity = 0.1")
     + "[time]\ncapillary_factor = 0.3\n",
     "time.capillary_factor: 0.3 is above 0.2: the largest capillary step"),
    (GOOD.replace("[fluid]", "[fluid]\nsurface_tension = 1.0\nviscosity = 0.01")
     + "[time]\ncapillary_factor = 0.15\n",
     "time.capillary_factor: 0.15 is above 0.1: the largest capillary step the hard cases show "
     "stable where the particle scale's Ohnesorge number mu / sqrt(rho sigma h) = 0.0183 is "
     "below 0.05"),
    (GOOD.replace('shape = "box"', 'shape = "blob"'), "body[0].shape: must be one of"),
    (GOOD.replace("max = [1.0, 1.0]", "max = [0.0, 1.0]"), "body[0].max: must exceed min"),
    (GOOD.replace("[fluid]", "[fluid]\nviscosity = -1.0"), "fluid.viscosity: must be >= 0"),
    (GOOD.replace("[[wall]]", "[walls]"), "walls: unknown section"),
    (GOOD + '[[boundary]]\nkind = "inflow"\npolyline = [[0.0, 0.0], [0.0, 1.0]]\n',
     "boundary[0].velocity: is required for an inflow"),
    (GOOD + '[[boundary]]\nkind = "outflow"\npolyline = [[0.0, 0.0], [0.0, 1.0]]\n',
     "boundary[0].pressure: is required for an outflow"),
    (GOOD + '[[boundary]]\nkind = "outflow"\npolyline = [[0.0, 0.0], [0.0, 1.0]]\n'
     'pressure = 0.0\nvelocity = [1.0, 0.0]\n',
     "boundary[0].velocity: is not a setting of an outflow"),
    (GOOD + '[[boundary]]\nkind = "inflow"\npolyline = [[0.0, 0.0], [0.0, 1.0]]\n'
     'velocity = [1.0, 0.0]\n', "boundary[0].velocity: must point into the fluid"),
    (GOOD + '[pressure]\nrelaxation = 1.5\n', 'pressure.relaxation: 1.5 > 1 needs sweep = "gauss-seidel"'),
    (GOOD + '[pressure]\nsweep = "gauss-seidel"\nrelaxation = 2.0\n', "pressure.relaxation: must be <= 1.99"),
    (GOOD + '[pressure]\nsweep = "sor"\n', "pressure.sweep: must be one of"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_scene_gives_one_line_naming_the_field(text, message):
    with pytest.raises(SceneError) as error:
        parse(text, "bad.toml")
    assert str(error.value).startswith("bad.toml: ")
    assert message in str(error.value)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("viscosity, factor", [(0.0, 0.1), (0.01, 0.1), (0.03, 0.2), (0.1, 0.2)])
def test_the_capillary_factor_by_default_is_the_largest_allowed_at_the_damping(viscosity, factor):
    """Oh_h = mu / sqrt(rho sigma h) at h = 0.3: 0, 0.018, 0.055, 0.18 (below 0.05: underdamped)."""
    text = GOOD.replace("[fluid]", f"[fluid]\nsurface_tension = 1.0\nviscosity = {viscosity}")
    assert parse(text).time["capillary_factor"] == factor


@pytest.mark.parametrize("path", CASES, ids=os.path.basename)
def test_every_case_is_a_valid_scene(path):
    scene = load(path)
    assert scene.name == os.path.splitext(os.path.basename(path))[0]


def test_the_paper_cases_are_all_there():
    names = {os.path.splitext(os.path.basename(p))[0] for p in CASES}
    assert {"dam_break", "drop_circle", "drop_octagon", "drop_square", "collision_head_on",
            "collision_off_centre"} <= names


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fpm_petsc.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.serial  # starts the program in a subprocess: only in the serial pass of make test
def test_bad_scenes_stop_cleanly_and_write_nothing(tmp_path):
    behind = GOOD.replace("min = [0.0, 0.0]", "min = [-1.0, 0.0]")
    sparse = GOOD.replace('shape = "box"', 'shape = "disk"\ncenter = [0.5, 0.5]\nradius = 0.05'
                          ).replace("min = [0.0, 0.0]\nmax = [1.0, 1.0]\n", "")
    for text, message in [(behind, "body: fluid lies behind a wall"),
                          (sparse, "particles: particle"), ("x = ", "not valid TOML")]:
        scene = tmp_path / "scene.toml"
        scene.write_text(text)
        result = _cli("run", str(scene), "--output", str(tmp_path / "out"), cwd=tmp_path)
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
        assert message in result.stderr
        assert not (tmp_path / "out").exists()
