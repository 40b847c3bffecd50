// Tile intersection (binning): which Gaussians can touch which tile, sorted by
// (image, tile, depth, index). Torch-free; the caller allocates between the two passes because the
// number of intersections is data dependent.
//
// This header holds what the binning shares with the rest of the build (argument and scratch types,
// the exact sigma threshold and extents, which tile_list.h uses too) in the default target; the two
// passes themselves are in intersect_kernels_cpu.h, compiled per ISA level.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <numeric>
#include <utility>
#include <vector>

#include "cpu/constants.h"

namespace geal_splat {
namespace cpu {

// I images, N Gaussians per image; image i reads opacity row i / (I / J) of opacities [J, N].
template <typename T>
struct IntersectArgs {
  int64_t I = 0, N = 0, J = 1;
  const T* means2d = nullptr;    // [I, N, 2]
  const T* conics = nullptr;     // [I, N, 3]
  const T* opacities = nullptr;  // [J, N]
  const T* depths = nullptr;     // [I, N]
  const int32_t* radii = nullptr;  // [I, N]; 0 = culled by the projection
  int64_t width = 0, height = 0, tile_size = 16;
  int64_t tiles_x() const { return (width + tile_size - 1) / tile_size; }
  int64_t tiles_y() const { return (height + tile_size - 1) / tile_size; }
};

// Largest sigma = 1/2 d^T conic d at which alpha = o exp(-sigma) can still reach 1/255, widened by a
// small margin so that float rounding in the blend loop can never see a pixel outside the tile box.
// Negative for o < 1/255 (the Gaussian is culled).
template <typename T>
inline double sigma_threshold(T opacity) {
  const double o = double(opacity);
  if (!(o >= kAlphaMin)) return -1.0;
  const double L = std::log(o / kAlphaMin);
  return L * (1.0 + 1e-4) + 1e-4;
}

// Half extents (pixels) of the set {d : 1/2 d^T Q d <= L} for conic Q = [[qa, qb], [qb, qc]]:
// sqrt(2 L (Q^-1)_xx) along x, i.e. sqrt(2 ln(255 o)) standard deviations, padded for rounding.
// False when the conic is not positive definite or L < 0 (culled).
inline bool conic_extent(double qa, double qb, double qc, double L, double& rx, double& ry) {
  const double det = qa * qc - qb * qb;
  if (!(L >= 0) || !(det > 0) || !(qa > 0)) return false;
  rx = std::sqrt(2.0 * L * (qc / det)) * (1.0 + 1e-6) + 1e-3;
  ry = std::sqrt(2.0 * L * (qa / det)) * (1.0 + 1e-6) + 1e-3;
  return std::isfinite(rx) && std::isfinite(ry);
}

// Pixel range [x0, x1] x [y0, y1] (inclusive, clipped to [lo, hi]) whose centres lie within the
// extent; false when empty. Pixel column j has its centre at j + 0.5.
inline bool pixel_range(double m, double r, int64_t lo, int64_t hi, int64_t& p0, int64_t& p1) {
  const double j0 = std::ceil(m - r - 0.5), j1 = std::floor(m + r - 0.5);
  if (!(j1 >= double(lo)) || !(j0 <= double(hi)) || j0 > j1) return false;
  p0 = int64_t(std::max(j0, double(lo)));
  p1 = int64_t(std::min(j1, double(hi)));
  return true;
}

// The pixel span of pixel_range before its clip: [p0, p1] = [ceil(m - r - 1/2), floor(m + r - 1/2)],
// clamped to [-1, size] so that it fits an int32 and clipping it to any [lo, hi] inside [0, size - 1]
// gives pixel_range's answer (empty where pixel_range is false). p0 > p1 when empty (NaN included).
inline void pixel_span(double m, double r, int64_t size, int32_t& p0, int32_t& p1) {
  const double j0 = std::ceil(m - r - 0.5), j1 = std::floor(m + r - 0.5);
  if (!(j0 <= j1)) {
    p0 = 1;
    p1 = 0;
    return;
  }
  p0 = int32_t(std::clamp(j0, -1.0, double(size)));
  p1 = int32_t(std::clamp(j1, -1.0, double(size)));
}

// Tile rectangle [x0, x1) x [y0, y1) of one Gaussian, in tiles.
struct TileRect {
  int32_t x0, x1, y0, y1;
};

// log2(tile_size), or -1 when it is not a power of two.
inline int tile_shift_of(int64_t tile_size) {
  if (tile_size <= 0 || (tile_size & (tile_size - 1)) != 0) return -1;
  int s = 0;
  while ((int64_t(1) << s) < tile_size) ++s;
  return s;
}

// Tile rectangle of a Gaussian with mean (mx, my), conic (qa, qb, qc) and sigma threshold L (see
// sigma_threshold); false when it touches no tile. The extent is conservative and opacity aware
// (see conic_extent), so every pixel where alpha >= 1/255 lies in a listed tile. tile_shift is
// log2(tile_size), or -1 when tile_size is not a power of two (pixel indices are >= 0, so the
// shift equals the division).
inline bool tile_rect(double mx, double my, double qa, double qb, double qc, double L, int64_t width,
                      int64_t height, int64_t tile_size, int tile_shift, TileRect& r) {
  double rx, ry;
  if (!conic_extent(qa, qb, qc, L, rx, ry)) return false;
  int64_t px0, px1, py0, py1;
  if (!pixel_range(mx, rx, 0, width - 1, px0, px1)) return false;
  if (!pixel_range(my, ry, 0, height - 1, py0, py1)) return false;
  if (tile_shift >= 0) {
    r.x0 = int32_t(px0 >> tile_shift); r.x1 = int32_t((px1 >> tile_shift) + 1);
    r.y0 = int32_t(py0 >> tile_shift); r.y1 = int32_t((py1 >> tile_shift) + 1);
  } else {
    r.x0 = int32_t(px0 / tile_size); r.x1 = int32_t(px1 / tile_size + 1);
    r.y0 = int32_t(py0 / tile_size); r.y1 = int32_t(py1 / tile_size + 1);
  }
  return true;
}

// What intersect_count leaves for intersect_fill, so that the fill pass neither recomputes the
// extents (a log and two square roots per Gaussian) nor sorts: each image's visible Gaussians in
// blend order with their tile rectangles.
struct IntersectScratch {
  std::unique_ptr<int32_t[]> ids;     // [I, N]: entries [i N, i N + visible[i]) are image i's, in blend order
  std::unique_ptr<TileRect[]> rects;  // [I, N]: tile rectangle of ids[k]
  std::vector<int64_t> visible;       // [I]
};

// Work below which the binning's loops run inline (a single chunk, no parallel region): (image,
// Gaussian) pairs, some 20-50 ns each (extents, rectangle, sort, fill), so about a millisecond. A
// parallel region gains a fraction of that on an idle core but waits a scheduler slice for its
// second thread when another process holds that core (issue 9; see kProjectionSerialPairs). Each
// image, and each opacity row, is one thread's alone, so the grain changes no bit.
constexpr int64_t kIntersectSerialPairs = int64_t(1) << 15;
// The same for the sigma thresholds, a few ns per opacity.
constexpr int64_t kThresholdSerialRows = int64_t(1) << 16;

// Images per parallel chunk: small scenes run inline (a parallel region costs more than they do).
template <typename T>
inline int64_t images_grain(const IntersectArgs<T>& a) {
  if (a.I * a.N < kIntersectSerialPairs) return std::max<int64_t>(a.I, 1);
  return std::max<int64_t>(1, 16384 / std::max<int64_t>(a.N, 1));
}

// Exclusive prefix sum of counts into offsets (same length); returns the total.
inline int64_t exclusive_scan(const int64_t* counts, int64_t* offsets, int64_t len) {
  int64_t acc = 0;
  for (int64_t k = 0; k < len; ++k) {
    offsets[k] = acc;
    acc += counts[k];
  }
  return acc;
}

}  // namespace cpu
}  // namespace geal_splat
