"""Everything that talks MPI: spatial decomposition, migration, ghosts, reductions. (Parallel
file access lives in fpm_petsc/io/.)

The numerical core sees only owned + ghost arrays; it never calls MPI itself.
"""
from .decomposition import RCB, migrate, needs_rebalance, previous_rows
from .halo import Halo
from .reductions import (barrier, first_given, gathered_values, global_all, global_any,
                         global_count, global_counts, global_max, global_maxima, global_min,
                         global_sum, largest_per_name, owned_offset, text_of_largest)

__all__ = ["RCB", "Halo", "migrate", "needs_rebalance", "previous_rows", "barrier",
           "first_given", "gathered_values", "global_all", "global_any",
           "global_count", "global_counts", "global_max", "global_maxima", "global_min",
           "global_sum", "largest_per_name", "owned_offset", "text_of_largest"]
