"""The hot loops: compiled kernels (src/) and their NumPy reference twins.

`compiled` and `reference` offer the same functions with the same signatures:
neighbours, neighbours_of, neighbour_weights, wls_derivatives, wls_quality, count_marked,
marked_range, operator_pattern, wls_poisson, free_surface, sor_sweep, global_csr (the pressure
matrix's rows), nearest_segment (the walls' push-back, inflow, outflow and management),
delaunay_stars (the volume's triangles).
`get(backend)` picks one.
"""
from . import reference

try:
    from . import _compiled as compiled
except ImportError:  # pragma: no cover - only when the extension was not built
    compiled = None


def get(backend: str = "compiled"):
    """The kernel module for `backend` ("compiled" or "numpy")."""
    if backend == "numpy":
        return reference
    if backend == "compiled":
        if compiled is None:
            raise ImportError("fpm_petsc's compiled kernels are not built: run `make install`")
        return compiled
    raise ValueError(f"unknown kernel backend {backend!r} (expected 'compiled' or 'numpy')")
