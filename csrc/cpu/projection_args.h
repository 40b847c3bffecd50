// The inputs of the EWA projection kernels (cpu/projection_cpu.h): plain pointers and sizes, shared by
// the op driver (csrc/projection.cpp) and every ISA unit's kernels, so it lives outside the ISA
// namespaces. Torch-free.
#pragma once

#include <cstdint>

namespace geal_splat {
namespace cpu {

// All arrays are dense, row-major. S scenes, C cameras per scene, N Gaussians per scene.
template <typename T>
struct ProjectionArgs {
  int64_t S = 0, C = 0, N = 0;
  const T* means = nullptr;     // [S, N, 3] world-space centres
  const T* quats = nullptr;     // [S, N, 4] (w, x, y, z), any non-zero norm; nullptr when covars given
  const T* scales = nullptr;    // [S, N, 3]; nullptr when covars given
  const T* covars = nullptr;    // [S, N, 3, 3]; used when quats == nullptr
  const T* viewmats = nullptr;  // [S, C, 4, 4] world-to-camera, OpenCV axes
  const T* Ks = nullptr;        // [S, C, 3, 3] pinhole intrinsics
  int64_t width = 0, height = 0;
  T eps2d = T(0.3), near_plane = T(0.01), far_plane = T(1e10);
};

}  // namespace cpu
}  // namespace geal_splat
