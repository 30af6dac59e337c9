"""Build and install fpm-petsc: the Python package and its compiled kernels (src/)."""
import numpy
from Cython.Build import cythonize
from setuptools import Extension, find_packages, setup

kernels = Extension(
    "fpm_petsc.kernels._compiled",
    sources=["src/_compiled.pyx", "src/fpm_kernels.c"],
    include_dirs=["src", numpy.get_include()],
    extra_compile_args=["-O3", "-std=c99", "-Wall", "-Wno-unused-function"],
    define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
)

setup(
    name="fpm-petsc",
    version="0.1.0",
    description="MPI-parallel Finite Pointset Method for incompressible free-surface flow",
    packages=find_packages(include=["fpm_petsc", "fpm_petsc.*"]),
    ext_modules=cythonize([kernels], language_level=3),
    python_requires=">=3.9",
    install_requires=["numpy", "scipy", "mpi4py", "petsc4py", "h5py", "meshio", "matplotlib"],
    entry_points={"console_scripts": ["fpm-petsc = fpm_petsc.cli:main"]},
)
