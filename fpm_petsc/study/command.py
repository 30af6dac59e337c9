"""`fpm-petsc study STUDY.toml --output DIR`: run every variant (a completed one is kept, so a
study resumes), measure its error, and write DIR/study.csv, DIR/study.md and the figures. Runs
on one process; each variant starts its own `mpirun -n ranks`."""
import math
import os
import signal
import sys
from dataclasses import dataclass

from .measures import MeasureError, Run
from .report import write_report
from .runner import run_directory, run_variant
from .spec import load_study


@dataclass(frozen=True)
class Record:
    """A variant's line in the study: its run's Outcome, status ("completed", "failed", or
    "unmeasured" when it completed but the measure could not be taken), error and why."""

    variant: object
    outcome: object
    status: str
    error: float
    detail: str
    reason: str

    def wall_seconds(self):
        """The run's own wall time (summary.json), else the subprocess's."""
        summary = self.outcome.summary
        return summary["wall_seconds"] if summary and "wall_seconds" in summary else \
            self.outcome.seconds


def run_order(study):
    """The variants in the order they run: as listed, with the `self` measure's reference
    first (every other variant is compared with it as soon as it has run)."""
    if study.measure.name != "self":
        return list(study.variants)
    first = study.reference_variant()
    return [first] + [v for v in study.variants if v is not first]


def measure(study, variant, outcome, output, records):
    """The Record of a variant's Outcome, with its error when the run completed."""
    nan = math.nan
    if outcome.status != "completed":
        return Record(variant, outcome, "failed", nan, "", outcome.reason)
    reference = None
    if study.measure.name == "self":
        ref = study.reference_variant()
        if ref is not variant and records[ref.name].status != "completed":
            return Record(variant, outcome, "unmeasured", nan, "",
                          f"the reference variant {ref.name} did not complete")
        reference = Run(run_directory(output, ref), ref.settings)
    run = Run(run_directory(output, variant), variant.settings, reference)
    try:
        result = study.measure.compute(run, study.options)
    except (MeasureError, OSError, ValueError, KeyError) as error:
        return Record(variant, outcome, "unmeasured", nan, "", f"{study.measure.name}: {error}")
    return Record(variant, outcome, "completed", result.error, result.detail, "")


def progress_line(k, n, record):
    """'[k/n] NAME: status, error E, W s' with the reason of a failure."""
    parts = [record.status + (" earlier" if record.outcome.resumed else "")]
    if math.isfinite(record.error):
        parts.append(f"error {record.error:.4g}")
    parts.append(f"{record.wall_seconds():.1f} s")
    line = f"[{k}/{n}] {record.variant.name}: {', '.join(parts)}"
    return f"{line}: {record.reason}" if record.reason else line


def _say(line):
    print(line, flush=True)


def run_study(study, output, say=_say):
    """Run (or resume) every variant and measure it, one progress line each; the Records in
    the study's order."""
    records, order = {}, run_order(study)
    for k, variant in enumerate(order, 1):
        outcome = run_variant(study, variant, output)
        records[variant.name] = measure(study, variant, outcome, output, records)
        say(progress_line(k, len(order), records[variant.name]))
    return [records[v.name] for v in study.variants]


def list_variants(study, output):
    """Print each variant's name, resolution and directory; nothing runs."""
    for v in study.variants:
        print(f"{v.name}  (spacing {v.spacing:g}, h {v.smoothing_length:g})  "
              f"{run_directory(output, v)}")


def _interrupted(number, frame):
    """SIGTERM (a batch system's end of time) ends the study as Ctrl-C does."""
    raise KeyboardInterrupt


def run_command(args):
    """The study subcommand; status 0 when every variant completed and was measured, 1 when
    not, 130 when interrupted (raises StudyError for a bad study file)."""
    study = load_study(args.study)
    output = args.output or os.path.join("out", study.name)
    if args.list:
        list_variants(study, output)
        return 0
    print(f"{study.name}: {len(study.variants)} variant(s) on {study.ranks} rank(s), error "
          f"measure {study.measure.name}; output in {output}", flush=True)
    os.makedirs(output, exist_ok=True)
    previous = signal.signal(signal.SIGTERM, _interrupted)
    try:
        records = run_study(study, output)
    except KeyboardInterrupt:
        print("fpm-petsc: study interrupted; run it again to resume", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    paths = write_report(study, records, output)
    done = sum(r.status == "completed" for r in records)
    print(f"{done} of {len(records)} variant(s) completed and measured; "
          f"{', '.join(os.path.join(output, p) for p in paths)}")
    return 0 if done == len(records) else 1
