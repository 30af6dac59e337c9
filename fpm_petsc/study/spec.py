"""Study files (TOML) -> the variants to run, every one validated before anything runs.

    [study]
    name = "square_drop_convergence"   # default: the file's stem
    scene = "../cases/drop_square.toml" # relative to the study file (or problem = "poisson")
    reference = "laplace"               # the error measure (measures.MEASURES)
    ranks = 2                           # mpirun -n ranks for every variant
    time_limit = 600                    # optional: wall seconds a variant may run
    [set]                               # overrides applied to every variant
    "scene.end_time" = 2.0
    [vary]                              # every combination is one variant
    refine = [1, 2]                     # divides spacing and h together
    "pressure.solver" = ["krylov", "local"]
    [measure]                           # the measure's options, if it has any

Keys are the scene's dotted field names ("body.0.radius" for the first [[body]]), plus `refine`
and `h_over_spacing` (h = value * spacing, after refine). A variant's name is its varied values,
"refine=2,pressure.solver=local". Every error is one line, "FILE: FIELD: what is wrong".
"""
import copy
import hashlib
import itertools
import os
import re
import sys
import tomllib
from dataclasses import dataclass

from ..io.toml_writer import dumps
from ..scene import Field, SceneError, _convert, _table, load, parse
from .measures import MEASURES
from .problem import parse_problem, resolution

STUDY_FIELDS = [
    Field("name", "str", None, help="the study's name (default: the file's stem)"),
    Field("scene", "str", None, help="the base scene, relative to the study file"),
    Field("problem", "str", None, choices=("poisson",),
          help="instead of a scene: the manufactured Poisson problem (study.problem)"),
    Field("reference", "str", required=True, choices=tuple(MEASURES), help="the error measure"),
    Field("ranks", "int", 1, low=1, help="mpirun -n ranks for every variant"),
    Field("time_limit", "float", None, low=0.0, low_open=True,
          help="wall seconds a variant may run before it is stopped"),
]
TABLES = ("study", "set", "vary", "measure")
REFINE, H_OVER_SPACING = "refine", "h_over_spacing"
RESOLUTION_KEYS = (REFINE, "particles.spacing", "problem.side")
NAME_LIMIT = 100  # longer variant names end in a hash


class StudyError(SceneError):
    """A study file that cannot run: the file, the field and what is wrong, in one line."""


class SceneTarget:
    """Variants of a scene, each run by `fpm-petsc run scene.toml` in its directory."""

    kind, file_name = "scene", "scene.toml"
    refine = Field(REFINE, "float", low=0.0, low_open=True)

    def __init__(self, path):
        load(path)  # the base scene must be valid on its own
        with open(path, "rb") as f:
            self.data = tomllib.load(f)
        self.path = path

    @staticmethod
    def parse(text, path):
        """The Scene of a variant's text."""
        return parse(text, path)

    @staticmethod
    def derived(settings, specials):
        """dotted key -> (special key, value) that refine and h_over_spacing set."""
        dx, h = settings.particles["spacing"], settings.particles["smoothing_length"]
        out = {}
        if REFINE in specials:
            dx, h = dx / specials[REFINE], h / specials[REFINE]
            out["particles.spacing"] = (REFINE, dx)
            out["particles.smoothing_length"] = (REFINE, h)
        if H_OVER_SPACING in specials:
            out["particles.smoothing_length"] = (H_OVER_SPACING, specials[H_OVER_SPACING] * dx)
        return out

    @staticmethod
    def finish(data):
        """The run writes into its own directory (the working directory of the run)."""
        data.setdefault("output", {})["directory"] = "."

    @staticmethod
    def resolution(settings):
        """(spacing, h)."""
        return settings.particles["spacing"], settings.particles["smoothing_length"]

    def command(self):
        """The program run in the variant's directory."""
        return [os.path.join(os.path.dirname(sys.executable), "fpm-petsc"), "run",
                self.file_name]


class ProblemTarget:
    """Variants of the manufactured Poisson problem (problem.py), each solved by
    `python -m fpm_petsc.study.problem problem.toml` in its directory."""

    kind, file_name = "problem", "problem.toml"
    refine = Field(REFINE, "int", low=1, help="side - 1 is multiplied by it")

    def __init__(self):
        self.data, self.path = {}, None

    @staticmethod
    def parse(text, path):
        return parse_problem(text, path)

    @staticmethod
    def derived(settings, specials):
        out = {}
        if REFINE in specials:
            out["problem.side"] = (REFINE, (settings["problem"]["side"] - 1) * specials[REFINE] + 1)
        if H_OVER_SPACING in specials:
            out["problem.h_over_spacing"] = (H_OVER_SPACING, specials[H_OVER_SPACING])
        return out

    @staticmethod
    def finish(data):
        return None

    @staticmethod
    def resolution(settings):
        return resolution(settings)

    def command(self):
        return [sys.executable, "-m", "fpm_petsc.study.problem", self.file_name]


@dataclass(frozen=True)
class Variant:
    """One combination of the varied values: its name, the TOML text of its scene (or problem)
    and the parsed settings, with the resolution it runs at."""

    name: str
    values: dict
    text: str
    settings: object
    spacing: float
    smoothing_length: float


@dataclass(frozen=True)
class Study:
    """A validated study file: its target (SceneTarget or ProblemTarget), the Measure and its
    options, the ranks and time limit of every run, [set], [vary] and the Variants in the order
    of itertools.product over [vary] (the first key varies slowest)."""

    path: str
    name: str
    target: object
    measure: object
    options: dict
    ranks: int
    time_limit: float
    fixed: dict
    varied: dict
    variants: tuple

    def reference_variant(self):
        """The variant the `self` measure compares against: measure.variant, else the finest
        (smallest spacing, then smallest h, then the first listed)."""
        if self.options.get("variant"):
            return next(v for v in self.variants if v.name == self.options["variant"])
        return min(self.variants, key=lambda v: (v.spacing, v.smoothing_length))


def _read(path):
    """The study file's tables (raises StudyError)."""
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise StudyError(path, "", f"cannot be read: {error}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StudyError(path, "", f"not valid TOML: {error}") from None
    for key in raw:
        if key not in TABLES:
            raise StudyError(path, key, f"unknown table (known: {', '.join(TABLES)})")
    if "study" not in raw:
        raise StudyError(path, "study", "table is required")
    return raw


def _settings_table(path, where, specs, raw):
    """The [study] or [measure] table checked against its fields (as a scene's sections)."""
    try:
        return _table(path, where, specs, raw)
    except SceneError as error:
        raise StudyError(path, error.where, _message(error)) from None


def _flatten(path, table, raw, prefix=""):
    """{dotted key: value} of a [set] or [vary] table: TOML's own dotted keys (unquoted) and
    tables give nested tables, flattened here (a table in [set] merges into the scene's)."""
    if not isinstance(raw, dict):
        raise StudyError(path, table, "must be a table")
    out = {}
    for key, value in raw.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(path, table, value, f"{name}."))
        else:
            out[name] = value
    return out


def _check_value(path, where, value):
    """Values a scene can hold: strings, numbers, booleans, arrays and tables of them."""
    if isinstance(value, list):
        for k, item in enumerate(value):
            _check_value(path, f"{where}[{k}]", item)
    elif isinstance(value, dict):
        for key, item in value.items():
            _check_value(path, f"{where}.{key}", item)
    elif not isinstance(value, (str, int, float, bool)):
        raise StudyError(path, where, f"must be a string, number, boolean, array or table, not "
                                      f"{type(value).__name__} {value!r}")


def _check_special(path, where, key, value, target):
    """refine and h_over_spacing are positive numbers (refine of the Poisson problem: an
    integer). They are kept as given: 2 stays 2 in the variant's name."""
    spec = target.refine if key == REFINE else Field(H_OVER_SPACING, "float", low=0.0,
                                                      low_open=True)
    try:
        _convert(path, where, spec, value)
    except SceneError as error:
        raise StudyError(path, where, _message(error)) from None


def _fixed(path, raw, target):
    """{dotted key: value} of the [set] table, checked."""
    fixed = _flatten(path, "set", raw)
    for key, value in fixed.items():
        _check_value(path, f"set.{key}", value)
        if key in (REFINE, H_OVER_SPACING):
            _check_special(path, f"set.{key}", key, value, target)
    return fixed


def _varied(path, raw, target):
    """{dotted key: the values to try} of the [vary] table, checked."""
    varied = _flatten(path, "vary", raw)
    for key, values in varied.items():
        where = f"vary.{key}"
        if not isinstance(values, list) or not values:
            raise StudyError(path, where, "must be a non-empty array of the values to try")
        for k, value in enumerate(values):
            _check_value(path, f"{where}[{k}]", value)
            if values.index(value) != k:
                raise StudyError(path, where, f"lists {value!r} twice")
            if key in (REFINE, H_OVER_SPACING):
                _check_special(path, f"{where}[{k}]", key, value, target)
    return varied


def _message(error):
    """The 'what is wrong' part of a SceneError."""
    prefix = f"{error.path}: {error.where}: " if error.where else f"{error.path}: "
    return str(error)[len(prefix):]


def _step(path, where, container, part, walked):
    """The index (a list's) or key (a table's) `part` on the way down a dotted key."""
    if isinstance(container, list):
        if not part.isdigit() or int(part) >= len(container):
            raise StudyError(path, where, f"{walked} has {len(container)} entries: no entry "
                                          f"{part!r}")
        return int(part)
    if not isinstance(container, dict):
        raise StudyError(path, where, f"{walked} is not a table")
    return part


def _apply(path, where, data, key, value):
    """Set the dotted `key` of the scene data (list entries by index: body.0.radius); missing
    tables are made."""
    parts = key.split(".")
    container = data
    for k, part in enumerate(parts[:-1]):
        index = _step(path, where, container, part, ".".join(parts[:k]))
        container = container.setdefault(index, {}) if isinstance(container, dict) else \
            container[index]
    index = _step(path, where, container, parts[-1], ".".join(parts[:-1]))
    container[index] = copy.deepcopy(value)


def variant_name(values):
    """'key=value,key=value' of the varied values, as a directory name; 'base' when nothing
    varies."""
    if not values:
        return "base"
    name = ",".join(f"{key}={_value_name(value)}" for key, value in values.items())
    name = re.sub(r"[^A-Za-z0-9._=,+-]", "_", name)
    if len(name) > NAME_LIMIT:
        name = name[:NAME_LIMIT - 9] + "~" + hashlib.sha1(name.encode()).hexdigest()[:8]
    return name


def _value_name(value):
    """A value in a variant's name: numbers as Python writes them (1e-06), lists joined by _."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list):
        return "_".join(_value_name(v) for v in value)
    if isinstance(value, dict):
        return "_".join(f"{k}-{_value_name(v)}" for k, v in value.items())
    return str(value)


def _parsed(path, target, text, variant, sources):
    """The settings of a variant's text; an error names the study key behind it (sources:
    scene key -> study field) or else the variant."""
    try:
        return target.parse(text, f"{variant}/{target.file_name}")
    except SceneError as error:
        where = re.sub(r"\[(\d+)\]", r".\1", error.where)
        for key, field in sources.items():
            if where == key or where.startswith(key + ".") or key.startswith(where + "."):
                raise StudyError(path, field, _message(error)) from None
        raise StudyError(path, f"variant {variant}", f"{error.where}: {_message(error)}" if
                         error.where else _message(error)) from None


def _variant(path, target, fixed, values, varied_keys):
    """The Variant of one combination of varied values (validated)."""
    name = variant_name(values)
    overrides = {**fixed, **values}
    labels = {k: f"{'vary' if k in varied_keys else 'set'}.{k}" for k in overrides}
    specials = {k: overrides.pop(k) for k in (REFINE, H_OVER_SPACING) if k in overrides}
    data = copy.deepcopy(target.data)
    for key, value in overrides.items():
        _apply(path, labels[key], data, key, value)
    settings = _parsed(path, target, dumps(data), name, {k: labels[k] for k in overrides})
    derived = target.derived(settings, specials)
    for key, (special, value) in derived.items():
        if special == H_OVER_SPACING and key in overrides:
            raise StudyError(path, labels[special], f"sets {key}, which {labels[key]} sets too")
        _apply(path, labels[special], data, key, value)
    target.finish(data)
    text = dumps(data, header=f"variant {name} of an fpm-petsc study")
    sources = {**{k: labels[s] for k, (s, _) in derived.items()},
               **{k: labels[k] for k in overrides}}
    settings = _parsed(path, target, text, name, sources)
    return Variant(name, values, text, settings, *target.resolution(settings))


def _target(path, study):
    """The SceneTarget of study.scene (relative to the study file) or the ProblemTarget."""
    if (study["scene"] is None) == (study["problem"] is None):
        raise StudyError(path, "study.scene", "give either study.scene (a scene file) or "
                                              "study.problem = \"poisson\"")
    if study["problem"]:
        return ProblemTarget()
    scene = os.path.normpath(os.path.join(os.path.dirname(path), study["scene"]))
    try:
        return SceneTarget(scene)
    except SceneError as error:
        raise StudyError(path, "study.scene", str(error)) from None


def _check_measure(path, options, measure, target, variants):
    """The measure suits the study's target and every variant's settings."""
    if measure.target != target.kind:
        wanted = "study.problem = \"poisson\"" if measure.target == "problem" else \
            "study.scene (a scene)"
        raise StudyError(path, "study.reference", f"{measure.name!r} needs {wanted}")
    for variant in variants:
        missing = measure.needs(variant.settings, options)
        if missing:
            raise StudyError(path, "study.reference", f"{measure.name!r} {missing} (variant "
                                                      f"{variant.name})")


def load_study(path):
    """The Study in the file at `path`, every variant expanded and validated (raises
    StudyError)."""
    raw = _read(path)
    study = _settings_table(path, "study", STUDY_FIELDS, raw["study"])
    target = _target(path, study)
    measure = MEASURES[study["reference"]]
    options = _settings_table(path, "measure", list(measure.options), raw.get("measure", {}))
    fixed, varied = _fixed(path, raw.get("set", {}), target), _varied(path, raw.get("vary", {}),
                                                                     target)
    both = sorted(set(fixed) & set(varied))
    if both:
        raise StudyError(path, f"vary.{both[0]}", "is in [set] too")
    variants = [_variant(path, target, fixed, dict(zip(varied, combination)), varied)
                for combination in itertools.product(*varied.values())]
    names = [v.name for v in variants]
    if len(set(names)) < len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise StudyError(path, "vary", f"two variants get the directory name {twice!r}")
    _check_measure(path, options, measure, target, variants)
    if options.get("variant") and options["variant"] not in names:
        raise StudyError(path, "measure.variant", f"no variant {options['variant']!r} (variants: "
                                                  f"{', '.join(names)})")
    name = study["name"] or os.path.splitext(os.path.basename(path))[0]
    return Study(path=path, name=name, target=target, measure=measure, options=options,
                 ranks=study["ranks"], time_limit=study["time_limit"], fixed=fixed,
                 varied=varied, variants=tuple(variants))
