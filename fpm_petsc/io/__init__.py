"""Files: particle snapshots in HDF5, written in parallel by all ranks."""
from .hdf5 import read_particles, write_particles

__all__ = ["read_particles", "write_particles"]
