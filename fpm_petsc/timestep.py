"""The time step: dt = min(cfl h / max speed, max_dt, the parts' limits (viscous, capillary)),
or the scene's fixed dt where that is smaller."""
import numpy as np

from .geometry import FLUID
from .parallel import global_max


class TimeStepControl:
    def __init__(self, comm, settings, h, parts):
        self.comm = comm
        self.settings = settings  # the scene's [time] section
        self.h = h
        self.parts = parts

    def limits(self, state):
        """name -> the largest dt each limit allows (collective)."""
        t = self.settings
        fluid = state["kind"] == FLUID
        speed = global_max(self.comm, np.linalg.norm(state["v"][fluid], axis=1), empty=0.0)
        limits = {"max_dt": t["max_dt"]}
        if speed > 0:
            limits["cfl"] = t["cfl"] * self.h / speed
        for part in self.parts:
            limits.update(part.time_step_limits(state))
        if t["dt"] is not None:
            limits["dt"] = t["dt"]
        return limits

    def __call__(self, state):
        """The next dt (collective)."""
        return min(self.limits(state).values())
