"""The volume correction (effects/volume_correction.py): the fluid particles displaced by
grad psi, Lap psi = c, psi = 0 on the free surface, give back the share c of the volume that the
measure asks for, and leave the velocities as they are; the part is built only where a free
surface can move (by default, every 5 steps; 0 switches it off)."""
import numpy as np
import pytest

from fpm_petsc.diagnostics import geometry
from fpm_petsc.geometry import FLUID
from fpm_petsc.parallel import global_count
from fpm_petsc.scene import parse
from fpm_petsc.simulation import Simulation

from scenes import drop_scene, drop_text
from test_channel import CASE as CHANNEL

CORRECTED = "[pressure]\nvolume_correction = {largest}\nvolume_correction_every = 2"


def _disk_at_rest(comm, tmp_path, largest, layout):
    """A disk at rest with no forces, its target volume set 0.4% above its own."""
    text = drop_text(end_time=0.1, fluid="viscosity = 0.0", layout=layout,
                     extra=CORRECTED.format(largest=largest))
    out = comm.bcast(str(tmp_path / f"{layout}_{largest}"), root=0)
    sim = Simulation(comm, parse(text, "disk.toml"), output=out, quiet=True)
    first = geometry(comm, sim.state, sim.stepper.views.current(sim.state),
                     sim.physics.spacing)["volume"]
    sim.stepper.part("volume_correction").target = 1.004 * first
    return sim, first


@pytest.mark.parallel
@pytest.mark.parametrize("layout", ["lattice", "random"])
def test_a_disk_dilates_by_the_share_asked(comm, tmp_path, layout):
    """A correction every 2 steps, each at most 0.1% of the volume, toward a target 0.4% above
    the disk's: each dilates the fluid triangles by the share asked, c, to 0.2% of it (the skin,
    spacing^2 / 2 for each surface particle, keeps its size: measured 1.000909 after the first
    on 1, 2 and 3 ranks, the skin 9.1% of the volume; the random cloud's triangles 0.16% short
    of c), the volume reaches its target to 1e-5 by t = 0.14, the velocities stay exactly zero,
    each step's volume_corrected (the column) says its share, and the last shortfall, 3e-6, is
    left (below MIN_SHARE)."""
    sim, first = _disk_at_rest(comm, tmp_path, 1e-3, layout)
    state, volumes, shares = sim.state, [], []
    while state.time < 0.14 - 1e-9:
        shares.append(sim.stepper.step(state, 0.01).volume_corrected)  # the column's
        volumes.append(geometry(comm, state, sim.stepper.views.current(state),
                                sim.physics.spacing)["volume"] / first)
        assert not np.any(state["v"][state["kind"] == FLUID])
    skin = global_count(comm, state["free_surface"] & (state["kind"] == FLUID)) * 0.1 ** 2 / 2
    assert volumes[0] - 1 == pytest.approx(1e-3 * (1 - skin / first), abs=2e-6)
    assert volumes[1] == pytest.approx(volumes[0], abs=1e-12)  # no correction on odd steps
    assert shares[:5] == [1e-3, 0.0, 1e-3, 0.0, 1e-3]
    assert 1e-5 < shares[-4] < 1e-4 and shares[-2] == 0.0  # 3e-6 left: below MIN_SHARE
    assert volumes[-1] == pytest.approx(1.004, abs=1e-5)


def test_the_summary_sums_the_shares(comm, tmp_path):
    sim, _ = _disk_at_rest(comm, tmp_path, 1e-3, "lattice")
    corrected = sim.run()["invariants"]["volume_corrected"]
    # the 0.4% deficit takes dilatations summing to about 0.4% / 0.909 (each gives the measured
    # volume 91% of its share: the skin keeps its size); measured 0.4357% by t = 0.1
    assert 0.004 < corrected < 0.0044


def test_the_part_only_where_a_free_surface_can_move(comm):
    corrected = CORRECTED.format(largest=5e-3)
    assert Simulation(comm, drop_scene(extra=corrected), quiet=True).stepper.part(
        "volume_correction") is not None
    assert Simulation(comm, drop_scene(), quiet=True).stepper.part("volume_correction").every == 5
    off = "[pressure]\nvolume_correction = 0.0"
    assert Simulation(comm, drop_scene(extra=off), quiet=True).stepper.part(
        "volume_correction") is None
    with open(CHANNEL) as f:  # inflow and outflow: the volume is not the first one
        channel = f.read().replace("[pressure]", "[pressure]\nvolume_correction = 5e-3")
    assert Simulation(comm, parse(channel, "channel.toml"), quiet=True).stepper.part(
        "volume_correction") is None
