"""Expressions in scene files: arithmetic and named functions of a few variables, evaluated with
NumPy on arrays.

The text is parsed once by Python's `ast` parser and every node checked against a whitelist
(numbers, the known names, + - * / **, unary + -, calls of the known functions with positional
arguments); nothing is ever passed to `eval`. Values are float64 throughout, so `9**9**9` is
an overflow to inf, not a huge integer, and non-finite results are refused when evaluated.
"""
import ast
import warnings
from functools import reduce

import numpy as np

MAX_LENGTH = 400  # characters of one expression
MAX_DEPTH = 100  # nesting of operations and calls
VARIABLES = ("x", "y", "cx", "cy")
CONSTANTS = {"pi": np.pi, "e": np.e}
FUNCTIONS = {  # name: (NumPy function, fewest arguments, most arguments or None: any)
    **{name: (getattr(np, name), 1, 1) for name in (
        "sin", "cos", "tan", "arcsin", "arccos", "arctan", "sinh", "cosh", "tanh", "exp", "log",
        "log10", "sqrt", "abs")},
    "atan2": (np.arctan2, 2, 2),
    "hypot": (np.hypot, 2, 2),
    "min": (lambda *a: reduce(np.minimum, a), 2, None),
    "max": (lambda *a: reduce(np.maximum, a), 2, None),
}
OPERATORS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply,
             ast.Div: np.divide, ast.Pow: np.power}
UNARY = {ast.UAdd: np.positive, ast.USub: np.negative}
REFUSED = {  # what the user wrote, for the nodes most often tried
    ast.Attribute: "attribute access", ast.Subscript: "subscripts", ast.Lambda: "lambda",
    ast.IfExp: "conditional expressions", ast.Compare: "comparisons", ast.BoolOp: "and/or",
    ast.List: "lists", ast.Tuple: "tuples", ast.Set: "sets", ast.Dict: "dicts",
    ast.ListComp: "comprehensions", ast.GeneratorExp: "comprehensions",
    ast.SetComp: "comprehensions", ast.DictComp: "comprehensions", ast.NamedExpr: ":=",
    ast.Starred: "*arguments", ast.JoinedStr: "strings", ast.Await: "await",
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
    ast.BitAnd: "&", ast.BitOr: "|", ast.BitXor: "^", ast.Not: "not", ast.Invert: "~",
}


class ExpressionError(ValueError):
    """An expression that cannot be parsed, is not allowed, or has no finite value."""


def _refuse(node):
    """Refuse a node outside the whitelist, naming what it is."""
    what = REFUSED.get(type(node), type(node).__name__)
    raise ExpressionError(f"not allowed: {what}")


def _number(node):
    """A numeric literal as float64 (ints too: no arbitrary-precision arithmetic)."""
    value = node.value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExpressionError(f"not allowed: {type(value).__name__} constant {value!r}")
    try:
        return np.float64(value)
    except OverflowError:
        raise ExpressionError(f"number too large: {str(value)[:20]}...") from None


def _name(node):
    """A constant or a variable; any other name is refused."""
    if node.id in CONSTANTS:
        value = np.float64(CONSTANTS[node.id])
        return lambda env: value
    if node.id in VARIABLES:
        return lambda env: env[node.id]
    if node.id in FUNCTIONS:
        raise ExpressionError(f"{node.id} is a function: write {node.id}(...)")
    known = ", ".join(VARIABLES + tuple(CONSTANTS))
    raise ExpressionError(f"unknown name {node.id!r} (known: {known})")


def _call(node, depth):
    """A call of a known function with positional arguments, as many as it takes."""
    if not isinstance(node.func, ast.Name):
        raise ExpressionError("not allowed: calling anything but a function by its name")
    name = node.func.id
    if name not in FUNCTIONS:
        raise ExpressionError(f"unknown function {name!r} (functions: "
                              f"{', '.join(sorted(FUNCTIONS))})")
    if node.keywords:
        raise ExpressionError(f"not allowed: keyword arguments (to {name})")
    function, fewest, most = FUNCTIONS[name]
    args = [_compile(a, depth + 1) for a in node.args]
    if len(args) < fewest or (most is not None and len(args) > most):
        wanted = f"{fewest}" if fewest == most else f"at least {fewest}"
        raise ExpressionError(f"wrong number of arguments to {name}: {len(args)} "
                              f"(takes {wanted})")
    return lambda env: function(*(a(env) for a in args))


def _compile(node, depth=0):
    """A function env -> value for the checked tree `node` (raises ExpressionError)."""
    if depth > MAX_DEPTH:
        raise ExpressionError(f"nested more than {MAX_DEPTH} deep")
    if isinstance(node, ast.Constant):
        value = _number(node)
        return lambda env: value
    if isinstance(node, ast.Name):
        return _name(node)
    if isinstance(node, ast.BinOp):
        if type(node.op) not in OPERATORS:
            _refuse(node.op)
        op, left, right = (OPERATORS[type(node.op)], _compile(node.left, depth + 1),
                           _compile(node.right, depth + 1))
        return lambda env: op(left(env), right(env))
    if isinstance(node, ast.UnaryOp):
        if type(node.op) not in UNARY:
            _refuse(node.op)
        op, operand = UNARY[type(node.op)], _compile(node.operand, depth + 1)
        return lambda env: op(operand(env))
    if isinstance(node, ast.Call):
        return _call(node, depth)
    _refuse(node)


def _parse(text):
    """The parse tree of the text (not yet checked), or ExpressionError for bad syntax."""
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"longer than {MAX_LENGTH} characters")
    source = text.strip()
    if not source:
        raise ExpressionError("empty expression")
    try:
        with warnings.catch_warnings():  # a warning (an odd escape, say) refuses, never prints
            warnings.simplefilter("error")
            return ast.parse(source, mode="eval").body
    except SyntaxError as error:
        lead = len(text) - len(text.lstrip())
        raise ExpressionError(f"syntax error {_position(error, source, lead)}: "
                              f"{error.msg}") from None


def _position(error, source, lead):
    """Where a syntax error is, in the user's text (lead: blanks stripped before it)."""
    if error.lineno and error.lineno > 1:
        return f"at line {error.lineno}, column {error.offset}"
    if not error.offset or error.offset > len(source):
        return "at the end"
    return f"at column {error.offset + lead}"


class Expression:
    """A checked expression in the VARIABLES and CONSTANTS; calling it gives float64 values."""

    def __init__(self, text):
        self.text = text
        self._function = _compile(_parse(text))

    def __repr__(self):
        return f"Expression({self.text!r})"

    def __call__(self, x, y, cx=0.0, cy=0.0):
        """Values at the points (x, y) (arrays or numbers, broadcast together) of a body with
        centroid (cx, cy); raises ExpressionError at the first point where one is not finite."""
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, cx, cy)))
        env = dict(zip(VARIABLES, arrays))
        with np.errstate(all="ignore"):
            values = np.broadcast_to(self._function(env), arrays[0].shape).astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            k = bad[0]
            raise ExpressionError(f"{self.text!r} is not finite ({values.flat[k]}) at "
                                  f"x = {arrays[0].flat[k]:.6g}, y = {arrays[1].flat[k]:.6g}")
        return values
