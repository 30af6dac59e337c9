"""The particles a rank owns and the time: what a step advances and a checkpoint keeps."""
from dataclasses import dataclass

import numpy as np

STATE_FIELDS = ("x", "v", "p", "kind", "normal", "ids", "free_surface", "curvature", "mass")


@dataclass
class State:
    """The owned particles of one rank (arrays named as STATE_FIELDS) and the time."""

    arrays: dict
    time: float = 0.0
    step: int = 0
    next_id: int = 0  # the permanent id the next new particle gets (the same on every rank)

    def __getitem__(self, name):
        return self.arrays[name]

    @property
    def n(self):
        return len(self.arrays["ids"])

    def copy(self):
        return State({k: v.copy() for k, v in self.arrays.items()}, time=self.time,
                     step=self.step, next_id=self.next_id)

    def keep(self, mask):
        """Only the particles where `mask` is True stay."""
        self.arrays = {name: values[mask] for name, values in self.arrays.items()}

    def append(self, extra):
        """Add the particles of `extra` (name -> array for every state field)."""
        self.arrays = {name: np.concatenate([values, extra[name]])
                       for name, values in self.arrays.items()}
