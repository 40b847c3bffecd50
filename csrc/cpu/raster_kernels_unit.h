// The body of a kernel unit (raster_kernels_{baseline,avx2,avx512}.cpp): the compositing, projection
// and binning kernels compiled for one x86-64 level and exported as a RasterKernels table (float32 per level; the
// float64 ones only in the baseline unit, see raster_kernels.h). The unit defines, before
// including this, GEAL_SPLAT_ISA_LEVEL (simd_target.h), GEAL_SPLAT_KERNEL_TABLE (the table's name),
// GEAL_SPLAT_KERNEL_NAME (its path name) and, above the baseline, GEAL_SPLAT_KERNEL_TARGET (the
// target pragma, as _Pragma("GCC target(...)"): a #pragma line does not expand macros).
//
// Why a target pragma and not per-file -m flags: everything this unit instantiates from the C++
// library and from the portable headers (std::vector, the hit log, the argument types) is compiled in
// the other units too, and the linker keeps one copy of each; under per-file flags that copy could
// be this unit's AVX-512 code, called from portable code on any CPU. Headers included before the
// pragma keep the default target in every unit (templates take the target of their definition),
// so only the kernels below it use the level's instructions, and they sit in the level's own
// namespace (simd_target.h). tests/geal_splat/test_isa.py checks the built library for that.
#pragma once

#if !defined(GEAL_SPLAT_ISA_LEVEL) || !defined(GEAL_SPLAT_KERNEL_TABLE) || !defined(GEAL_SPLAT_KERNEL_NAME)
#error "define GEAL_SPLAT_ISA_LEVEL, GEAL_SPLAT_KERNEL_TABLE and GEAL_SPLAT_KERNEL_NAME first"
#endif

// Every C++ library header the kernels use, before the target pragma.
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <numeric>
#include <type_traits>
#include <utility>
#include <vector>
#if defined(__x86_64__) || defined(_M_X64)
#include <immintrin.h>
#endif

// The portable (default-target) headers: plain data and bookkeeping, not hot.
#include "cpu/aligned_allocator.h"
#include "cpu/constants.h"
#include "cpu/hit_arrays.h"
#include "cpu/hit_log.h"
#include "cpu/intersect_cpu.h"
#include "cpu/parallel_for.h"
#include "cpu/projection_args.h"
#include "cpu/raster_args.h"
#include "cpu/raster_kernels.h"

#if defined(GEAL_SPLAT_KERNEL_TARGET)
#pragma GCC push_options
GEAL_SPLAT_KERNEL_TARGET
#endif

#include "cpu/intersect_kernels_cpu.h"
#include "cpu/projection_cpu.h"
#include "cpu/tile_list.h"
#include "cpu/rasterize_cpu.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

template <typename T>
void forward_entry(const RasterArgs<T>& a, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids, T* topk_weights,
                   const ParallelFor& pf, HitLogBuilder<T>* log) {
  rasterize_forward(a, K, out_colors, out_alphas, topk_ids, topk_weights, pf, log);
}

template <typename T>
bool backward_entry(const RasterArgs<T>& a, const T* v_out, const T* v_alpha, const RasterGrads<T>& out,
                    int64_t threads, const ParallelFor& pf, const HitLogView<T>* log) {
  return rasterize_backward(a, v_out, v_alpha, out, threads, pf, log);
}

template <typename T>
void project_forward_entry(const ProjectionArgs<T>& a, T* means2d, T* conics, T* depths, int32_t* radii,
                           const ParallelFor& pf) {
  projection_forward(a, means2d, conics, depths, radii, pf);
}

template <typename T>
void project_backward_entry(const ProjectionArgs<T>& a, const T* v_means2d, const T* v_conics, const T* v_depths,
                            T* v_means, T* v_quats, T* v_scales, T* v_covars, const ParallelFor& pf) {
  projection_backward(a, v_means2d, v_conics, v_depths, v_means, v_quats, v_scales, v_covars, pf);
}

template <typename T>
void intersect_count_entry(const IntersectArgs<T>& a, int64_t* counts, IntersectScratch& s, const ParallelFor& pf) {
  intersect_count(a, counts, s, pf);
}

template <typename T>
void intersect_fill_entry(const IntersectArgs<T>& a, const int64_t* offsets, const IntersectScratch& s,
                          int32_t* flat_ids, const ParallelFor& pf) {
  intersect_fill(a, offsets, s, flat_ids, pf);
}

}  // namespace GEAL_SPLAT_ISA_NS

#if !defined(GEAL_SPLAT_KERNEL_TARGET)
extern const RasterKernelsOf<double> kRasterKernelsFloat64;
const RasterKernelsOf<double> kRasterKernelsFloat64 = {&forward_entry<double>,         &backward_entry<double>,
                                                       &project_forward_entry<double>, &project_backward_entry<double>,
                                                       &intersect_count_entry<double>, &intersect_fill_entry<double>};
#endif

extern const RasterKernels GEAL_SPLAT_KERNEL_TABLE;
const RasterKernels GEAL_SPLAT_KERNEL_TABLE = {
    GEAL_SPLAT_KERNEL_NAME,
    {&forward_entry<float>, &backward_entry<float>, &project_forward_entry<float>, &project_backward_entry<float>,
     &intersect_count_entry<float>, &intersect_fill_entry<float>},
    &kRasterKernelsFloat64,
};

}  // namespace cpu
}  // namespace geal_splat

#if defined(GEAL_SPLAT_KERNEL_TARGET)
#pragma GCC pop_options
#endif
