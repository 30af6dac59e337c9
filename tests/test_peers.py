"""scripts/peers/compare_dam_break.py: the scene it runs fpm-petsc on is the metre-scale dam
break with the variant's max_dt, rtol and (where given) strain_factor, and parses."""
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts", "peers"))
import compare_dam_break  # noqa: E402

from fpm_petsc.scene import parse


@pytest.mark.parametrize("strain_factor", [None, 0.0])
def test_the_compared_scene_takes_the_variant(strain_factor):
    scene = parse(compare_dam_break.scene_text(1e-2, 1e-6, strain_factor), "variant.toml")
    assert scene.scene["end_time"] == compare_dam_break.END_TIME
    assert scene.time["max_dt"] == 1e-2 and scene.pressure["rtol"] == 1e-6
    assert scene.time["strain_factor"] == (0.04 if strain_factor is None else strain_factor)
