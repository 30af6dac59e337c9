"""Small scenes for the tests: a drop of fluid particles, free or with extra settings."""
from fpm_petsc.scene import parse

DISK = 'shape = "disk"\ncenter = [0.0, 0.0]\nradius = 1.0'
HEXAGON = 'shape = "regular_polygon"\ncenter = [0.0, 0.0]\ncircumradius = 0.8\nsides = 6'
SURFACE_TENSION = "viscosity = 0.1\nsurface_tension = 1.0"

TEMPLATE = """
[scene]
name = "{name}"
dimension = 2
end_time = {end_time}
[fluid]
{fluid}
[particles]
spacing = 0.1
smoothing_length = {h}
layout = "{layout}"
[[body]]
{body}
[time]
max_dt = 0.01
{extra}
"""


def drop_text(name="drop", end_time=0.05, fluid=SURFACE_TENSION, layout="lattice", body=DISK,
              h=0.31, extra=""):
    """The TOML text of a drop scene (spacing 0.1, max_dt 0.01) with the given settings."""
    return TEMPLATE.format(name=name, end_time=end_time, fluid=fluid, layout=layout, body=body,
                           h=h, extra=extra)


def drop_scene(**settings):
    return parse(drop_text(**settings), f"{settings.get('name', 'drop')}.toml")
