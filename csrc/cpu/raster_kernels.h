// The compositing, projection and binning kernels of one x86-64 level (or of the build target), as a table of
// entry points.
// Each table is defined by a kernel unit (cpu/raster_kernels_*.cpp, see raster_kernels_unit.h);
// the op driver picks one at run time (isa_dispatch.h). Torch-free.
#pragma once

#include <cstdint>

#include "cpu/hit_log.h"
#include "cpu/intersect_cpu.h"
#include "cpu/parallel_for.h"
#include "cpu/projection_args.h"
#include "cpu/raster_args.h"

namespace geal_splat {
namespace cpu {

template <typename T>
struct RasterKernelsOf {
  // rasterize_forward (rasterize_forward_cpu.h): out_colors [I,H,W,D'], out_alphas [I,H,W],
  // topk_ids / topk_weights [I,H,W,K] when K > 0, and the hit log when `log` is not null.
  void (*forward)(const RasterArgs<T>& a, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids,
                  T* topk_weights, const ParallelFor& pf, HitLogBuilder<T>* log);
  // rasterize_backward (rasterize_backward_cpu.h): v_out [I,H,W,D'], v_alpha [I,H,W]; false when
  // the log's pixels did not fit its tiles.
  bool (*backward)(const RasterArgs<T>& a, const T* v_out, const T* v_alpha, const RasterGrads<T>& out,
                   int64_t threads, const ParallelFor& pf, const HitLogView<T>* log);
  // projection_forward (projection_cpu.h): means2d [S,C,N,2], conics [S,C,N,3], depths [S,C,N],
  // radii [S,C,N,2].
  void (*project_forward)(const ProjectionArgs<T>& a, T* means2d, T* conics, T* depths, int32_t* radii,
                          const ParallelFor& pf);
  // projection_backward (projection_cpu.h): from v_means2d, v_conics, v_depths to v_means [S,N,3]
  // and v_quats [S,N,4] + v_scales [S,N,3], or v_covars [S,N,3,3] (the others null).
  void (*project_backward)(const ProjectionArgs<T>& a, const T* v_means2d, const T* v_conics, const T* v_depths,
                           T* v_means, T* v_quats, T* v_scales, T* v_covars, const ParallelFor& pf);
  // intersect_count (intersect_kernels_cpu.h): counts [I, tiles_y, tiles_x] and the scratch for the fill.
  void (*intersect_count)(const IntersectArgs<T>& a, int64_t* counts, IntersectScratch& s, const ParallelFor& pf);
  // intersect_fill: flat_ids [M] from the exclusive scan of the counts.
  void (*intersect_fill)(const IntersectArgs<T>& a, const int64_t* offsets, const IntersectScratch& s,
                         int32_t* flat_ids, const ParallelFor& pf);
};

// float64 renders (gradchecks, tests) run the baseline's kernels on every path: compiling them once
// per level too would double the build of the kernel units for no use.
struct RasterKernels {
  const char* name;  // "baseline", "avx2" or "avx512"
  RasterKernelsOf<float> f32;
  const RasterKernelsOf<double>* f64;
  template <typename T>
  const RasterKernelsOf<T>& of() const {
    if constexpr (sizeof(T) == 4) return f32;
    else return *f64;
  }
};

// The baseline unit's float64 kernels, which every table points to.
extern const RasterKernelsOf<double> kRasterKernelsFloat64;

// The portable kernels (SSE2 on x86-64, the build target elsewhere): always present.
extern const RasterKernels kRasterKernelsBaseline;
#if defined(__x86_64__) || defined(_M_X64)
extern const RasterKernels kRasterKernelsAvx2;    // x86-64-v3: AVX2 + FMA
extern const RasterKernels kRasterKernelsAvx512;  // x86-64-v4: AVX-512 F/DQ/VL/BW
#endif

}  // namespace cpu
}  // namespace geal_splat
