"""A study's report: DIR/study.csv (one row per variant), DIR/study.md and the figures
(matplotlib, Agg): error against wall time with the Pareto front, error against resolution with
the observed order, cost per step against particles."""
import csv
import math
import os

import numpy as np

from ..plotting import _pyplot
from .spec import RESOLUTION_KEYS

PARTICLE_KINDS = ("fluid", "wall", "inflow", "outflow", "total")
FIGURES = {"error_vs_wall.png": "error against wall time (Pareto front in red)",
           "error_vs_resolution.png": "error against spacing (observed order in the legend)",
           "cost_per_step.png": "wall time per step against particles"}


def particles(summary):
    """All particles at the end of the run (fluid, wall, inflow and outflow), None unknown."""
    counts = (summary or {}).get("particles", {})
    return sum(counts.get(k, 0) for k in PARTICLE_KINDS) if counts else None


def ms_per_step(record):
    """Wall milliseconds per step of a variant's run (NaN without a summary)."""
    summary = record.outcome.summary
    return 1e3 * record.wall_seconds() / summary["steps"] if summary and summary.get("steps") \
        else math.nan


def _measured(records):
    """The records with an error: completed and measured."""
    return [r for r in records if r.status == "completed" and math.isfinite(r.error)]


def pareto_front(records):
    """Names of the measured variants no other beats in both wall time and error, by wall
    time."""
    front, best = [], math.inf
    for r in sorted(_measured(records), key=lambda r: (r.wall_seconds(), r.error)):
        if r.error < best:
            front.append(r.variant.name)
            best = r.error
    return front


def groups(study, records):
    """label -> records that differ only in resolution (refine, particles.spacing,
    problem.side): the lines of the convergence and cost figures."""
    others = [k for k in study.varied if k not in RESOLUTION_KEYS]
    out = {}
    for r in records:
        label = ",".join(f"{k}={format_value(r.variant.values[k])}" for k in others)
        out.setdefault(label or "all variants", []).append(r)
    return out


def fitted_slope(x, y):
    """Least-squares slope of log y against log x over the positive pairs; None with fewer
    than two distinct x."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if len(np.unique(x[ok])) < 2:
        return None
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def format_value(value):
    """A varied value as study.csv and study.md show it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _number(value, form):
    return "" if value is None or not math.isfinite(value) else format(value, form)


def rows(study, records):
    """The rows of study.csv, in the study's order."""
    front = set(pareto_front(records))
    stages = sorted({s for r in records for s in ((r.outcome.summary or {}).get("stages") or {})})
    out = []
    for r in records:
        summary = r.outcome.summary or {}
        row = {"variant": r.variant.name,
               **{k: format_value(r.variant.values[k]) for k in study.varied},
               "spacing": f"{r.variant.spacing:.6g}",
               "smoothing_length": f"{r.variant.smoothing_length:.6g}",
               "error": _number(r.error, ".6g"), "wall_seconds": _number(r.wall_seconds(), ".3f"),
               "process_seconds": _number(r.outcome.seconds, ".3f"),
               "steps": summary.get("steps", ""), "particles": particles(summary) or "",
               "status": r.status, "resumed": "yes" if r.outcome.resumed else "no",
               "pareto": "yes" if r.variant.name in front else "no",
               "reason": r.reason, "detail": r.detail}
        row.update({f"stage_{s}": _number((summary.get("stages") or {}).get(s), ".4f")
                    for s in stages})
        out.append(row)
    return out


def write_csv(path, table):
    """The rows (dicts with the same keys) as a CSV file with a header."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)


def _log_axes(ax, xlabel, ylabel):
    """Log-log axes whose tick labels are plain numbers (a range within a decade labels its
    minor ticks, which "2.6 x 10^2" labels would overlap)."""
    from matplotlib.ticker import LogFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(LogFormatter())
        axis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")


def _save(fig, output, name):
    """Write the figure to output/name and close it; the name."""
    fig.tight_layout()
    fig.savefig(os.path.join(output, name), dpi=100)
    _pyplot().close(fig)
    return name


def error_vs_wall(records, output):
    """Error against wall seconds, each variant labelled, the Pareto front joined in red."""
    measured = [r for r in _measured(records) if r.error > 0]
    if not measured:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot([r.wall_seconds() for r in measured], [r.error for r in measured], "o", color="C0")
    for r in measured:
        ax.annotate(r.variant.name, (r.wall_seconds(), r.error), fontsize=7,
                    textcoords="offset points", xytext=(4, 4))
    front = {r.variant.name: r for r in measured}
    points = [front[n] for n in pareto_front(measured)]
    ax.plot([r.wall_seconds() for r in points], [r.error for r in points], "s-", color="C3",
            drawstyle="steps-post", label="Pareto front")
    _log_axes(ax, "wall seconds", "error")
    ax.legend()
    return _save(fig, output, "error_vs_wall.png")


def _by_group(study, records, x_of, y_of, xlabel, ylabel, name, output, slope_name):
    """One line per group of y against x, log-log, the fitted slope in the legend."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    drawn = False
    for label, members in groups(study, records).items():
        points = sorted((x_of(r), y_of(r)) for r in members)
        points = [(x, y) for x, y in points if x > 0 and y > 0 and math.isfinite(y)]
        if not points:
            continue
        slope = fitted_slope(*zip(*points))
        legend = label if slope is None else f"{label} ({slope_name} {slope:.2f})"
        ax.plot(*zip(*points), "o-", label=legend)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    _log_axes(ax, xlabel, ylabel)
    ax.legend(fontsize=8)
    return _save(fig, output, name)


def observed_orders(study, records):
    """label -> the slope of log error against log spacing (None where the group has one
    resolution): the observed order of convergence."""
    return {label: fitted_slope([_spacing(r) for r in members], [_error(r) for r in members])
            for label, members in groups(study, _measured(records)).items()}


def _spacing(r):
    return r.variant.spacing


def _error(r):
    return r.error


def _particles(r):
    return particles(r.outcome.summary) or 0


def figures(study, records, output):
    """The PNG files written into output (those with something to show)."""
    made = [error_vs_wall(records, output),
            _by_group(study, _measured(records), _spacing, _error, "spacing", "error",
                      "error_vs_resolution.png", output, "order"),
            _by_group(study, [r for r in records if r.status != "failed"], _particles,
                      ms_per_step, "particles", "ms per step", "cost_per_step.png", output,
                      "slope")]
    return [m for m in made if m]


def markdown(study, records, table, pictures):
    """The text of study.md."""
    target = f"scene `{study.target.path}`" if study.target.path else \
        "the manufactured Poisson problem"
    lines = [f"# Study {study.name}", "",
             f"Study file `{study.path}`, {target}, {study.ranks} rank(s). Error measure "
             f"`{study.measure.name}`: {study.measure.help}.", ""]
    lines += [f"- set `{k}` = {format_value(v)}" for k, v in study.fixed.items()]
    lines += [f"- vary `{k}` over {', '.join(map(format_value, v))}"
              for k, v in study.varied.items()]
    lines += ["", "| variant | error | wall s | steps | particles | ms/step | status | detail |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r, row in zip(records, table):
        lines.append(f"| {r.variant.name} | {row['error'] or '-'} | {row['wall_seconds']} | "
                     f"{row['steps']} | {row['particles']} | {_number(ms_per_step(r), '.2f')} | "
                     f"{r.status}{' (earlier)' if r.outcome.resumed else ''} | "
                     f"{r.reason or r.detail} |")
    front = pareto_front(records)
    lines += ["", f"Pareto front (error against wall time): {', '.join(front) or 'none'}."]
    orders = observed_orders(study, records)
    known = {k: v for k, v in orders.items() if v is not None}
    if known:
        lines += ["", "Observed order (slope of log error against log spacing):", ""]
        lines += [f"- {label}: {order:.2f}" for label, order in known.items()]
    lines += [""] + [f"![{FIGURES[p]}]({p})" for p in pictures]
    return "\n".join(lines) + "\n"


def write_report(study, records, output):
    """study.csv, the figures and study.md into output; the file names written."""
    table = rows(study, records)
    write_csv(os.path.join(output, "study.csv"), table)
    pictures = figures(study, records, output)
    with open(os.path.join(output, "study.md"), "w") as f:
        f.write(markdown(study, records, table, pictures))
    return ["study.csv", "study.md"] + pictures
