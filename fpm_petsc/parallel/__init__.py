"""Everything that talks MPI: spatial decomposition, migration, ghosts, reductions.

The numerical core sees only owned + ghost arrays; it never calls MPI itself.
"""
from .decomposition import RCB, migrate, needs_rebalance
from .halo import Halo
from .reductions import first_given, global_max, global_min, global_sum, owned_offset

__all__ = ["RCB", "Halo", "migrate", "needs_rebalance", "first_given", "global_max",
           "global_min", "global_sum", "owned_offset"]
