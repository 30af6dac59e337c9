"""Rank-count independent particle generation: each rank takes a contiguous share of the
candidate indices, and counter-based random numbers make the value drawn for a particle depend
only on the seed and its index, so clouds are the same on any number of ranks."""
import numpy as np

_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(z):
    with np.errstate(over="ignore"):
        return _mix(z)


def _mix(z):
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & _MASK
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK
    return z ^ (z >> np.uint64(31))


def hashed_uniform(seed, index, stream=0):
    """Uniform numbers in [0, 1), one per integer in `index`, for the given seed and stream."""
    index = np.asarray(index, dtype=np.uint64)
    key = _splitmix64(np.uint64(seed) * np.uint64(1000003) + np.uint64(stream))
    bits = _splitmix64(index ^ key)
    return (bits >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def index_share(count, rank, size):
    """The candidate indices [count rank / size, count (rank + 1) / size) of one rank."""
    return np.arange(count * rank // size, count * (rank + 1) // size, dtype=np.int64)
