// geal_splat: the operator schemas (the one TORCH_LIBRARY block; CPU kernels are registered next
// to their drivers in projection.cpp, intersect.cpp and rasterize.cpp) and the pybind11 module for
// the non-tensor API (build_info).
#include <torch/extension.h>
#include <torch/library.h>

#include <string>

#include "checks.h"
#include "isa_dispatch.h"
#include "visibility.h"

TORCH_LIBRARY(geal_splat, m) {
  // EWA projection (SPEC §2). Shapes: see csrc/projection.h.
  m.def(
      "projection_ewa(Tensor means, Tensor? quats, Tensor? scales, Tensor? covars, Tensor viewmats, Tensor Ks, "
      "int width, int height, float eps2d, float near_plane, float far_plane) "
      "-> (Tensor means2d, Tensor conics, Tensor depths, Tensor radii)");
  m.def(
      "projection_ewa_backward(Tensor means, Tensor? quats, Tensor? scales, Tensor? covars, Tensor viewmats, "
      "Tensor Ks, int width, int height, float eps2d, float near_plane, float far_plane, Tensor v_means2d, "
      "Tensor v_conics, Tensor v_depths) -> (Tensor v_means, Tensor v_quats, Tensor v_scales, Tensor v_covars)");
  // Tile binning, sorted by (image, tile, depth, index). Shapes: see csrc/intersect.h.
  m.def(
      "intersect_tiles(Tensor means2d, Tensor conics, Tensor opacities, Tensor depths, Tensor radii, int width, "
      "int height, int tile_size) -> (Tensor tile_offsets, Tensor flat_ids)");
  // Front-to-back compositing of any number of channels and an optional depth channel. Shapes:
  // see csrc/rasterize.h.
  m.def(
      "rasterize_to_pixels(Tensor means2d, Tensor conics, Tensor? colors, Tensor opacities, Tensor? depths, "
      "Tensor? backgrounds, Tensor tile_offsets, Tensor flat_ids, int width, int height, int tile_size, int topk, "
      "bool expected_depth, bool keep_hits) -> (Tensor render_colors, Tensor render_alphas, Tensor topk_ids, "
      "Tensor topk_weights, Tensor hit_starts, Tensor hit_pixels, Tensor hit_values)");
  m.def(
      "rasterize_to_pixels_backward(Tensor means2d, Tensor conics, Tensor? colors, Tensor opacities, "
      "Tensor? depths, Tensor? backgrounds, Tensor tile_offsets, Tensor flat_ids, int width, int height, "
      "int tile_size, bool expected_depth, Tensor v_render_colors, Tensor v_render_alphas, Tensor? hit_starts, "
      "Tensor? hit_pixels, Tensor? hit_values, bool absgrad=False) "
      "-> (Tensor v_means2d, Tensor v_conics, Tensor v_colors, Tensor v_opacities, Tensor v_depths, "
      "Tensor v_backgrounds, Tensor v_means2d_abs)");
}

namespace geal_splat {

// The vector unit of the kernel path in use (isa_dispatch.h).
std::string simd_level() {
  const std::string isa = current_isa();
  if (isa == "avx512") return "AVX512";
  if (isa == "avx2") return "AVX2";
#if defined(__x86_64__) || defined(_M_X64)
  return "SSE2";
#elif defined(__ARM_NEON)
  return "NEON";
#else
  return "scalar";
#endif
}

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
  // The compile flags setup.py passed (Python's own, then the extension's); a build without them
  // (another build system) falls back to what the predefined macros reveal.
  std::string flags;
#if defined(GEAL_SPLAT_BUILD_FLAGS)
  flags = GEAL_SPLAT_BUILD_FLAGS;
#else
#if defined(__OPTIMIZE__)
  flags += "-O3";
#endif
#if defined(_OPENMP)
  flags += " -fopenmp";
#endif
#endif
#if defined(_OPENMP)
  info["openmp"] = true;
  info["openmp_version"] = int(_OPENMP);
#else
  info["openmp"] = false;
#endif
  info["flags"] = flags;
  info["simd"] = simd_level();
  info["isa"] = current_isa();
  info["isa_available"] = available_isas();
  info["isa_compiled"] = compiled_isas();
  info["num_threads"] = at::get_num_threads();
  info["parallel_backend"] = at::get_parallel_info();
  return info;
}

}  // namespace geal_splat

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("build_info", &geal_splat::build_info,
        "Compiler, flags, OpenMP, the kernel path in use and those available, and the thread count.");
  m.def("set_isa", &geal_splat::set_isa, "Use the compositing kernels of one ISA path (baseline, avx2, avx512).");
  m.def("current_isa", &geal_splat::current_isa, "The ISA path in use.");
  // Eager-mode input validation (not an op: rasterization() skips it under torch.compile).
  m.def("all_finite", &geal_splat::all_finite, "Whether a float32/float64 CPU tensor has no NaN or Inf.");
  m.def("first_bad_covariance", static_cast<int64_t (*)(const at::Tensor&)>(&geal_splat::first_bad_covariance),
        "Flat index of the first [..., 3, 3] matrix that is not symmetric positive semi-definite within the "
        "tolerance, or -1.");
  m.def("visible_radii", &geal_splat::visible_radii,
        "(visible, radii zeroed where not visible, their per-pair maximum, all visible) from int32 radii [..., 2].");
  m.attr("COVARIANCE_TOLERANCE") = geal_splat::kCovarianceTolerance;
  m.attr("MAX_OUTPUT_ELEMENTS") = geal_splat::kMaxOutputElements;
}
