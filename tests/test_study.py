"""`fpm-petsc study`: study files and their variants, the error measures against runs whose
answer is known, and small studies run end to end (1 and 2 ranks, resumed, a failed variant)."""
import glob
import json
import math
import os
import subprocess
import sys
import tomllib

import h5py
import numpy as np
import pytest

from fpm_petsc.io.toml_writer import dumps
from fpm_petsc.scene import load, parse
from fpm_petsc.simulation import Simulation
from fpm_petsc.study.command import Record, run_study
from fpm_petsc.study.measures import (MEASURES, MeasureError, Run, _reference_csv,
                                      laplace_pressure, rayleigh_period)
from fpm_petsc.study.problem import parse_problem, solve_problem
from fpm_petsc.study.report import observed_orders, pareto_front, rows
from fpm_petsc.study.runner import Outcome, _wait, completed_summary
from fpm_petsc.study.spec import StudyError, load_study

from scenes import drop_text
from test_hydrostatic import TANK as TANK_AT_REST

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASES = os.path.join(ROOT, "cases")
STUDY = """
[study]
scene = "drop.toml"
reference = "laplace"
ranks = {ranks}
[set]
"scene.end_time" = 0.02
[vary]
{vary}
"""
TANK = TANK_AT_REST.replace("end_time = 0.2", "end_time = 0.02") + "[output]\nevery = 0.005\n"


def _study(tmp_path, vary='"pressure.solver" = ["krylov", "local"]', ranks=1, extra="",
           scene=None):
    """Write drop.toml (a lattice disk R = 1, sigma = 1) and study.toml; the study's path."""
    (tmp_path / "drop.toml").write_text(scene or drop_text())
    path = tmp_path / "study.toml"
    path.write_text(STUDY.format(ranks=ranks, vary=vary) + extra)
    return str(path)


def _diagnostics(directory, **columns):
    """A synthetic diagnostics.csv with the given columns."""
    os.makedirs(directory, exist_ok=True)
    names = list(columns)
    with open(os.path.join(directory, "diagnostics.csv"), "w") as f:
        f.write(",".join(names) + "\n")
        for row in zip(*columns.values()):
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    return directory


def _snapshot(directory, index, time, position, kind, **fields):
    """A synthetic snapshots/particles_NNNNN.h5 (vectors stored with z = 0, as a run's)."""
    os.makedirs(os.path.join(directory, "snapshots"), exist_ok=True)
    with h5py.File(os.path.join(directory, "snapshots", f"particles_{index:05d}.h5"), "w") as f:
        f.attrs["time"] = time
        f["position"] = np.column_stack([position, np.zeros(len(position))])
        f["kind"] = np.asarray(kind, np.int8)
        for name, value in fields.items():
            f[name] = np.column_stack([value, np.zeros(len(value))]) if value.ndim == 2 else value


def _measure(name, directory, settings, options=None, reference=None):
    measure = MEASURES[name]
    defaults = {f.name: f.default for f in measure.options}
    return measure.compute(Run(directory, settings, reference), {**defaults, **(options or {})})


def _shared_run(comm, tmp_path, scene):
    """Run the scene in-process on all ranks into one directory; the directory."""
    out = comm.bcast(str(tmp_path / "run"), root=0)
    summary = Simulation(comm, scene, output=out, quiet=True).run()
    comm.Barrier()
    assert summary["end"] == "completed"
    return out


# -- study files and variants --------------------------------------------------------------------

def test_variants_are_every_combination_with_stable_names_and_refined_resolution(tmp_path):
    path = _study(tmp_path, vary='refine = [1, 2]\n"pressure.solver" = ["krylov", "local"]')
    study = load_study(path)
    names = [v.name for v in study.variants]
    assert names == ["refine=1,pressure.solver=krylov", "refine=1,pressure.solver=local",
                     "refine=2,pressure.solver=krylov", "refine=2,pressure.solver=local"]
    assert [v.name for v in load_study(path).variants] == names
    assert [v.text for v in load_study(path).variants] == [v.text for v in study.variants]
    fine = study.variants[3].settings
    assert fine.particles["spacing"] == pytest.approx(0.05)
    assert fine.particles["smoothing_length"] == pytest.approx(0.155)
    assert fine.pressure["solver"] == "local" and fine.scene["end_time"] == 0.02
    assert fine.output["directory"] == "."
    assert parse(study.variants[3].text).particles == fine.particles


def test_h_over_spacing_sets_h_after_refine_and_list_entries_take_an_index(tmp_path):
    path = _study(tmp_path, vary="h_over_spacing = [2.5, 3.5]")
    text = (tmp_path / "study.toml").read_text().replace(
        '"scene.end_time" = 0.02', '"scene.end_time" = 0.02\nrefine = 2\n"body.0.radius" = 0.8')
    (tmp_path / "study.toml").write_text(text)
    study = load_study(path)
    for variant, ratio in zip(study.variants, (2.5, 3.5)):
        assert variant.spacing == pytest.approx(0.05)
        assert variant.smoothing_length == pytest.approx(ratio * 0.05)
        assert variant.settings.bodies[0].params["radius"] == 0.8


def test_unquoted_dotted_keys_mean_the_same_as_quoted_ones(tmp_path):
    quoted = load_study(_study(tmp_path, vary='"pressure.rtol" = [1e-6, 1e-9]'))
    unquoted = load_study(_study(tmp_path, vary="pressure.rtol = [1e-6, 1e-9]"))
    assert [v.name for v in quoted.variants] == [v.name for v in unquoted.variants] == [
        "pressure.rtol=1e-06", "pressure.rtol=1e-09"]
    assert [v.text for v in quoted.variants] == [v.text for v in unquoted.variants]


def test_every_example_study_file_is_valid():
    paths = glob.glob(os.path.join(ROOT, "studies", "*.toml"))
    assert len(paths) >= 2
    for path in paths:
        assert len(load_study(path).variants) >= 2, path


def test_the_toml_writer_gives_every_case_back():
    for path in glob.glob(os.path.join(CASES, "*.toml")):
        with open(path, "rb") as f:
            data = tomllib.load(f)
        assert tomllib.loads(dumps(data, header="a comment\nand another")) == data, path
    data = {"a": {"text": 'quote " and \\ and é', "inf": math.inf, "nested": {"k-1": [1, 2.5]}}}
    assert tomllib.loads(dumps(data)) == data


BAD_STUDIES = [
    ("[runs]\nx = 1\n", "runs: unknown table"),
    ('[set]\n"scene.end_time" = 1.0\n', "study: table is required"),
    ('[study]\nscene = "drop.toml"\n', "study.reference: is required"),
    ('[study]\nscene = "drop.toml"\nreference = "exact"\n', "study.reference: must be one of"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\ncolour = 1\n',
     "study.colour: unknown field"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\nranks = 0\n',
     "study.ranks: must be >= 1"),
    ('[study]\nreference = "laplace"\n', "study.scene: give either"),
    ('[study]\nscene = "nowhere.toml"\nreference = "laplace"\n', "study.scene: "),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[set]\n"pressure.solver" = "cg"\n',
     "set.pressure.solver: must be one of 'krylov', 'local', not 'cg'"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[vary]\n"pressure.solvr" = ["x"]\n',
     "vary.pressure.solvr: unknown field"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[vary]\n"pressure.rtol" = 1e-6\n',
     "vary.pressure.rtol: must be a non-empty array"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[vary]\nrefine = [2, 2]\n',
     "vary.refine: lists 2 twice"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[vary]\nrefine = [1, -1]\n',
     "vary.refine[1]: must be > 0"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[vary]\nh_over_spacing = [3, 1.5]\n',
     "vary.h_over_spacing: h = 0.15 is below 2.35 spacings"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[set]\nh_over_spacing = 3\n'
     '"particles.smoothing_length" = 0.3\n', "set.h_over_spacing: sets particles.smoothing_l"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[set]\nrefine = 2\n[vary]\n'
     'refine = [1, 2]\n', "vary.refine: is in [set] too"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[set]\n"body.3.radius" = 0.5\n',
     "set.body.3.radius: body has 1 entries: no entry '3'"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[set]\n"scene.end_time" = 1979-05-27\n',
     "set.scene.end_time: must be a string, number"),
    ('[study]\nscene = "drop.toml"\nreference = "dam_break_front"\n',
     "study.reference: 'dam_break_front' needs gravity (variant base)"),
    ('[study]\nscene = "drop.toml"\nreference = "poisson"\n',
     "study.reference: 'poisson' needs study.problem"),
    ('[study]\nproblem = "poisson"\nreference = "laplace"\n',
     "study.reference: 'laplace' needs study.scene"),
    ('[study]\nscene = "drop.toml"\nreference = "laplace"\n[measure]\nafter = 1.0\n',
     "measure.after: unknown field"),
    ('[study]\nscene = "drop.toml"\nreference = "self"\n[measure]\nseries = "colour"\n',
     "measure.series: must be one of"),
    ('[study]\nscene = "drop.toml"\nreference = "self"\n[measure]\nvariant = "refine=9"\n',
     "measure.variant: no variant 'refine=9' (variants: base)"),
    ('[study]\nproblem = "poisson"\nreference = "poisson"\n[vary]\nrefine = [1, 1.5]\n',
     "vary.refine[1]: must be an integer"),
    ('[study]\nproblem = "poisson"\nreference = "poisson"\n[set]\n"problem.side" = 3\n',
     "set.problem.side: must be >= 5"),
    ("[study\n", "not valid TOML"),
]


@pytest.mark.parametrize("text, message", BAD_STUDIES)
def test_bad_study_files_get_one_line_errors_naming_the_file_and_field(tmp_path, text, message):
    (tmp_path / "drop.toml").write_text(drop_text())
    path = tmp_path / "study.toml"
    path.write_text(text)
    with pytest.raises(StudyError) as caught:
        load_study(str(path))
    assert str(caught.value).startswith(f"{path}: ")
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_changed_scene_or_rank_count_is_no_completed_run(tmp_path):
    study = load_study(_study(tmp_path))
    variant = study.variants[0]
    directory = tmp_path / "run"
    directory.mkdir()
    (directory / "scene.toml").write_text(variant.text)
    (directory / "summary.json").write_text(json.dumps({"end": "completed", "ranks": 1}))
    assert completed_summary(str(directory), variant, study.target, 1)["end"] == "completed"
    assert completed_summary(str(directory), variant, study.target, 2) is None
    assert completed_summary(str(directory), study.variants[1], study.target, 1) is None
    (directory / "summary.json").write_text(json.dumps({"end": "stopped", "ranks": 1}))
    assert completed_summary(str(directory), variant, study.target, 1) is None


def test_the_pareto_front_and_the_observed_order(tmp_path):
    study = load_study(_study(tmp_path, vary="refine = [1, 2, 4, 8]"))
    records = [Record(v, Outcome("completed", False, "", {"wall_seconds": wall, "steps": 1},
                                 wall), "completed", error, "", "")
               for v, (wall, error) in zip(study.variants, ((1, 0.1), (2, 0.05), (3, 0.08),
                                                            (4, 0.01)))]
    assert pareto_front(records) == ["refine=1", "refine=2", "refine=8"]
    assert [row["pareto"] for row in rows(study, records)] == ["yes", "yes", "no", "yes"]
    exact = [Record(r.variant, r.outcome, "completed", 3 * r.variant.spacing ** 2, "", "")
             for r in records]
    assert observed_orders(study, exact) == {"all variants": pytest.approx(2.0)}


def test_a_variant_past_its_time_limit_is_stopped():
    process = subprocess.Popen(["sleep", "30"])
    assert _wait(process, 0.2) is True
    assert process.returncode != 0


# -- the measures against runs whose answer is known ---------------------------------------------

def test_laplace_and_circle_pressure_on_a_lattice_drop_whose_pressure_is_sigma_over_r(comm,
                                                                                       tmp_path):
    scene = parse(drop_text(end_time=0.03), "drop.toml")
    out = _shared_run(comm, tmp_path, scene)
    assert _measure("laplace", out, scene).error < 1e-6
    assert _measure("circle_pressure", out, scene).error < 1e-6


def test_laplace_uses_the_equivalent_radius_and_circle_pressure_the_worst_row(tmp_path):
    square = parse(drop_text(body='shape = "box"\nmin = [-0.5, -0.5]\nmax = [0.5, 0.5]'))
    expected = math.sqrt(math.pi)  # sigma / R_eq, R_eq = sqrt(1 / pi)
    out = _diagnostics(str(tmp_path), time=[0.1, 0.2, 0.3],
                       mean_pressure=expected * np.array([1.05, 0.98, 1.01]))
    assert _measure("laplace", out, square).error == pytest.approx(0.01)
    assert _measure("circle_pressure", out, square).error == pytest.approx(0.05)
    assert _measure("circle_pressure", out, square, {"after": 0.15}).error == pytest.approx(0.02)
    octagon, pair = (load(os.path.join(CASES, f"{n}.toml")) for n in ("drop_octagon",
                                                                       "collision_head_on"))
    assert laplace_pressure(octagon) == pytest.approx(1 / math.sqrt(2 * math.sqrt(2) / math.pi))
    assert laplace_pressure(pair) == pytest.approx(1 / math.sqrt(2))  # two disks of R = 1


def test_oscillating_drop_period_against_rayleigh(tmp_path):
    drop = parse(drop_text())  # R = 1, rho = 1, sigma = 1
    period = rayleigh_period(drop)
    assert period == pytest.approx(2 * math.pi / math.sqrt(6))
    t = np.linspace(0, 3 * period, 3001)
    for speed, error in ((1.0, 0.0), (1.1, 1 / 1.1 - 1)):
        swing = 0.05 * np.exp(-0.3 * t) * np.cos(speed * 2 * np.pi * t / period)
        out = _diagnostics(str(tmp_path / f"{speed}"), time=t, x_min=-1 - swing, x_max=1 + swing,
                           y_min=-1 + swing, y_max=1 - swing)
        assert _measure("oscillating_drop", out, drop).error == pytest.approx(abs(error),
                                                                              abs=1e-4)
    short = _diagnostics(str(tmp_path / "short"), time=t[:100], x_min=-np.ones(100),
                         x_max=np.ones(100), y_min=-np.ones(100), y_max=np.ones(100))
    with pytest.raises(MeasureError, match="crosses zero 0 time"):
        _measure("oscillating_drop", short, drop)


def test_dam_break_front_rms_against_martin_moyce(tmp_path):
    scene = load(os.path.join(CASES, "dam_break.toml"))
    a, rate = 0.1, math.sqrt(2 * 9.81 / 0.1)
    ref = _reference_csv("martin_moyce_1952_front_n2.csv")
    t = np.union1d(np.linspace(0, 3.5 / rate, 200), ref[:, 0] / rate)
    front = a * np.interp(t * rate, ref[:, 0], ref[:, 1])
    for offset in (0.0, 0.1):
        out = _diagnostics(str(tmp_path / f"{offset}"), time=t, front_x=front + offset * a)
        assert _measure("dam_break_front", out, scene).error == pytest.approx(offset, abs=1e-9)
    early = _diagnostics(str(tmp_path / "early"), time=t[t * rate < 2], front_x=front[t * rate < 2])
    with pytest.raises(MeasureError, match="before the reference"):
        _measure("dam_break_front", early, scene)


def test_poiseuille_profile_and_flux_against_the_parabola(tmp_path):
    scene = load(os.path.join(CASES, "channel_poiseuille.toml"))
    x, y = np.meshgrid(np.arange(0.05, 3.0, 0.1), np.arange(0.1, 0.95, 0.1))
    position = np.column_stack([x.ravel(), y.ravel()])
    flux = 1.0 * (1.0 - 0.1)  # U (H - spacing)
    u = 6 * flux * position[:, 1] * (1 - position[:, 1])
    kind = np.zeros(len(position))
    for scale, error in ((1.0, 0.0), (1.03, 0.03)):
        out = str(tmp_path / f"{scale}")
        _snapshot(out, 0, 0.2, position, kind, velocity=np.zeros_like(position))  # not steady
        for k, time in enumerate((1.0, 1.5), 1):
            velocity = np.column_stack([scale * u, np.zeros(len(u))])
            _snapshot(out, k, time, position, kind, velocity=velocity)
        assert _measure("poiseuille", out, scene).error == pytest.approx(error, abs=1e-12)


def test_hydrostatic_tank_pressure_against_rho_g_depth(comm, tmp_path):
    scene = parse(TANK, "tank.toml")
    out = _shared_run(comm, tmp_path, scene)
    assert _measure("hydrostatic", out, scene).error < 0.02
    fake = str(tmp_path / f"fake{comm.rank}")
    y = np.linspace(0.01, 0.39, 20)
    position = np.column_stack([np.full(20, 0.2), y])
    pressure = 1000 * 9.81 * (0.4 - y) + 0.05 * 1000 * 9.81 * 0.4
    _snapshot(fake, 0, 0.0, position, np.zeros(20), pressure=np.zeros(20))  # t = 0: not solved
    _snapshot(fake, 1, 0.01, position, np.zeros(20), pressure=pressure)
    assert _measure("hydrostatic", fake, scene).error == pytest.approx(0.05)


def test_taylor_green_measure_against_the_decaying_vortex(tmp_path):
    """The exact vortex at t = 0.5 (nu = 0.01, U = 2, the box [1, 3)^2) measures 0; the same
    speeds 1% too fast measure 1%; a box not periodic in both directions is refused."""
    scene = parse(open(os.path.join(ROOT, "cases", "taylor_green.toml")).read().replace(
        "min = [0.0, 0.0]\nmax = [1.0, 1.0]", "min = [1.0, 1.0]\nmax = [3.0, 3.0]"))
    rng = np.random.default_rng(3)
    x = 1.0 + 2.0 * rng.random((400, 2))
    k = np.pi  # 2 pi / L, L = 2
    decay = 2.0 * np.exp(-2 * k * k * 0.01 * 0.5)
    u = decay * np.stack([-np.cos(k * (x[:, 0] - 1)) * np.sin(k * (x[:, 1] - 1)),
                          np.sin(k * (x[:, 0] - 1)) * np.cos(k * (x[:, 1] - 1))], axis=1)
    for name, factor, expected in (("exact", 1.0, 0.0), ("fast", 1.01, 0.01)):
        _snapshot(str(tmp_path / name), 0, 0.5, x, np.zeros(400), velocity=factor * u)
        error = _measure("taylor_green", str(tmp_path / name), scene, {"speed": 2.0}).error
        assert error == pytest.approx(expected, abs=1e-12)
    assert "periodic in x and y" in MEASURES["taylor_green"].needs(
        parse(drop_text()), {"speed": 1.0})


def test_poisson_measure_is_the_manufactured_problems_error_and_converges(comm, tmp_path):
    out = comm.bcast(str(tmp_path), root=0)
    errors = []
    for side in (17, 33):
        problem = parse_problem(f"[problem]\nside = {side}\n[pressure]\nrtol = 1e-10\n")
        summary = solve_problem(comm, problem)
        assert summary["end"] == "completed" and summary["ranks"] == comm.size
        directory = os.path.join(out, str(side))
        if comm.rank == 0:
            os.makedirs(directory)
            with open(os.path.join(directory, "summary.json"), "w") as f:
                json.dump(summary, f)
        comm.Barrier()
        errors.append(_measure("poisson", directory, problem).error)
        assert errors[-1] == summary["errors"]["max"]
        assert _measure("poisson", directory, problem, {"norm": "rms"}).error == \
            summary["errors"]["rms"]
    assert errors[0] < 0.05 and errors[1] < errors[0] / 3  # second order: about 4x


def test_self_measure_against_the_reference_series(tmp_path):
    drop = parse(drop_text())
    t = np.linspace(0, 2, 201)
    ref = Run(_diagnostics(str(tmp_path / "fine"), time=t, mean_pressure=1 + 0.1 * np.sin(t)),
              drop)
    coarse = t[::4]
    same = _diagnostics(str(tmp_path / "same"), time=coarse,
                        mean_pressure=1 + 0.1 * np.sin(coarse))
    shifted = _diagnostics(str(tmp_path / "shifted"), time=coarse,
                           mean_pressure=1.01 + 0.1 * np.sin(coarse))
    assert _measure("self", same, drop, reference=ref).error < 1e-4
    assert _measure("self", shifted, drop, reference=ref).error == pytest.approx(0.01 / 1.1,
                                                                                 rel=1e-3)
    assert _measure("self", ref.directory, drop, reference=ref).error == 0.0


@pytest.mark.multirank
def test_the_study_command_refuses_to_run_under_mpirun(comm, tmp_path):
    from argparse import Namespace

    from fpm_petsc.cli import study

    args = Namespace(study=str(tmp_path / "study.toml"), output=str(tmp_path / "out"),
                     list=False)
    assert study(comm, args) == 2
    assert not (tmp_path / "out").exists()


# -- small studies, run end to end ---------------------------------------------------------------

@pytest.mark.serial  # starts mpirun: only in the serial pass of make test
def test_a_small_study_runs_on_two_ranks_and_a_rerun_keeps_completed_variants(tmp_path):
    study = load_study(_study(tmp_path, ranks=2))
    output = str(tmp_path / "out")
    os.makedirs(output)
    lines = []
    records = run_study(study, output, say=lines.append)
    assert [r.status for r in records] == ["completed", "completed"]
    table = rows(study, records)
    assert [row["variant"] for row in table] == ["pressure.solver=krylov",
                                                 "pressure.solver=local"]
    assert all(float(row["error"]) < 1e-6 and row["steps"] == 2 and row["particles"] == 356
               and float(row["stage_pressure"]) > 0 for row in table)
    summaries = sorted(glob.glob(os.path.join(output, "runs", "*", "summary.json")))
    assert [json.load(open(p))["ranks"] for p in summaries] == [2, 2]
    stamps = [os.stat(p).st_mtime_ns for p in summaries]
    again = run_study(study, output, say=lines.append)
    assert all(r.outcome.resumed and r.status == "completed" for r in again)
    assert [os.stat(p).st_mtime_ns for p in summaries] == stamps
    assert [r.error for r in again] == [r.error for r in records]
    assert "completed earlier" in lines[-1]


@pytest.mark.serial
def test_a_study_on_one_rank_records_a_failed_variant_and_goes_on(tmp_path):
    path = _study(tmp_path, vary='"time.min_dt" = [1.0, 1e-9]')
    output = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "fpm_petsc.cli", "study", path, "--output",
                             str(output)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr
    assert "[1/2] time.min_dt=1.0: failed" in result.stdout and "min_dt" in result.stdout
    with open(output / "study.csv") as f:
        table = f.read().splitlines()
    assert len(table) == 3 and ",failed," in table[1] and ",completed," in table[2]
    failed = json.loads((output / "runs" / "time.min_dt=1.0" / "run.json").read_text())
    assert failed["exit_status"] == 1
    for name in ("study.md", "error_vs_wall.png", "error_vs_resolution.png", "cost_per_step.png"):
        assert (output / name).exists(), name


@pytest.mark.serial
def test_a_poisson_study_on_two_ranks_measures_the_observed_order(tmp_path):
    path = tmp_path / "poisson.toml"
    path.write_text('[study]\nproblem = "poisson"\nreference = "poisson"\nranks = 2\n[set]\n'
                    '"problem.side" = 9\n"pressure.rtol" = 1e-10\n[vary]\nrefine = [1, 2]\n')
    study = load_study(str(path))
    output = str(tmp_path / "out")
    os.makedirs(output)
    records = run_study(study, output, say=lambda line: None)
    assert [r.variant.settings["problem"]["side"] for r in records] == [9, 17]
    errors = [r.error for r in records]
    assert errors[0] > errors[1] and all(r.status == "completed" for r in records)
    assert observed_orders(study, records)["all variants"] == pytest.approx(2, abs=0.3)


@pytest.mark.serial
def test_a_bad_study_file_stops_the_command_with_one_line(tmp_path):
    path = _study(tmp_path, vary='"pressure.solver" = ["cg"]')
    result = subprocess.run([sys.executable, "-m", "fpm_petsc.cli", "study", path, "--output",
                             str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert "vary.pressure.solver: must be one of" in result.stderr
    assert not (tmp_path / "out").exists()
