"""Expressions for a body's initial velocity and pressure: values as NumPy computes them, unsafe
or malformed text refused with one line, the particles' fields on any number of ranks."""
import argparse
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.cli import check, run
from fpm_petsc.expressions import Expression, ExpressionError
from fpm_petsc.geometry import initial_particles
from fpm_petsc.scene import SceneError, parse
from fpm_petsc.simulation import initial_state

from scenes import DISK, drop_text

X = np.linspace(-1.0, 1.0, 13)
Y = np.linspace(0.1, 2.0, 13)
C = (0.3, -0.2)
VALUES = [
    ("-cos(2*pi*x)*sin(2*pi*y)", -np.cos(2 * np.pi * X) * np.sin(2 * np.pi * Y)),
    ("-0.25*(cos(4*pi*x) + cos(4*pi*y))", -0.25 * (np.cos(4 * np.pi * X) + np.cos(4 * np.pi * Y))),
    ("-100*x", -100 * X),
    ("atan2(y, x) + hypot(x, y)", np.arctan2(Y, X) + np.hypot(X, Y)),
    ("min(x, y, 0.5) - max(x, -y)", np.minimum(np.minimum(X, Y), 0.5) - np.maximum(X, -Y)),
    ("exp(-x**2) * sqrt(abs(y)) + log10(2 + x) + log(3 + y)",
     np.exp(-X ** 2) * np.sqrt(np.abs(Y)) + np.log10(2 + X) + np.log(3 + Y)),
    ("arcsin(x/2) + arccos(y/3) + arctan(x*y) + tanh(x) + sinh(y) - cosh(x) + tan(x/4)",
     np.arcsin(X / 2) + np.arccos(Y / 3) + np.arctan(X * Y) + np.tanh(X) + np.sinh(Y)
     - np.cosh(X) + np.tan(X / 4)),
    ("(x - cx)**2 + (y - cy)**2 + e", (X - C[0]) ** 2 + (Y - C[1]) ** 2 + np.e),
    ("2**-x / y**2**-1", 2.0 ** -X / Y ** 0.5),
    ("1e-3 * x + 0x10 - +y - 1_000", 1e-3 * X + 16 - Y - 1000),
    ("  3 ", np.full_like(X, 3.0)),
]
REFUSED = [
    ("__import__('os')", "unknown function '__import__'"),
    ("open('f')", "unknown function 'open'"),
    ("x.__class__", "not allowed: attribute access"),
    ("(lambda: 1)()", "not allowed: calling anything but a function by its name"),
    ("lambda: x", "not allowed: lambda"),
    ("[1][0]", "not allowed: subscripts"),
    ("(x, y)", "not allowed: tuples"),
    ("x if y else 1", "not allowed: conditional expressions"),
    ("x < 1", "not allowed: comparisons"),
    ("x and y", "not allowed: and/or"),
    ("x // 2", "not allowed: //"),
    ("x % 2", "not allowed: %"),
    ("~x", "not allowed: ~"),
    ("'a'", "not allowed: str constant"),
    ("True", "not allowed: bool constant"),
    ("1j", "not allowed: complex constant"),
    ("sin(x, y)", "wrong number of arguments to sin: 2 (takes 1)"),
    ("min(x)", "wrong number of arguments to min: 1 (takes at least 2)"),
    ("sin(x=1)", "not allowed: keyword arguments (to sin)"),
    ("sin(*x)", "not allowed: *arguments"),
    ("z", "unknown name 'z' (known: x, y, cx, cy, pi, e)"),
    ("sin + 1", "sin is a function: write sin(...)"),
    ("x +", "syntax error at the end"),
    (" x +* 2", "syntax error at column 5"),
    ("(x +\n 1) 2", "syntax error at line 2, column 5"),
    (r"'\d'", "syntax error at column 1: invalid escape sequence"),
    ("import os", "syntax error"),
    ("x; y", "syntax error"),
    ("", "empty expression"),
    ("x" * 401, "longer than 400 characters"),
    ("+".join(["x"] * 200), "nested more than 100 deep"),
    ("-" * 150 + "x", "nested more than 100 deep"),
    ("1" * 330, "number too large"),
]


@pytest.mark.parametrize("text, expected", VALUES, ids=[t for t, _ in VALUES])
def test_values_are_numpys(text, expected):
    values = Expression(text)(X, Y, *C)
    assert values.dtype == np.float64 and values.shape == X.shape
    assert np.allclose(values, expected, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("text, message", REFUSED, ids=[t[:30] for t, _ in REFUSED])
def test_unsafe_or_malformed_text_is_refused_with_one_line(text, message):
    with pytest.raises(ExpressionError) as error:
        Expression(text)
    assert message in str(error.value)
    assert "\n" not in str(error.value)
    assert isinstance(error.value, ValueError)


@pytest.mark.parametrize("text, value, at", [("9**9**9", "inf", "x = 1, y = 2"),
                                             ("9**9**9**9", "inf", "x = 1, y = 2"),
                                             ("log(x)", "-inf", "x = 0, y = 3"),
                                             ("sqrt(x - 0.5)", "nan", "x = 0, y = 3"),
                                             ("1/x", "inf", "x = 0, y = 3")])
def test_a_value_that_is_not_finite_is_refused_at_once(text, value, at):
    start = time.perf_counter()
    with pytest.raises(ExpressionError) as error:
        Expression(text)(np.array([1.0, 0.0]), np.array([2.0, 3.0]))
    assert time.perf_counter() - start < 1.0
    assert str(error.value) == f"{text!r} is not finite ({value}) at {at}"


def _all(comm, flag):
    return comm.allreduce(bool(flag), op=MPI.LAND)


def test_a_body_gets_its_expressions_at_each_ranks_particles(comm):
    body = (DISK.replace("[0.0, 0.0]", f"[{C[0]}, {C[1]}]")
            + '\nvelocity = ["-100*x", "100*(y - cy) + cx"]\npressure = "x**2 + y"'
            + "\nangular_velocity = 2.0")
    scene = parse(drop_text(body=body), "expr.toml")
    state, _ = initial_state(comm, scene)
    x, y = state["x"][:, 0], state["x"][:, 1]
    u = -100 * x - 2.0 * (y - C[1])
    v = 100 * (y - C[1]) + C[0] + 2.0 * (x - C[0])
    assert _all(comm, np.allclose(state["v"], np.stack([u, v], axis=1), rtol=1e-13, atol=1e-12))
    assert _all(comm, np.allclose(state["p"], x ** 2 + y, rtol=1e-13, atol=1e-13))
    assert comm.allreduce(state.n) == len(initial_particles(scene).ids) > 300


def test_taylor_green_vortex_on_a_box(comm):
    body = ('shape = "box"\nmin = [0.0, 0.0]\nmax = [1.0, 1.0]\n'
            'velocity = ["-cos(2*pi*x)*sin(2*pi*y)", "sin(2*pi*x)*cos(2*pi*y)"]\n'
            'pressure = "-0.25*(cos(4*pi*x) + cos(4*pi*y))"')
    state, _ = initial_state(comm, parse(drop_text(body=body), "tg.toml"))
    x, y = 2 * np.pi * state["x"][:, 0], 2 * np.pi * state["x"][:, 1]
    expected = np.stack([-np.cos(x) * np.sin(y), np.sin(x) * np.cos(y)], axis=1)
    assert _all(comm, np.allclose(state["v"], expected, atol=1e-14))
    assert _all(comm, np.allclose(state["p"], -0.25 * (np.cos(2 * x) + np.cos(2 * y)),
                                  atol=1e-14))
    assert comm.allreduce(state.n) == 121


def test_numbers_stay_numbers_and_the_pressure_defaults_to_the_ambient(comm):
    scene = parse(drop_text(body=DISK + "\nvelocity = [1.5, -2]", fluid="ambient_pressure = 3.0"))
    assert scene.bodies[0].velocity == (1.5, -2.0) and scene.bodies[0].expressions() == []
    state, _ = initial_state(comm, scene)
    assert _all(comm, np.all(state["v"] == [1.5, -2.0]) and np.all(state["p"] == 3.0))


@pytest.mark.parametrize("field, value, message", [
    ("velocity", '["z", 0.0]', "body[0].velocity[0]: unknown name 'z' (known: x, y, cx, cy"),
    ("velocity", '[0.0, "x.real"]', "body[0].velocity[1]: not allowed: attribute access"),
    ("velocity", '["1", "2", "3"]', "body[0].velocity: must be a list of 2 numbers or expr"),
    ("velocity", "[true, 0.0]", "body[0].velocity[0]: must be a number or an expression str"),
    ("pressure", '"open(\'f\')"', "body[0].pressure: unknown function 'open'"),
    ("pressure", "[1.0]", "body[0].pressure: must be a number or an expression string"),
    ("pressure", "inf", "body[0].pressure: must be finite"),
])
def test_a_bad_expression_is_a_scene_error_naming_the_field(field, value, message):
    with pytest.raises(SceneError) as error:
        parse(drop_text(body=DISK + f"\n{field} = {value}"), "bad.toml")
    assert str(error.value).startswith(f"bad.toml: {message}")


BOX_TOP_NAN = 'shape = "box"\nmin = [0.0, 0.0]\nmax = [1.0, 1.0]\npressure = "sqrt(0.95 - y)"'


def test_a_value_not_finite_on_one_rank_stops_every_rank(comm):
    scene = parse(drop_text(body=BOX_TOP_NAN), "nan.toml")
    try:  # only the rank with the top row (the last) meets it
        initial_particles(scene, comm.rank, comm.size)
        raised = 0
    except SceneError:
        raised = 1
    assert comm.allgather(raised) == [0] * (comm.size - 1) + [1]
    with pytest.raises(SceneError) as error:
        initial_state(comm, scene)
    assert str(error.value) == ("nan.toml: body[0].pressure: 'sqrt(0.95 - y)' is not finite "
                                "(nan) at x = 0, y = 1")


def _run(comm, tmp_path, text):
    """(status, scene path) of `fpm-petsc run` on the scene text, in this process."""
    out = comm.bcast(str(tmp_path), root=0)
    path = os.path.join(out, f"scene{comm.rank}.toml")
    with open(path, "w") as f:
        f.write(text)
    args = argparse.Namespace(scene=path, output=os.path.join(out, "run"), end_time=None,
                              solver=None, quiet=True, restart=None)
    return run(comm, args), path


@pytest.mark.parametrize("body, message", [
    (DISK + '\nvelocity = ["-100*x", "100*q"]',
     "body[0].velocity[1]: unknown name 'q' (known: x, y, cx, cy, pi, e)"),
    (BOX_TOP_NAN, "body[0].pressure: 'sqrt(0.95 - y)' is not finite (nan) at x = 0, y = 1"),
])
def test_run_stops_on_a_bad_expression_with_one_line(comm, tmp_path, capsys, body, message):
    status, path = _run(comm, tmp_path, drop_text(body=body))
    err = capsys.readouterr().err
    assert status == 2 and "Traceback" not in err
    if comm.rank == 0:
        assert err == f"fpm-petsc: {path}: {message}\n"
    assert not os.path.exists(os.path.join(os.path.dirname(path), "run"))


def test_check_names_the_fields_from_expressions(comm, tmp_path, capsys):
    out = comm.bcast(str(tmp_path), root=0)
    path = os.path.join(out, f"drop{comm.rank}.toml")
    with open(path, "w") as f:
        f.write(drop_text(body=DISK + '\nvelocity = ["-100*x", "100*y"]\npressure = 2.0'))
    assert check(comm, argparse.Namespace(scene=path)) == 0
    if comm.rank == 0:
        assert ("\nbody[0]    from expressions: velocity[0] = -100*x, velocity[1] = 100*y\n"
                in capsys.readouterr().out)


@pytest.mark.serial  # starts the program in a subprocess: only in the serial pass of make test
def test_the_program_exits_2_on_a_bad_expression(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(drop_text(body=DISK + '\npressure = "x.__class__"'))
    result = subprocess.run([sys.executable, "-m", "fpm_petsc.cli", "run", str(scene)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr == (f"fpm-petsc: {scene}: body[0].pressure: not allowed: attribute "
                             "access\n")
