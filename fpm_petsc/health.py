"""Run health: the reasons a run stops before its end time, each with the step, the time and the
particle that shows it (the fastest, or a non-finite one)."""
import math

import numpy as np

from .diagnostics import COLUMNS
from .geometry import FLUID
from .parallel import text_of_largest

VOLUME_COLLAPSE = 0.5  # a closed fluid measured below this fraction of its first volume stopped


class RunStopped(RuntimeError):
    """A run that went wrong or was stopped: the reason goes into summary.json."""


class Health:
    """The checks after every step (collective): non-finite diagnostics, the parts' own checks
    (a particle that escaped every wall), a closed fluid whose volume fell below half its first
    value (the cloud scattered; the particles in no triangle, which count a spacing squared
    each, left out: a cloud scattered into lone particles kept 57% of it and ran on at 1,000
    m/s), a pressure solve that did not converge, and a dt below the
    scene's min_dt."""

    def __init__(self, comm, parts, min_dt, initial_volume=None):
        self.comm = comm
        self.parts = parts
        self.min_dt = min_dt
        self.closed = all(part.keeps_volume for part in parts)
        self.initial_volume = initial_volume  # the fluid volume after the first step

    def check_dt(self, state, dt):
        if dt < self.min_dt:
            raise RunStopped(f"dt {dt:.3g} fell below time.min_dt at step {state.step}, "
                             f"t = {state.time:.6g}; {culprit(self.comm, state)}")

    def check_step(self, state, row, info):
        at = f"at step {row['step']}, t = {row['time']:.6g}"
        values = {c: row[c] for c in COLUMNS if c != "front_x"}
        bad = [c for c, v in values.items() if not math.isfinite(float(v))]
        if bad:
            raise RunStopped(f"non-finite {', '.join(bad)} {at}; {culprit(self.comm, state)}")
        for part in self.parts:
            reason = part.health(state)
            if reason:
                raise RunStopped(f"{reason} {at}")
        if self.initial_volume is None:
            self.initial_volume = row["volume"]
        connected = row["volume"] - row["lone_volume"]  # the triangles' and skin's
        if self.closed and connected < VOLUME_COLLAPSE * self.initial_volume:
            share = 100 * connected / self.initial_volume
            raise RunStopped(f"the fluid volume fell to {share:.0f}% of its first value {at} "
                             f"(the particles scattered); {culprit(self.comm, state)}")
        if not info.pressure_converged:
            raise RunStopped(f"the pressure solver did not converge {at} (residual "
                             f"{info.pressure_residual:.2e}); {culprit(self.comm, state)}")


def culprit(comm, state):
    """'particle ID at (x, y), speed S': the fastest fluid particle, a non-finite one first
    (collective)."""
    fluid = state["kind"] == FLUID
    speed = np.linalg.norm(state["v"], axis=1)
    speed = np.where(np.isfinite(speed) & np.isfinite(state["p"]), speed, np.inf)
    speed = np.where(fluid, speed, -1.0)
    k = int(np.argmax(speed)) if state.n else -1
    text = None
    if k >= 0:
        x = state["x"][k]
        text = f"particle {int(state['ids'][k])} at ({x[0]:.6g}, {x[1]:.6g}), speed {speed[k]:.3g}"
    return text_of_largest(comm, speed[k] if k >= 0 else -2.0, text) or "no fluid particle"
