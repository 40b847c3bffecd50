"""Build and install geal_splat (C++ rasterizer) and geal (the GEAL model).

Install with ``pip install --no-build-isolation .`` after ``pip install torch==2.13.0 ninja``:
the extension compiles against the torch that is already installed, so pip must not build in an
isolated environment (that would fetch another torch).
"""
import glob
import os
import platform

from setuptools import find_packages, setup

import torch
from torch.utils.cpp_extension import BuildExtension, CppExtension

HERE = os.path.dirname(os.path.abspath(__file__))


def openmp_flags():
    """Compiler and linker flags for OpenMP, chosen from how torch itself was built."""
    info = torch.__config__.parallel_info()
    if "OpenMP" in info and platform.system() != "Darwin":
        return ["-fopenmp"], ["-fopenmp"]
    return [], []


def simd_flags():
    """Target the build machine's vector unit unless GEAL_SPLAT_PORTABLE=1 asks for a generic build."""
    if os.environ.get("GEAL_SPLAT_PORTABLE", "0") == "1":
        return []
    if platform.machine() in ("x86_64", "AMD64", "aarch64", "arm64"):
        return ["-march=native", "-DGEAL_SPLAT_MARCH_NATIVE=1"]
    return []


omp_compile, omp_link = openmp_flags()
sources = sorted(glob.glob(os.path.join("csrc", "**", "*.cpp"), recursive=True))
# The ctest-only sources live under csrc/tests and are built by CMake, not by setup.py.
sources = [s for s in sources if os.sep + "tests" + os.sep not in s]

extension = CppExtension(
    name="geal_splat._C",
    sources=sources,
    include_dirs=[os.path.join(HERE, "csrc")],
    # -fno-wrapv undoes the -fwrapv that Python's own CFLAGS put first: defined signed overflow blocks
    # loop optimisations, and made the blend forward about 30% slower. Nothing here relies on it.
    extra_compile_args={"cxx": ["-O3", "-std=c++20", "-fvisibility=hidden", "-fno-wrapv"] + omp_compile + simd_flags()},
    extra_link_args=omp_link,
)

setup(
    name="geal",
    version="0.1.0",
    description="geal_splat, a CPU Gaussian-splatting rasterizer for PyTorch, and GEAL 3D affordance learning",
    packages=find_packages(include=["geal_splat", "geal_splat.*", "geal", "geal.*"]),
    package_data={"geal": ["configs/*.yaml"]},
    ext_modules=[extension],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=True)},
    python_requires=">=3.10",
    install_requires=[
        "torch==2.13.0",
        "numpy",
        "trimesh",
        "transformers",
        "safetensors",
        "tqdm",
        "matplotlib",
        "scikit-learn",
        "scipy",
        "pyyaml",
        "tensorboard",
    ],
    extras_require={"test": ["pytest", "ninja"]},
    entry_points={"console_scripts": ["geal=geal.cli:main"]},
)
