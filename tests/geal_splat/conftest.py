"""Runs the float32 rasterizer tests once per ISA path of the build (geal_splat.set_isa, as
GEAL_SPLAT_ISA does at import). A path this CPU cannot run is skipped with that reason. float64
renders use the baseline kernels on every path (csrc/cpu/raster_kernels.h), so the float64 tests run
once."""
import pytest

import geal_splat

# Modules whose every test runs per path, and test names that do wherever they are.
ISA_MODULES = {"test_threads"}
ISA_TESTS = ("float32",)


def pytest_generate_tests(metafunc):
    name = metafunc.module.__name__.rsplit(".", 1)[-1]
    if "isa_path" not in metafunc.fixturenames:
        return
    if name not in ISA_MODULES and not any(t in metafunc.function.__name__ for t in ISA_TESTS):
        return
    info = geal_splat.build_info()
    params = [pytest.param(p, marks=() if p in info["isa_available"] else
                           pytest.mark.skip(reason=f"this CPU cannot run the {p} path"), id=p)
              for p in info["isa_compiled"]]
    metafunc.parametrize("isa_path", params, indirect=True)


@pytest.fixture(autouse=True)
def isa_path(request):
    """The ISA path of a parametrised test (set for its duration), else the default one."""
    path = getattr(request, "param", None)
    if path is None:
        yield geal_splat.current_isa()
        return
    before = geal_splat.current_isa()
    geal_splat.set_isa(path)
    try:
        yield path
    finally:
        geal_splat.set_isa(before)
