"""The fast subset of the hard cases (cases/hard/, scripts/stability.py: `make stability` runs
and judges them all): small versions run in-process for a few seconds each, asserting the
invariants of issue 10 that hold at their resolution; and the script's own references and
judging (pressure-impulse theory, Colagrossi's series, a failed run is a failed check).

What fails at this resolution is left to the suite, which reports it (docs/stability.md): the
square blocks' impact takes 0.207 of the kinetic energy at spacing 0.1 and 0.239 at 0.05 against
the theory's 0.270, and their measured volume jumps by the gap between their faces (+5.9% at
0.1) when they touch."""
import json
import os
import sys

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.geometry import FLUID, nearest_wall
from fpm_petsc.parallel import global_all, global_max, global_sum
from fpm_petsc.scene import SceneError, load, parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.study.measures import equivalent_radius

from compare import assert_same_state
from scenes import DISK, drop_scene

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import stability  # noqa: E402

HARD = os.path.join(os.path.dirname(__file__), "..", "cases", "hard")
CASES = os.path.join(os.path.dirname(__file__), "..", "cases")


def _scene_text(name, **replace):
    """The scene file of a case of cases/hard/ with some lines replaced (old text -> new text)."""
    with open(os.path.join(HARD, f"{name}.toml")) as f:
        text = f.read()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def _scene(name, **replace):
    """A case of cases/hard/ with some lines replaced, parsed."""
    return parse(_scene_text(name, **replace), f"{name}.toml")


def _rows(sim, steps=None, until=None):
    """Step the simulation (steps, or to the time `until`); the diagnostics row of each step."""
    rows = []
    while (steps is not None and len(rows) < steps) or (until is not None and
                                                          sim.state.time < until - 1e-12):
        dt = sim.time_step() if until is None else min(sim.time_step(), until - sim.state.time)
        info = sim.stepper.step(sim.state, dt)
        rows.append(sim._row(dt, info, 0.0))
    return {k: np.array([row[k] for row in rows]) for k in rows[0]}


# --- the references and the judging of scripts/stability.py -----------------------------------

def test_pressure_impulse_theory():
    """(8 w / (pi^3 l)) sum_{n odd} tanh(n pi l / w) / n^3: 0.2704 for a square block, 0.1357
    for l = 2 w, 1/2 for l = w / 2, and everything for a thin plate (l << w: tanh(n pi l / w)
    -> n pi l / w and 8 / pi^2 sum_{n odd} 1 / n^2 = 1)."""
    assert stability.impulse_share(1.0, 1.0) == pytest.approx(0.270415, abs=1e-6)
    assert stability.impulse_share(2.0, 1.0) == pytest.approx(0.135688, abs=1e-6)
    assert stability.impulse_share(0.5, 1.0) == pytest.approx(0.5, abs=1e-9)
    assert stability.impulse_share(1e-4, 1.0) == pytest.approx(1.0, abs=2e-3)


def test_colagrossis_series():
    """The series is -0.147343 rho omega^2 L^2 at the centre, 0 on the sides, and solves
    Lap p = 2 rho omega^2 (second differences at interior points)."""
    assert stability.colagrossi_pressure([0.0], [0.0])[0] == pytest.approx(-0.147343, abs=1e-6)
    side = np.linspace(-0.5, 0.5, 7)
    assert np.abs(stability.colagrossi_pressure(side, 0.5 + 0 * side)).max() < 1e-12
    assert np.abs(stability.colagrossi_pressure(-0.5 + 0 * side, side)).max() < 1e-12
    e = 1e-3
    for x, y in ((0.0, 0.0), (0.2, -0.1), (-0.3, 0.35)):
        points = np.array([(x, y), (x + e, y), (x - e, y), (x, y + e), (x, y - e)])
        p = stability.colagrossi_pressure(points[:, 0], points[:, 1], omega=2.0, terms=400)
        assert (p[1:].sum() - 4 * p[0]) / e ** 2 == pytest.approx(2 * 2.0 ** 2, rel=2e-3)


def test_every_hard_case_says_what_makes_it_hard_and_is_judged():
    names = sorted(f[:-5] for f in os.listdir(HARD) if f.endswith(".toml"))
    assert names == sorted(stability.CASES)
    assert len(names) >= 25
    for name in names:
        with open(os.path.join(HARD, f"{name}.toml")) as f:
            head = f.read().split("[scene]")[0]
        assert "# Hard:" in head and "# Checked" in head, name
        try:
            assert load(os.path.join(HARD, f"{name}.toml")).name == name
        except SceneError as error:  # refused up front: one line, naming the field
            assert "\n" not in str(error) and error.where, name


def _record(directory, **fields):
    record = dict(check_status=0, check_error="", status=0, error="", elapsed=1.0, command="-")
    record.update(fields)
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, "stability_run.json"), "w") as f:
        json.dump(record, f)


@pytest.mark.serial  # runs subprocesses
def test_a_failed_run_is_a_failed_check_and_not_an_earlier_run(tmp_path):
    directory = str(tmp_path / "square_capillary")
    os.makedirs(directory)
    with open(os.path.join(directory, "summary.json"), "w") as f:  # an earlier, good run
        json.dump({"end": "completed"}, f)
    record = stability.run_case("square_capillary", directory, ranks=1, program="false")
    assert record["status"] != 0 and record["check_status"] != 0
    assert not os.path.exists(os.path.join(directory, "summary.json"))
    result = stability.evaluate("square_capillary", directory)
    assert [ok for *_, ok in result["checks"]] == [False]


def test_a_refusal_counts_only_when_check_and_run_agree(tmp_path):
    line = "fpm-petsc: x.toml: particles.smoothing_length: h below the stable ratio"
    _record(str(tmp_path / "a"), check_status=2, check_error=line, status=2, error=line)
    agreed = stability.evaluate("dam_h20", str(tmp_path / "a"))
    assert agreed["outcome"].startswith("refused") and agreed["checks"][0][3]
    _record(str(tmp_path / "b"), check_status=0, status=2, error=line)
    assert not stability.evaluate("dam_h20", str(tmp_path / "b"))["checks"][0][3]


COARSE_BLOCKS = {  # the square blocks at spacing 0.1: h apart at t = 0.145, in contact at 0.25
    "spacing = 0.05": "spacing = 0.1", "smoothing_length = 0.155": "smoothing_length = 0.31",
    "min = [-1.15, -0.5]": "min = [-1.3, -0.5]", "max = [-0.15, 0.5]": "max = [-0.3, 0.5]",
    "min = [0.15, -0.5]": "min = [0.3, -0.5]", "max = [1.15, 0.5]": "max = [1.3, 0.5]",
    "max_dt = 2.5e-3": "max_dt = 5e-3"}


@pytest.mark.serial  # runs mpirun
def test_scenes_of_your_own_take_the_checks_every_case_takes(tmp_path):
    """`stability.py --scene`: the user's files run on 2 ranks into OUT/<file name> and are
    judged by the common checks, the report in OUT/stability.md. The coarse blocks in free
    flight (to t = 0.1) keep everything, momenta included (no walls, no gravity); to t = 0.36
    their impact takes a quarter of the energy, which an inviscid scene may lose only in the
    windows given with --impact; h at 2 spacings is refused by check and run alike."""
    files = {}
    for name, replace in (("free", {"end_time = 0.5": "end_time = 0.1"}),
                          ("impact", {"end_time = 0.5": "end_time = 0.36"}),
                          ("thin", {"smoothing_length = 0.31": "smoothing_length = 0.2"})):
        files[name] = str(tmp_path / f"{name}.toml")
        with open(files[name], "w") as f:
            f.write(_scene_text("blocks_square", **dict(COARSE_BLOCKS, **replace)))
    out = str(tmp_path / "out")
    assert stability.main(["--scene", *files.values(), "--output", out, "--ranks", "2"]) == 1
    with open(os.path.join(out, "stability.md")) as f:
        text = f.read()
    assert "2 of 3 scenes pass every check; failing: impact." in text
    assert "| impact | completed | inviscid: E kept for t in [0.005, 0.36] |" in text
    assert text.count("| momentum change / P_ref |") == 2  # free and impact: a free system
    assert "| thin | refused: fpm-petsc: " in text and "smoothing_length" in text
    free = stability.evaluate("free", os.path.join(out, "free"), files["free"])
    assert free["summary"]["ranks"] == 2 and all(ok for *_, ok in free["checks"])
    impact = stability.evaluate("impact", os.path.join(out, "impact"), files["impact"],
                                [(0.1, 0.3)])  # the stretches around the window given
    kept = [w for w, *_ in impact["checks"] if w.startswith("inviscid")]
    assert kept == ["inviscid: E kept for t in [0.005, 0.1]",
                    "inviscid: E kept for t in [0.3, 0.36]"]
    with pytest.raises(SystemExit):  # the hard cases know their impacts
        stability.main(["--fast", "--impact", "0", "1", "--output", out])


def test_energy_and_momentum_checks_see_a_rise_and_a_drift():
    scene = load(os.path.join(HARD, "collision_unequal.toml"))
    t = np.linspace(0.0, 1.0, 11)
    d = {"time": t, "total_energy": 10 + 0.2 * t, "dissipated_energy": 0 * t,
         "viscous_work": 0 * t, "kinetic_energy": 10 + 0 * t, "volume": np.pi + 0 * t,
         "momentum_x": 4.0 + 0.0 * t, "momentum_y": 0.05 * t, "angular_momentum": 0 * t,
         "surface_energy": 3.0 + 0 * t}
    checks = stability.energy_checks(scene, d)
    energy = {w.split(":")[0]: ok for w, _, _, ok in checks}
    assert energy == {"total energy E": False, "E + dissipated": False,  # +2% > 1%
                      "E + viscous work": True,  # reported, not judged
                      "E + dissipated from row to row": True}  # the measure's jumps: reported
    assert checks[-1][1].startswith("0.200% at t = ")  # E + D rises 0.02 a row
    d["surface_energy"] = 3.0 + 0.1 * (t > 0.65)  # the surface measure jumps at t = 0.7
    d["total_energy"] = 10 + 0.1 * (t > 0.65)
    assert stability.energy_checks(scene, d)[-1][1] == "1.000% at t = 0.7 (S 3 -> 3.1)"
    d["total_energy"] = 10 - 0.2 * t
    d["dissipated_energy"] = 0.15 * t
    d["viscous_work"] = 0.35 * t  # E + W +1.5%: reported only
    energy = {w.split(":")[0]: ok for w, _, _, ok in stability.energy_checks(scene, d)}
    assert energy == {"total energy E": True, "E + dissipated": True, "E + viscous work": True,
                      "E + dissipated from row to row": True}
    d["dissipated_energy"] = 0.35 * t  # the dissipation 0.35 where E fell 0.2: +1.5%
    energy = {w.split(":")[0]: ok for w, _, _, ok in stability.energy_checks(scene, d)}
    assert not energy["E + dissipated"]
    # P_ref from K_max = 10, M = pi: sqrt(M K / 2) = 3.96; a drift of 0.05 is 1.26% of it
    (_, _, _, momentum), (_, _, _, angular) = stability.momentum_checks(scene, d, [])
    assert not momentum and angular


# --- the fast subset ----------------------------------------------------------------------------

def test_the_rotating_patch_starts_with_colagrossis_pressure(comm):
    """Colagrossi's square in rigid rotation (side 1, omega = 1, spacing 0.05): the first
    step's pressure against the series (measured: 0.06% at the centre, RMS 0.07% of it)."""
    sim = Simulation(comm, _scene("rotating_patch", **{"spacing = 0.025": "spacing = 0.05",
                                                       "smoothing_length = 0.0775":
                                                       "smoothing_length = 0.155"}), quiet=True)
    sim.stepper.step(sim.state, 1e-3)
    fluid = sim.state["kind"] == FLUID
    x, p = sim.state["x"][fluid], sim.state["p"][fluid]
    error = p - stability.colagrossi_pressure(x[:, 0], x[:, 1])
    assert global_max(comm, np.abs(error), empty=0.0) < 0.005 * 0.147343
    r = np.hypot(x[:, 0], x[:, 1])
    centre = global_max(comm, np.where(r < 0.01, -p, -np.inf), empty=-np.inf)  # -p there
    assert centre == pytest.approx(0.147343, rel=0.005)


def test_square_blocks_fly_freely_and_the_impact_only_takes_energy(comm):
    """Two square inviscid blocks (side 1, spacing 0.1) at +-1 m/s, 6 spacings apart: the
    kinetic energy is kept exactly while their faces are more than h apart (t < 0.145), the
    impact (in contact at t = 0.25) takes some, never more than the theory's 0.270 + 0.02, and
    the energy never rises; the momentum stays zero."""
    scene = _scene("blocks_square", **COARSE_BLOCKS)
    d = _rows(Simulation(comm, scene, quiet=True), until=0.36)
    k = d["kinetic_energy"]
    free = d["time"] < 0.14
    assert np.abs(k[free] / k[0] - 1).max() < 1e-6
    assert k.max() <= k[0] * (1 + 1e-9)
    lost = 1 - k[-1] / k[0]  # measured 0.249 (2026-12-25)
    assert 0.1 < lost < stability.impulse_share(1.0, 1.0) + 0.02
    assert np.hypot(d["momentum_x"], d["momentum_y"]).max() < 0.01 * 1.0  # one block's is 1


def test_a_block_meets_a_wall_unbraked_and_the_impact_takes_the_theorys_share(comm):
    """A square inviscid block (side 1, spacing 0.1) at 1 m/s, its face 4 spacings from a
    free-slip wall: the kinetic energy is kept exactly until the face is WALL_CONTACT = 1.5
    spacings from the wall (t = 0.25; before, the bulk's stencils met the wall at rest across
    the gas from 2 spacings on and braked it: K = 0.457 at t = 0.255), the impact then takes
    0.24 of it within a step (theory 0.270; before, 0.14 by t = 0.3 and more later), no
    particle crowds into another at the wall (before, 11 of 121 merged by t = 0.45), and the
    energy never rises."""
    scene = _scene("block_wall", **{
        "spacing = 0.05": "spacing = 0.1", "smoothing_length = 0.155": "smoothing_length = 0.31",
        "min = [-1.2, -0.5]": "min = [-1.4, -0.5]", "max = [-0.2, 0.5]": "max = [-0.4, 0.5]",
        "max_dt = 2.5e-3": "max_dt = 5e-3"})
    d = _rows(Simulation(comm, scene, quiet=True), until=0.6)
    k = d["kinetic_energy"]
    assert np.abs(k[d["time"] < 0.24] / k[0] - 1).max() < 1e-9
    lost = 1 - np.interp(0.3, d["time"], k) / k[0]  # measured 0.247 (2026-12-25)
    assert stability.impulse_share(1.0, 1.0) - 0.07 < lost < stability.impulse_share(1.0, 1.0)
    assert (d["n_fluid"] == d["n_fluid"][0]).all()
    assert k.max() <= k[0] * (1 + 1e-9)


def test_a_drop_at_rest_stays_at_rest(comm):
    """The drop at rest (cases/hard/drop_rest.toml) for 200 steps: the mean pressure within
    1% of sigma / R (measured 0.15%), the spurious currents decaying (the largest speed of the
    last 50 steps below a tenth of the first 50's: measured 2e-4 against 0.016), the same 63
    surface particles throughout, no rise of E + D."""
    scene = _scene("drop_rest")
    d = _rows(Simulation(comm, scene, quiet=True), steps=200)
    radius = equivalent_radius(scene)  # the measured volume counts the surface's skin
    assert np.abs(d["mean_pressure"] * radius - 1).max() < 0.01
    assert d["max_speed"][-50:].max() < 0.1 * d["max_speed"][:50].max()
    assert (d["n_free_surface"] == d["n_free_surface"][0]).all()
    budget = d["total_energy"] + d["dissipated_energy"]
    assert budget.max() <= budget[0] * (1 + 1e-6)


def test_a_dam_break_at_h_three_spacings(comm):
    """The dam break at h = 3 spacings (cases/hard/dam_h30.toml) for 30 steps: volume within
    2%, E and E + D never above their first values by 1% (measured 0.15%, 0.09%, 0.18% at 40
    steps), no fluid particle behind a wall, none closer than a quarter spacing to one."""
    scene = _scene("dam_h30")
    sim = Simulation(comm, scene, quiet=True)
    d = _rows(sim, steps=30)
    assert all(np.isfinite(v).all() for k, v in d.items() if k != "front_x")
    assert np.abs(d["volume"] / d["volume"][0] - 1).max() < 0.02
    for series in (d["total_energy"], d["total_energy"] + d["dissipated_energy"]):
        assert (series - series[0]).max() < 0.01 * d["total_energy"][0]
    fluid = sim.state["x"][sim.state["kind"] == FLUID]
    side, distance, _ = nearest_wall(scene.walls, fluid)
    assert global_all(comm, (side <= 0).all())
    assert global_all(comm, (distance >= 0.25 * 0.0042 - 1e-12).all())


def test_unequal_drops_in_free_flight_keep_their_momentum(comm):
    """Unequal drops (R = 1 at +4 m/s, R = 0.5 at -4 m/s) 1 apart, more than h: for 30 steps,
    before they touch, the momentum 3 pi is kept to 1e-8 of the larger drop's 4 pi (measured
    6e-11), the kinetic energy to 1e-9, and the angular momentum to 1e-3 of 4 pi R (R = 1):
    measured 2e-11 on one rank, but 1.1e-3 (8e-5 of it) on two in the first 10 steps, in steps
    of 2.66e-4: the particles' own volumes move between particles where two ranks triangulate
    the lattice's square cells (four points on a circle) along different diagonals."""
    d = _rows(Simulation(comm, _scene("collision_unequal", **{"center = [0.6, 0.0]":
                                                               "center = [1.5, 0.0]"}),
                         quiet=True), steps=30)
    reference = 4 * np.pi  # the larger drop's rho V U
    assert d["momentum_x"][0] == pytest.approx(3 * np.pi, rel=0.01)
    drift = np.hypot(d["momentum_x"] - d["momentum_x"][0], d["momentum_y"])
    assert drift.max() < 1e-8 * reference
    assert np.abs(d["angular_momentum"] - d["angular_momentum"][0]).max() < 1e-3 * reference
    assert np.abs(d["kinetic_energy"] / d["kinetic_energy"][0] - 1).max() < 1e-9


def test_drops_closer_than_h_do_not_couple_across_the_gas(comm):
    """The unequal drops 2 spacings apart (closer than h = 3.1 spacings) at +-4 m/s: no
    neighbour pair joins the two drops across the gap on the first view, and for the 2 steps
    that keep the gap above 1.6 spacings the kinetic energy is kept to 1e-9 (measured 9e-14;
    0.58% with the stencils reaching across, surface.across_surface)."""
    sim = Simulation(comm, _scene("collision_unequal"), quiet=True)
    view, _, _ = sim.stepper.geometry(sim.state)
    small = view.x[:, 0] > 0.0  # the drop of R = 0.5 (its left edge at x = 0.1)
    rows = view.neighbours.rows()
    assert global_all(comm, (small[rows] == small[view.neighbours.idx]).all())
    view.destroy()
    d = _rows(Simulation(comm, _scene("collision_unequal"), quiet=True), until=0.005)
    assert len(d["time"]) == 3
    assert np.abs(d["kinetic_energy"][:2] / d["kinetic_energy"][0] - 1).max() < 1e-9


def test_facing_surfaces_are_cut_at_any_angle(comm):
    """The paper's head-on collision (lattice drops 2 spacings apart at +-4 m/s): for the 4
    steps before the flags say they touch, no neighbour pair joins the two drops, and the
    kinetic energy is kept to 1e-9 (before, two surface particles across the gap more than 60
    degrees off their normals stayed neighbours: 4 and 8 such pairs in steps 3 and 4, and the
    kinetic energy rose 0.2% by step 5; design-notes.md, "Stencils cut across the gas")."""
    sim = Simulation(comm, load(os.path.join(CASES, "collision_head_on.toml")), quiet=True)
    state = sim.state
    fluid = state["kind"] == FLUID

    def kinetic():
        return global_sum(comm, 0.5 * state["mass"][fluid] @ (state["v"][fluid] ** 2).sum(1))

    first = kinetic()
    for _ in range(4):
        sim.stepper.step(state, sim.time_step())
        fluid = state["kind"] == FLUID
        view = sim.stepper.views.current(state)
        right = view.x[:, 0] > 0.0
        rows, idx = view.neighbours.rows(), view.neighbours.idx
        joined = (right[rows] != right[idx]) & view.fluid_l[rows] & view.fluid_l[idx]
        assert global_all(comm, not joined.any())
        assert abs(kinetic() / first - 1) < 1e-9


@pytest.mark.multirank
def test_a_displaced_cloud_steps_alike_on_one_and_all_ranks(comm):
    """The drop with 10% of its particles displaced by half a spacing (cloud_displaced: merging
    and filling from the first step) takes 6 steps with the same particles per id on one rank
    and on all."""
    scene = _scene("cloud_displaced", **{"rtol = 1e-10": "rtol = 1e-12"})
    states = []
    for c in (comm, MPI.COMM_SELF):
        sim = Simulation(c, scene, quiet=True)
        for _ in range(6):
            sim.stepper.step(sim.state, sim.time_step())
        states.append(sim.state)
    assert_same_state(comm, states[0], states[1], tolerance=1e-6)


@pytest.mark.parallel
def test_a_fluid_thinner_than_its_stencils_is_warned_of_once(comm, tmp_path, capfd):
    """A strip of three rows has most of its particles on the free surface: the run warns
    once on stderr (rank 0) and summary.json says the share; a disk of radius 10 spacings (18%
    on the surface) runs without the warning."""
    strip = 'shape = "box"\nmin = [0.0, 0.0]\nmax = [3.0, 0.2]'
    for name, body, thin in (("strip", strip, True), ("disk", DISK, False)):
        out = comm.bcast(str(tmp_path / name), root=0)
        sim = Simulation(comm, drop_scene(name=name, body=body, end_time=0.03,
                                          fluid="viscosity = 0.0"), output=out, quiet=True)
        share = sim.run()["accuracy"]["surface_share_max"]
        warnings = capfd.readouterr().err.count("thinner than its stencils")
        assert (share > 0.5) == thin, (name, share)
        assert warnings == (1 if thin and comm.rank == 0 else 0), name
