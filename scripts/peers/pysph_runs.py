"""PySPH 1.0b2 as a measured peer of fpm-petsc, on one core, beside it in one script.

PySPH is never imported here: it lives in its own virtual environment (installed by
``scripts/peers/install_pysph.sh``) and each run is a subprocess of that environment's python
running ``pysph_driver.py``, pinned to one core (``taskset -c CPU`` where available,
``OMP_NUM_THREADS=1``; PySPH runs serially unless given ``--openmp``). This module needs only
the standard library, so any python3 can import it, e.g. a benchmark script of the project::

    sys.path.insert(0, "scripts/peers")
    import pysph_runs
    if pysph_runs.installed():
        peer = pysph_runs.dam_break(output_dir="out/peers/db")   # front_rms, wall_seconds, ...
        tg = pysph_runs.taylor_green(scheme="edac")              # l1_error, decay_error, ...

Timings leave PySPH's one-time compilation out: the driver calls the example's
``Application.setup`` (which compiles or loads the cached kernels) and times ``solve()`` alone,
the interval PySPH itself prints as "Run took". ``wall_seconds`` is that wall time,
``cpu_seconds`` the process CPU time over it (steadier on a shared machine); ``repeat=N`` runs
N times and keeps the smallest of each.

The runs (exactly the examples' command lines, run as ``python -m MODULE ARGS``):

- dam break: ``pysph.examples.dam_break_2d --scheme wcsph --tf 0.7 --disable-output``
  (timing) or ``... --pfreq 20 -d DIR`` (with output, for the front). The example's own
  post-processing plots x.max() of the fluid against T = t sqrt(2 g / a), a = 1 m (against
  Koshizuka & Oka); here that front, and also the front of the particles with at least 5 fluid
  neighbours within 3 dx (fpm-petsc's rule), are compared with Martin & Moyce at their points
  with T <= 3 (13 points; tf = 0.7 s is T = 3.10).
- Taylor-Green: ``pysph.examples.taylor_green --scheme edac --nx 50 --tf 2.0 -d DIR``
  (Re = 100, lattice, no perturbation, are the example's defaults; --pfreq 100 is too).
  The errors are the example's post_process, recomputed from the last output file (t = 2):
  L1 = mean|speed - exact speed| / mean|exact speed|, decay = |max speed - exp(-8 pi^2 t/Re)| /
  exp(-8 pi^2 t/Re).

CLI: ``python3 scripts/peers/pysph_runs.py {dam-break,taylor-green,warm,all} [options]``,
which prints the result as JSON (``--help`` for the options).
"""

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
DRIVER = os.path.join(HERE, "pysph_driver.py")
PYSPH_VERSION = "1.0b2"
G = 9.81             # dam_break_2d: gravity (m/s^2)
COLUMN_WIDTH = 1.0   # dam_break_2d: a, the column's width (m); its height is 2a
MM_FILE = "martin_moyce_1952_front_n2.csv"


def venv_dir():
    """PySPH's virtual environment: $PYSPH_VENV, else
    ${FPM_PEERS_DIR:-~/.cache/fpm-petsc-peers}/pysph-venv (as install_pysph.sh)."""
    if os.environ.get("PYSPH_VENV"):
        return os.environ["PYSPH_VENV"]
    base = os.environ.get("FPM_PEERS_DIR") or os.path.join(
        os.path.expanduser("~"), ".cache", "fpm-petsc-peers")
    return os.path.join(base, "pysph-venv")


def pysph_python():
    return os.path.join(venv_dir(), "bin", "python")


def installed():
    """True when the PySPH environment exists and imports PySPH 1.0b2."""
    py = pysph_python()
    if not os.access(py, os.X_OK):
        return False
    probe = "import pysph, pysph.base.nnps; print(pysph.__version__)"
    try:
        out = subprocess.run([py, "-c", probe], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return out.returncode == 0 and out.stdout.strip() == PYSPH_VERSION


def one_core_env():
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMEXPR_NUM_THREADS"):
        env[var] = "1"
    env.pop("PYTHONPATH", None)   # nothing of the caller's environment leaks into PySPH's
    env.pop("PYTHONHOME", None)
    return env


def run_example(module, args, analyse=None, cpu=0, timeout=None, log=None):
    """Run ``python -m MODULE ARGS`` of PySPH through the driver; return the driver's result.

    cpu: the core to pin to with taskset (None: no pinning). log: a file for PySPH's output
    (default: kept only on failure, in the error message)."""
    if not installed():
        raise RuntimeError(f"PySPH {PYSPH_VERSION} is not installed in {venv_dir()}; run "
                           "bash scripts/peers/install_pysph.sh")
    fd, result_path = tempfile.mkstemp(prefix="pysph_", suffix=".json")
    os.close(fd)
    cmd = [pysph_python(), DRIVER, "--json", result_path]
    if analyse:
        cmd += ["--analyse", analyse]
    cmd += [module] + list(args)
    if cpu is not None and shutil.which("taskset"):
        cmd = ["taskset", "-c", str(cpu)] + cmd
    own_log = log is None
    if own_log:
        fd, log = tempfile.mkstemp(prefix="pysph_", suffix=".log")
        os.close(fd)
    try:
        with open(log, "w") as out:
            proc = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=one_core_env(),
                                  timeout=timeout, cwd=tempfile.gettempdir())
        if proc.returncode != 0:
            with open(log) as f:
                tail = f.read()[-3000:]
            raise RuntimeError(f"PySPH run failed ({proc.returncode}): {' '.join(cmd)}\n{tail}")
        with open(result_path) as f:
            result = json.load(f)
    finally:
        os.unlink(result_path)
        if own_log:
            os.unlink(log)
    result["command"] = " ".join(["python", "-m", module] + list(args))
    result["driver_command"] = " ".join(cmd)
    return result


def _best_of(repeat, run):
    """Call run() repeat times (>= 1); return the first result with the smallest wall and CPU
    times of all (each run is deterministic, only its timing varies), and every timing."""
    results = [run() for _ in range(max(1, int(repeat)))]
    r = results[0]
    r["wall_seconds_all"] = [x["wall_seconds"] for x in results]
    r["cpu_seconds_all"] = [x["cpu_seconds"] for x in results]
    r["wall_seconds"] = min(r["wall_seconds_all"])
    r["cpu_seconds"] = min(r["cpu_seconds_all"])
    r["seconds_per_step"] = r["wall_seconds"] / max(1, r["steps"])
    r["us_per_particle_step"] = 1e6 * r["wall_seconds"] / max(
        1, r["steps"] * sum(r["particles"].values()))
    return r


def _interp(x, xs, ys):
    """Linear interpolation of (xs, ys), xs increasing, clamped at the ends (as numpy.interp)."""
    if x <= xs[0]:
        return ys[0]
    for i in range(1, len(xs)):
        if x <= xs[i]:
            w = (x - xs[i - 1]) / (xs[i] - xs[i - 1])
            return ys[i - 1] + w * (ys[i] - ys[i - 1])
    return ys[-1]


def martin_moyce(t_max=3.0):
    """Martin & Moyce (1952), n^2 = 2: [(T, x/a)] with T <= t_max, from the project's copy."""
    for d in (os.path.join(ROOT, "scripts", "reference"),
              os.path.join(ROOT, "..", "shared", "data"), "/work/shared/data"):
        path = os.path.join(d, MM_FILE)
        if os.path.exists(path):
            break
    else:
        raise FileNotFoundError(MM_FILE)
    points = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line or line.startswith("#") or line[0].isalpha():
                continue
            T, Z = (float(v) for v in line.split(",")[:2])
            if T <= t_max + 1e-12:
                points.append((T, Z))
    return points


def front_rms(T, Z, t_max=3.0):
    """RMS of the front x/a interpolated at Martin & Moyce's points with T <= t_max
    (fpm-petsc's scripts/validate.py does the same), or None when the run ends before them."""
    ref = martin_moyce(t_max)
    if not T or T[-1] < ref[-1][0] - 1e-9:
        return None
    return math.sqrt(sum((_interp(Tr, T, Z) - Zr) ** 2 for Tr, Zr in ref) / len(ref))


def dam_break(output_dir=None, tf=0.7, scheme="wcsph", pfreq=20, cpu=0, extra_args=(),
              timeout=None, log=None, repeat=1):
    """PySPH's 2D dam break (pysph.examples.dam_break_2d) on one core.

    Without output_dir: ``--scheme SCHEME --tf TF --disable-output``, the timing run (PySPH
    writes only its log and info file, into a temporary folder removed afterwards).
    With output_dir: ``... --pfreq PFREQ -d OUTPUT_DIR`` (the output files cost a little time),
    and the front against Martin & Moyce.

    repeat: run that many times and report the smallest times (wall_seconds_all, cpu_seconds_all
    hold each run's). extra_args: more of the example's options (e.g. ["--max-steps", "10"]).

    Returns a dict: wall_seconds, cpu_seconds (of the solve alone), setup_seconds (includes the
    one-time compilation), steps, particles (fluid), particles_total, particles_by_array, h, dx,
    dt_initial, us_per_particle_step, command; with output also front_T, front_Z (x.max()/a, the
    example's front), front_Z_bulk (>= 5 fluid neighbours within 3 dx), front_rms and
    front_rms_bulk (T <= 3; None when tf < 0.68), mm_points.
    """
    args = ["--scheme", scheme, "--tf", repr(float(tf))]
    tmp = None
    if output_dir is None:
        tmp = tempfile.mkdtemp(prefix="pysph_dam_break_")
        args += ["--disable-output", "-d", tmp]
    else:
        os.makedirs(output_dir, exist_ok=True)
        args += ["--pfreq", str(int(pfreq)), "-d", os.path.abspath(output_dir)]
    args += list(extra_args)
    try:
        r = _best_of(repeat, lambda: run_example(
            "pysph.examples.dam_break_2d", args,
            analyse=None if output_dir is None else "dam_break", cpu=cpu, timeout=timeout,
            log=log))
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    r["particles_by_array"] = r.pop("particles")
    r["particles"] = r["particles_by_array"]["fluid"]
    r["particles_total"] = sum(r["particles_by_array"].values())
    r["h"] = r["fluid_h"]
    r["dx"] = r.get("app_dx")
    r["T_end"] = r["t_end"] * math.sqrt(2 * G / COLUMN_WIDTH)
    if output_dir is not None:
        r["front_rms"] = front_rms(r["front_T"], r["front_Z"])
        r["front_rms_bulk"] = front_rms(r["front_T"], r["front_Z_bulk"])
        r["mm_points"] = len(martin_moyce())
    return r


def taylor_green(nx=50, tf=2.0, scheme="edac", re=100.0, perturb=0.0, output_dir=None, cpu=0,
                 extra_args=(), timeout=None, log=None, repeat=1):
    """PySPH's Taylor-Green vortex (pysph.examples.taylor_green) on one core: L = 1, U = 1,
    periodic unit square, nx x nx lattice particles (perturb = 0: none), h = dx, fixed dt =
    0.25 h / (c0 + U) with c0 = 10 (weakly compressible schemes), to t = tf.

    ``--scheme SCHEME --nx NX --re RE --tf TF -d DIR`` (with --perturb when nonzero); the output
    files (every 100 steps and at tf) go to output_dir, or a temporary folder removed
    afterwards. repeat, extra_args: as dam_break.

    Returns a dict: wall_seconds, cpu_seconds (solve alone), l1_error and decay_error at the
    last output (t_error = tf), history (t, n, l1, decay, peak speed, kinetic energy per output
    file), particles, steps, dt, h, dx, command.
    """
    tmp = None
    if output_dir is None:
        tmp = output_dir = tempfile.mkdtemp(prefix="pysph_taylor_green_")
    os.makedirs(output_dir, exist_ok=True)
    args = ["--scheme", scheme, "--nx", str(int(nx)), "--re", repr(float(re)),
            "--tf", repr(float(tf))]
    if perturb:
        args += ["--perturb", repr(float(perturb))]
    args += ["-d", os.path.abspath(output_dir)] + list(extra_args)
    try:
        r = _best_of(repeat, lambda: run_example(
            "pysph.examples.taylor_green", args, analyse="taylor_green", cpu=cpu,
            timeout=timeout, log=log))
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    r["particles_by_array"] = r.pop("particles")
    r["particles"] = r["particles_by_array"]["fluid"]
    r["h"] = r["fluid_h"]
    r["dx"] = r.get("app_dx")
    r["dt"] = r["dt_initial"]
    last = r["history"][-1]
    r["t_error"] = last["t"]
    r["l1_error"] = last["l1"]
    r["decay_error"] = last["decay"]
    if tmp:
        r["output_dir"] = None
    return r


def warm(cpu=0):
    """Compile (once; PySPH caches it in ~/.pysph/source) the kernels of the runs above, with a
    single step of each."""
    done = []
    for scheme in ("wcsph",):
        done.append(dam_break(scheme=scheme, cpu=cpu, extra_args=["--max-steps", "1"]))
    for scheme in ("edac", "tvf"):
        done.append(taylor_green(scheme=scheme, cpu=cpu, extra_args=["--max-steps", "1"]))
    return [{"command": d["command"], "setup_seconds": d["setup_seconds"]} for d in done]


def _summary(r):
    """The result without its long per-output lists, for printing."""
    return {k: v for k, v in r.items() if k not in ("front_T", "front_Z", "front_Z_bulk",
                                                   "history")}


def main(argv=None):
    parser = argparse.ArgumentParser(description="PySPH 1.0b2 peer runs on one core")
    parser.add_argument("what", choices=["dam-break", "taylor-green", "warm", "all"])
    parser.add_argument("--scheme", help="dam break: wcsph (default), edac, sisph, ...; "
                        "Taylor-Green: edac (default), tvf, ...")
    parser.add_argument("--tf", type=float, help="final time (0.7 / 2.0)")
    parser.add_argument("--output", help="output folder (dam break: enables the front)")
    parser.add_argument("--pfreq", type=int, default=20, help="dam break output every N steps")
    parser.add_argument("--nx", type=int, default=50)
    parser.add_argument("--cpu", default="0", help="core for taskset; 'none' for no pinning")
    parser.add_argument("--full", action="store_true", help="print the per-output lists too")
    parser.add_argument("--log", help="write PySPH's own output to this file")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run each that many times, report the smallest times")
    opts = parser.parse_args(argv)
    cpu = None if opts.cpu == "none" else int(opts.cpu)
    show = (lambda r: r) if opts.full else _summary
    if opts.what == "warm":
        out = warm(cpu)
    elif opts.what == "dam-break":
        out = show(dam_break(opts.output, opts.tf or 0.7, opts.scheme or "wcsph", opts.pfreq,
                             cpu, log=opts.log, repeat=opts.repeat))
    elif opts.what == "taylor-green":
        out = show(taylor_green(opts.nx, opts.tf or 2.0, opts.scheme or "edac",
                                output_dir=opts.output, cpu=cpu, log=opts.log,
                                repeat=opts.repeat))
    else:
        base = opts.output or tempfile.mkdtemp(prefix="pysph_peers_")
        out = {
            "dam_break_timing": show(dam_break(None, 0.7, "wcsph", cpu=cpu, repeat=opts.repeat)),
            "dam_break_front": show(dam_break(os.path.join(base, "dam_break"), 0.7, "wcsph",
                                              opts.pfreq, cpu)),
            "taylor_green_edac": show(taylor_green(opts.nx, 2.0, "edac", cpu=cpu,
                                                   repeat=opts.repeat)),
            "taylor_green_tvf": show(taylor_green(opts.nx, 2.0, "tvf", cpu=cpu,
                                                  repeat=opts.repeat)),
        }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
