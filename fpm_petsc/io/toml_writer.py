"""Writing TOML: the value types scenes and studies use (strings, integers, floats, booleans,
arrays of them, inline tables, tables and arrays of tables). `tomllib.loads(dumps(data))`
gives `data` back; the standard library reads TOML but does not write it."""
import json
import math
import re

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(name):
    """A bare key where TOML allows one, else a quoted key."""
    return name if _BARE_KEY.match(name) else json.dumps(name)


def value_text(value):
    """One TOML value: a scalar, an array or an inline table."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are valid in a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {value_text(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML form for {type(value).__name__} {value!r}")


def _is_table_array(value):
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def dumps(data, header=""):
    """TOML text of a document: top-level keys, then [tables], then [[arrays of tables]]; the
    tables' own entries are key = value lines (nested tables inline). `header` lines go first
    as comments."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    plain = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_table_array(v)}
    lines += [f"{_key(k)} = {value_text(v)}" for k, v in plain.items()]
    for name, table in data.items():
        if isinstance(table, dict):
            lines += ["", f"[{_key(name)}]"]
            lines += [f"{_key(k)} = {value_text(v)}" for k, v in table.items()]
    for name, tables in data.items():
        if _is_table_array(tables):
            for table in tables:
                lines += ["", f"[[{_key(name)}]]"]
                lines += [f"{_key(k)} = {value_text(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
