"""Build and install geal_splat (C++ rasterizer) and geal (the GEAL model).

Install with ``pip install --no-build-isolation .`` after ``pip install torch==2.13.0 ninja``:
the extension compiles against the torch that is already installed, so pip must not build in an
isolated environment (that would fetch another torch).
"""
import glob
import os
import platform
import sys
import sysconfig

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


omp_compile, omp_link = openmp_flags()
sources = sorted(glob.glob(os.path.join("csrc", "**", "*.cpp"), recursive=True))
# The ctest-only sources live under csrc/tests and are built by CMake, not by setup.py.
# No -march: the build runs on any CPU of its architecture. The compositing kernels are compiled
# once per x86-64 level by their own torch-free units (csrc/cpu/raster_kernels_*.cpp, each under a
# target pragma) and chosen at import from the CPU's features (csrc/isa_dispatch.cpp).
sources = [s for s in sources if os.sep + "tests" + os.sep not in s]

extension = CppExtension(
    name="geal_splat._C",
    sources=sources,
    include_dirs=[os.path.join(HERE, "csrc")],
    # -fno-wrapv undoes the -fwrapv that Python's own CFLAGS put first: defined signed overflow blocks
    # loop optimisations, and made the blend forward about 30% slower. Nothing here relies on it.
    extra_compile_args={"cxx": ["-O3", "-std=c++20", "-fvisibility=hidden", "-fno-wrapv"] + omp_compile},
    extra_link_args=omp_link,
)


class BuildExt(BuildExtension.with_options(use_ninja=True)):
    """torch's BuildExtension (ninja) with one object folder for every kind of install.

    A regular ``pip install .`` builds in ``build/temp.<platform>-<python>``, but setuptools' editable
    install (``pip install -e .``) compiles in a fresh temporary folder every time, so the test
    command's editable reinstall recompiled every kernel right after README's main command had. Here
    both put their objects in the regular install's folder: ninja then recompiles only what changed
    (a source, a header, a flag) and a reinstall costs a link. A lock keeps two concurrent installs
    of the same tree from running ninja in that folder at once.

    It also hands the compiler flags of this build to ``build_info()`` as the string define
    ``GEAL_SPLAT_BUILD_FLAGS`` (Python's own compile flags, then the extension's).
    """

    def finalize_options(self):
        super().finalize_options()
        self.build_temp = os.path.join(HERE, "build", f"temp.{sysconfig.get_platform()}-{sys.implementation.cache_tag}")

    def build_extensions(self):
        for ext in self.extensions:
            used = [flag for flag in self.compiler.compiler_so[1:] if not flag.startswith("-I")]
            used += ext.extra_compile_args["cxx"]
            define = f'-DGEAL_SPLAT_BUILD_FLAGS="{" ".join(used)}"'
            # one argv entry: torch shell-quotes each flag for ninja, and distutils passes argv as is
            ext.extra_compile_args["cxx"] = ext.extra_compile_args["cxx"] + [define]
        os.makedirs(self.build_temp, exist_ok=True)
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return super().build_extensions()
        with open(os.path.join(self.build_temp, ".build.lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            return super().build_extensions()

    def copy_file(self, infile, outfile, *args, **kwargs):
        """An editable install copies the built library into geal_splat/: replace it (a temporary
        sibling, then os.replace) rather than rewrite it in place, which would change the code under
        every running process that has the old one loaded."""
        if os.path.isdir(outfile):
            outfile = os.path.join(outfile, os.path.basename(infile))
        if not os.path.exists(outfile):
            return super().copy_file(infile, outfile, *args, **kwargs)
        import shutil
        import tempfile

        fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(outfile)}.", dir=os.path.dirname(outfile))
        os.close(fd)
        try:
            shutil.copy2(infile, tmp)
            os.replace(tmp, outfile)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return outfile, True


setup(
    name="geal",
    version="0.1.0",
    description="geal_splat, a CPU Gaussian-splatting rasterizer for PyTorch, and GEAL 3D affordance learning",
    packages=find_packages(include=["geal_splat", "geal_splat.*", "geal", "geal.*"]),
    package_data={"geal": ["configs/*.yaml"]},
    ext_modules=[extension],
    cmdclass={"build_ext": BuildExt},
    python_requires=">=3.10",
    install_requires=[
        "torch==2.13.0",
        "numpy",
        "trimesh",
        "charset_normalizer",  # trimesh imports it to read .obj files but does not declare it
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
