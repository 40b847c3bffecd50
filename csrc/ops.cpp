// geal_splat: operator schemas (one TORCH_LIBRARY block) and the pybind11 module for the
// non-tensor API. The rasterizer ops are added here by the kernel work.
#include <torch/extension.h>

#include <string>

namespace geal_splat {

// Describes how this binary was built: what a user quotes in a bug report.
pybind11::dict build_info() {
  pybind11::dict info;
#if defined(__clang__)
  info["compiler"] = std::string("clang ") + __clang_version__;
#elif defined(__GNUC__)
  info["compiler"] = std::string("gcc ") + __VERSION__;
#else
  info["compiler"] = std::string("unknown");
#endif
#if defined(_OPENMP)
  info["openmp"] = true;
#else
  info["openmp"] = false;
#endif
  info["num_threads"] = at::get_num_threads();
  return info;
}

}  // namespace geal_splat

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("build_info", &geal_splat::build_info, "Compiler, flags, OpenMP, SIMD level and thread count of this build.");
}
