"""At least 200 generated bad scenes: each stops `fpm-petsc run` before the first step with a
single line naming the file and the field, status 2, no traceback, and nothing written over an
earlier run's output."""
import argparse
import copy
import os

import pytest

from fpm_petsc.cli import run
from fpm_petsc.scene import SECTIONS

GOOD = {
    "scene": {"name": "good", "dimension": 2, "end_time": 0.1},
    "fluid": {"density": 1.0, "viscosity": 0.01, "gravity": [0.0, -9.81]},
    "particles": {"spacing": 0.1, "smoothing_length": 0.3, "layout": "lattice"},
    "pressure": {"solver": "krylov", "rtol": 1e-8},
    "time": {"cfl": 0.25, "max_dt": 0.01},
    "output": {"every": 0.05},
    "checkpoint": {"keep": 2},
    "body": [{"shape": "box", "min": [0.0, 0.0], "max": [1.0, 1.0]}],
    "wall": [{"condition": "no-slip", "polyline": [[-0.1, 2.0], [-0.1, -0.1], [1.5, -0.1],
                                                   [1.5, 2.0]]}],
}
PERIODIC = {"periodic": ["x", "y"], "min": [0.0, 0.0], "max": [1.0, 1.0]}
BAD_DOMAINS = [  # (domain, body, walls, boundaries) changes to a periodic GOOD without walls
    ({"periodic": ["x"]}, None, None), ({"periodic": ["x"], "min": [0.0, 0.0]}, None, None),
    (dict(PERIODIC, max=[1.0, 0.0]), None, None), (dict(PERIODIC, min=[2.0, 0.0]), None, None),
    (dict(PERIODIC, periodic=["z"]), None, None), (dict(PERIODIC, periodic=["x", "x"]), None, None),
    ({"min": [0.0, 0.0], "max": [1.0, 1.0]}, None, None),
    (dict(PERIODIC, max=[1.0, 1.0]), {"shape": "disk", "center": [0.9, 0.5], "radius": 0.2}, None),
    (dict(PERIODIC, max=[1.03, 1.0]), {"shape": "box", "min": [0.0, 0.0], "max": [1.03, 1.0]},
     None),
    (dict(PERIODIC, max=[1.0, 1.0]), {"shape": "box", "min": [0.0, 0.0], "max": [1.0, 0.5]},
     {"boundary": [{"kind": "outflow", "polyline": [[1.0, 0.0], [1.0, 1.0]], "pressure": 0.0}]}),
    (dict(PERIODIC, max=[1.0, 1.0]), None, {"wall": [{"polyline": [[-0.5, 0.0], [1.0, 0.0]]}]}),
    (dict(PERIODIC, max=[1.0, 1.0]), None, {"particles": {"spacing": 0.1, "smoothing_length": 0.3,
                                                          "layout": "lattice"},
                                            "domain": dict(PERIODIC, max=[1.0, 1.1])}),
]
WRONG_TYPE = {"float": ["fast", [1.0], True], "int": [1.5, "two", False],
              "str": [3, [1], True], "bool": ["yes", 1], "vector": [1.0, [1.0], ["a", "b"]],
              "points": [[1.0, 2.0], "x"], "table": [3, "x"], "str_list": ["velocity", [1]]}


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return repr(v)


def to_toml(scene):
    lines = []
    for name, table in scene.items():
        for item in (table if isinstance(table, list) else [table]):
            lines.append(f"[[{name}]]" if isinstance(table, list) else f"[{name}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


def bad_scenes():
    """(label, TOML text) of scenes that must be refused."""
    out = []
    for section in list(SECTIONS) + ["body", "wall"]:
        for key in ("colour", "speed_of_light", "Density", "end-time"):
            s = copy.deepcopy(GOOD)
            target = s.setdefault(section, {})
            (target[0] if isinstance(target, list) else target)[key] = 1.0
            out.append((f"unknown {section}.{key}", to_toml(s)))
    for section, fields in SECTIONS.items():
        for spec in fields:
            for value in WRONG_TYPE.get(spec.kind, []):
                s = copy.deepcopy(GOOD)
                s.setdefault(section, {})[spec.name] = value
                out.append((f"type {section}.{spec.name}={value!r}", to_toml(s)))
            beyond = []
            if spec.low is not None:
                beyond.append(spec.low - 1.0 if spec.kind == "float" else int(spec.low) - 1)
            if spec.high is not None:
                beyond.append(spec.high * 2 + 1.0)
            if spec.choices is not None:
                beyond.append("nonsense" if spec.kind == "str" else 7)
            for value in beyond:
                s = copy.deepcopy(GOOD)
                s.setdefault(section, {})[spec.name] = value
                out.append((f"range {section}.{spec.name}={value!r}", to_toml(s)))
        for spec in fields:
            if spec.required:
                s = copy.deepcopy(GOOD)
                del s[section][spec.name]
                out.append((f"missing {section}.{spec.name}", to_toml(s)))
    bodies = [{"shape": "box", "min": [0.0, 0.0], "max": [0.0, 1.0]},
              {"shape": "box", "min": [1.0, 1.0], "max": [0.0, 0.0]},
              {"shape": "disk", "center": [0.5, 0.5], "radius": 0.0},
              {"shape": "disk", "center": [0.5, 0.5], "radius": 0.01},
              {"shape": "polygon", "vertices": [[0.0, 0.0], [1.0, 0.0]]},
              {"shape": "polygon", "vertices": [[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]},
              {"shape": "regular_polygon", "center": [0.5, 0.5], "circumradius": 0.3, "sides": 2},
              {"shape": "box", "min": [-3.0, 0.0], "max": [-2.0, 1.0]},
              {"shape": "box", "min": [-1.0, 0.0], "max": [1.0, 1.0]},
              {"shape": "disk", "center": [1.5, 0.5], "radius": 0.5},
              {"shape": "box"}, {"min": [0.0, 0.0], "max": [1.0, 1.0]}]
    for k, body in enumerate(bodies):
        s = copy.deepcopy(GOOD)
        s["body"] = [body]
        out.append((f"body {k}", to_toml(s)))
    s = copy.deepcopy(GOOD)
    del s["body"]
    out.append(("no body", to_toml(s)))
    for k, (domain, body, more) in enumerate(BAD_DOMAINS):  # period 1 < 4 h = 1.2 at first
        s = {name: v for name, v in copy.deepcopy(GOOD).items() if name not in ("wall", "fluid")}
        s["particles"] = dict(s["particles"], spacing=0.05, smoothing_length=0.155)
        s["domain"] = domain
        s["body"] = [body] if body else s["body"]
        s.update(more or {})
        out.append((f"domain {k}", to_toml(s)))
    expressions = [("velocity", ["z", 0.0]), ("velocity", [0.0, "x.real"]),
                   ("velocity", ["sin(x", 0.0]), ("velocity", ["1", "2", "3"]),
                   ("velocity", [True, "x"]), ("pressure", "__import__('os')"),
                   ("pressure", [1.0]), ("pressure", "x if y else 1"), ("pressure", "9**9**9"),
                   ("velocity", ["log(x)", 0.0]), ("pressure", "sqrt(0.95 - y)")]
    for name, value in expressions:  # refused when parsed, or (the last 3) not finite
        s = copy.deepcopy(GOOD)
        s["body"][0][name] = value
        out.append((f"expression body.{name}={value!r}", to_toml(s)))
    text = to_toml(GOOD)
    cuts = [text[:n] for n in range(5, int(0.5 * len(text)), 9)]
    out += [(f"truncated at {len(c)}", c) for c in cuts]
    out += [("garbage", "[scene\nname = 'x'"), ("binary", "\x00\x01\x02"),
            ("duplicate table", text + "[scene]\nname = 'again'\n"), ("empty", "")]
    return out


SCENES = bad_scenes()


def test_there_are_at_least_200_bad_scenes():
    assert len(SCENES) >= 200
    assert len({text for _, text in SCENES}) == len(SCENES)


def test_the_good_scene_is_good(comm, tmp_path, capsys):
    out = comm.bcast(str(tmp_path), root=0)
    path = os.path.join(out, f"good{comm.rank}.toml")
    with open(path, "w") as f:
        f.write(to_toml(dict(GOOD, scene=dict(GOOD["scene"], end_time=0.01))))
    args = argparse.Namespace(scene=path, output=os.path.join(out, "run"), end_time=None,
                              solver=None, quiet=True, restart=None)
    assert run(comm, args) == 0


def test_every_bad_scene_stops_cleanly(comm, tmp_path, capsys):
    out = comm.bcast(str(tmp_path), root=0)
    earlier = os.path.join(out, "earlier")
    if comm.rank == 0:
        os.makedirs(earlier)
        with open(os.path.join(earlier, "diagnostics.csv"), "w") as f:
            f.write("step\n1\n")
    comm.Barrier()
    failures = []
    for k, (label, text) in enumerate(SCENES):
        path = os.path.join(out, f"bad{k}_{comm.rank}.toml")
        with open(path, "w") as f:
            f.write(text)
        args = argparse.Namespace(scene=path, output=earlier, end_time=None, solver=None,
                                  quiet=True, restart=None)
        status = run(comm, args)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        ok = status == 2 and "Traceback" not in err
        if comm.rank == 0:
            ok &= len(lines) == 1 and lines[0].startswith(f"fpm-petsc: {path}")
        if not ok:
            failures.append((label, status, err))
    with open(os.path.join(earlier, "diagnostics.csv")) as f:
        assert f.read() == "step\n1\n"
    assert sorted(os.listdir(earlier)) == ["diagnostics.csv"]
    assert not failures, failures[:5]
