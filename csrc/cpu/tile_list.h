// One tile's Gaussians gathered into contiguous arrays (structure of arrays) in blend order, with
// the pixel box of each inside the tile. Shared by the forward and the backward tile passes.
#pragma once

#include <cstdint>
#include <vector>

#include "cpu/intersect_cpu.h"
#include "cpu/raster_args.h"

namespace geal_splat {
namespace cpu {

// Per (image, Gaussian) constants of the blend: the sigma threshold beyond which alpha < 1/255 for
// sure, and the half extents of that region in pixels (the same conservative extent as the binning).
// Computed once per call: a Gaussian sits in several tiles, and log / sqrt per tile entry cost more
// than the blending of a small Gaussian.
template <typename T>
struct GaussianExtents {
  std::vector<T> thr;          // [I * N]; < 0 when culled (opacity < 1/255)
  std::vector<double> rx, ry;  // [I * N]; rx < 0 when the conic is not positive definite

  template <typename ParallelFor>
  void compute(const RasterArgs<T>& a, ParallelFor&& pf) {
    const int64_t total = a.I * a.N;
    thr.resize(total);
    rx.resize(total);
    ry.resize(total);
    // Inline below kIntersectSerialPairs (image, Gaussian) pairs (a log and a square root each).
    const int64_t grain =
        total < kIntersectSerialPairs ? std::max<int64_t>(a.I, 1) : std::max<int64_t>(1, 8192 / std::max<int64_t>(a.N, 1));
    pf(a.I, grain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const T* op = a.opacities + a.opacity_row(i) * a.N;
        for (int64_t n = 0; n < a.N; ++n) {
          const int64_t in = i * a.N + n;
          const double L = sigma_threshold(op[n]);
          thr[in] = T(L);
          if (!conic_extent(a.conics[in * 3 + 0], a.conics[in * 3 + 1], a.conics[in * 3 + 2], L, rx[in], ry[in]))
            rx[in] = ry[in] = -1.0;
        }
      }
    });
  }
};

template <typename T>
struct TileList {
  std::vector<T> mx, my, qa, qb, qc, op, thr, z;
  std::vector<const T*> col;  // colour row of each Gaussian (unused when D == 0)
  std::vector<int32_t> id;
  // Pixel box inside the tile, tile-local and inclusive; bx0 > bx1 when the Gaussian misses the tile.
  std::vector<int32_t> bx0, bx1, by0, by1;
  int64_t size = 0;

  // Entries [begin, end) of flat_ids, all in `image`. Without extents (a backward reading the
  // forward's hit log needs no blend), thr and the boxes are left unset.
  void gather(const RasterArgs<T>& a, const GaussianExtents<T>* ext, int64_t image, int64_t begin, int64_t end,
              int64_t tx0, int64_t ty0, int64_t tw, int64_t th) {
    size = end - begin;
    for (auto* v : {&mx, &my, &qa, &qb, &qc, &op, &thr, &z}) v->resize(size);
    for (auto* v : {&id, &bx0, &bx1, &by0, &by1}) v->resize(size);
    col.resize(size);
    const T* colors = a.D > 0 ? a.colors + a.color_row(image) * a.N * a.D : nullptr;
    const T* opac = a.opacities + a.opacity_row(image) * a.N;
    const T* dep = a.has_depth() ? a.depths + image * a.N : nullptr;
    for (int64_t k = 0; k < size; ++k) {
      const int64_t n = a.flat_ids[begin + k];
      const int64_t in = image * a.N + n;
      id[k] = int32_t(n);
      mx[k] = a.means2d[in * 2 + 0];
      my[k] = a.means2d[in * 2 + 1];
      qa[k] = a.conics[in * 3 + 0];
      qb[k] = a.conics[in * 3 + 1];
      qc[k] = a.conics[in * 3 + 2];
      op[k] = opac[n];
      z[k] = dep ? dep[n] : T(0);
      col[k] = colors ? colors + n * a.D : nullptr;
      if (!ext) continue;
      thr[k] = ext->thr[in];
      int64_t x0, x1, y0, y1;
      if (ext->rx[in] >= 0 && pixel_range(mx[k], ext->rx[in], tx0, tx0 + tw - 1, x0, x1) &&
          pixel_range(my[k], ext->ry[in], ty0, ty0 + th - 1, y0, y1)) {
        bx0[k] = int32_t(x0 - tx0); bx1[k] = int32_t(x1 - tx0);
        by0[k] = int32_t(y0 - ty0); by1[k] = int32_t(y1 - ty0);
      } else {
        bx0[k] = 1; bx1[k] = 0; by0[k] = 1; by1[k] = 0;
      }
    }
  }
};

}  // namespace cpu
}  // namespace geal_splat
