"""Running one variant in DIR/runs/<variant>/: the resume rule and the run itself, a
subprocess (`mpirun -n ranks --oversubscribe ...`, or the program alone on one rank) whose
output goes to run.log there.

Resume rule: a variant is not run again when its directory holds summary.json with end
"completed" from as many ranks, beside a scene.toml (problem.toml) with the same text as the
variant's now. Anything else is cleared and run afresh, failed runs included. run.json records
each run's command, exit status, wall seconds (start-up included) and whether it ran past the
study's time limit.
"""
import json
import math
import os
import shutil
import subprocess
import time
from dataclasses import dataclass

STOP_GRACE = 60.0  # s a variant past its time limit gets to stop cleanly after SIGTERM


@dataclass(frozen=True)
class Outcome:
    """How a variant's run went: "completed" or "failed" (with the reason), whether the outputs
    are an earlier study's (resumed), summary.json's contents (None without one) and the wall
    seconds of the subprocess, start-up included (from run.json when resumed)."""

    status: str
    resumed: bool
    reason: str
    summary: dict
    seconds: float


def run_directory(output, variant):
    """DIR/runs/<variant>/."""
    return os.path.join(output, "runs", variant.name)


def _summary(directory):
    """summary.json of the run in the directory (None without one)."""
    try:
        with open(os.path.join(directory, "summary.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _run_record(directory):
    """run.json of the last run in the directory ({} without one)."""
    try:
        with open(os.path.join(directory, "run.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def completed_summary(directory, variant, target, ranks):
    """summary.json of the variant's completed run in `directory`, or None (the resume rule)."""
    try:
        with open(os.path.join(directory, target.file_name), encoding="utf-8") as f:
            text = f.read()
    except OSError:
        return None
    summary = _summary(directory)
    if text != variant.text or not summary:
        return None
    return summary if summary.get("end") == "completed" and summary.get("ranks") == ranks \
        else None


def launcher(ranks):
    """The command prefix that starts `ranks` processes (nothing for one)."""
    return [] if ranks == 1 else ["mpirun", "-n", str(ranks), "--oversubscribe"]


def _environment():
    """The environment the study started with, and Open MPI allowed to run as root. Given
    explicitly: an MPI process (the study runs in one) has Open MPI's singleton variables in
    its C environment, and an mpirun started with them fails without a word."""
    return dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")


def _stop(process):
    """SIGTERM (the run stops cleanly after its step and writes its summary; mpirun passes it
    on to the ranks), then SIGKILL after STOP_GRACE."""
    process.terminate()
    try:
        process.wait(timeout=STOP_GRACE)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _wait(process, time_limit):
    """Wait for the run, stopping it past time_limit; True when it ran past. An interrupt of
    the study (Ctrl-C, SIGTERM) stops the run, then goes on up."""
    try:
        process.wait(timeout=time_limit)
        return False
    except subprocess.TimeoutExpired:
        _stop(process)
        return True
    except KeyboardInterrupt:
        _stop(process)
        raise


def _last_line(path):
    """The last line of the log with words in it (not a rule of dashes)."""
    try:
        with open(path, errors="replace") as f:
            lines = [line.strip() for line in f]
    except OSError:
        return ""
    words = [line for line in lines if line.strip("-=* ")]
    return words[-1] if words else ""


def run_variant(study, variant, output):
    """Run the variant unless it completed before (the resume rule); its Outcome."""
    directory = run_directory(output, variant)
    summary = completed_summary(directory, variant, study.target, study.ranks)
    if summary:
        return Outcome("completed", True, "", summary,
                       _run_record(directory).get("seconds", math.nan))
    shutil.rmtree(directory, ignore_errors=True)
    os.makedirs(directory)
    with open(os.path.join(directory, study.target.file_name), "w", encoding="utf-8") as f:
        f.write(variant.text)
    log_path = os.path.join(directory, "run.log")
    command = launcher(study.ranks) + study.target.command()
    start = time.perf_counter()
    with open(log_path, "w") as log:
        process = subprocess.Popen(command, cwd=directory, env=_environment(), stdout=log,
                                   stderr=subprocess.STDOUT)
        late = _wait(process, study.time_limit)
    seconds = time.perf_counter() - start
    with open(os.path.join(directory, "run.json"), "w") as f:
        json.dump({"command": command, "exit_status": process.returncode, "seconds": seconds,
                   "past_time_limit": late}, f, indent=1)
    summary = _summary(directory)
    end = summary.get("end") if summary else None
    if process.returncode == 0 and end == "completed":
        return Outcome("completed", False, "", summary, seconds)
    detail = end if end and end != "completed" else _last_line(log_path)
    reason = f"ran past time_limit = {study.time_limit:g} s ({detail})" if late else \
        f"exit status {process.returncode}: {detail}"
    return Outcome("failed", False, reason, summary, seconds)
