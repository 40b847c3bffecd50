// Tile intersection (binning): which Gaussians can touch which tile, sorted by
// (image, tile, depth, index). Torch-free; the caller allocates between the two passes because the
// number of intersections is data dependent.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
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

// Tile rectangle [x0, x1) x [y0, y1) of Gaussian n in image i; false when it touches no tile.
// The extent is conservative and opacity aware (see conic_extent), so every pixel where
// alpha >= 1/255 lies in a listed tile.
template <typename T>
inline bool tile_rect(const IntersectArgs<T>& a, int64_t i, int64_t n, int64_t r[4]) {
  const int64_t in = i * a.N + n;
  if (a.radii[in] <= 0) return false;
  const int64_t row = i / (a.I / a.J);
  const double L = sigma_threshold(a.opacities[row * a.N + n]);
  double rx, ry;
  if (!conic_extent(a.conics[in * 3 + 0], a.conics[in * 3 + 1], a.conics[in * 3 + 2], L, rx, ry)) return false;
  int64_t px0, px1, py0, py1;
  if (!pixel_range(a.means2d[in * 2 + 0], rx, 0, a.width - 1, px0, px1)) return false;
  if (!pixel_range(a.means2d[in * 2 + 1], ry, 0, a.height - 1, py0, py1)) return false;
  r[0] = px0 / a.tile_size; r[1] = px1 / a.tile_size + 1;
  r[2] = py0 / a.tile_size; r[3] = py1 / a.tile_size + 1;
  return true;
}

// Images per parallel chunk: small scenes run inline (a parallel region costs more than they do).
template <typename T>
inline int64_t images_grain(const IntersectArgs<T>& a) {
  return std::max<int64_t>(1, 16384 / std::max<int64_t>(a.N, 1));
}

// Pass 1: counts[i * tiles + t] = number of Gaussians touching tile t of image i.
template <typename T, typename ParallelFor>
void intersect_count(const IntersectArgs<T>& a, int64_t* counts, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = tx * a.tiles_y();
  pf(a.I, images_grain(a), [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      int64_t* cnt = counts + i * tiles;
      std::fill(cnt, cnt + tiles, int64_t(0));
      for (int64_t n = 0; n < a.N; ++n) {
        int64_t r[4];
        if (!tile_rect(a, i, n, r)) continue;
        for (int64_t y = r[2]; y < r[3]; ++y)
          for (int64_t x = r[0]; x < r[1]; ++x) cnt[y * tx + x] += 1;
      }
    }
  });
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

// Pass 2: fill flat_ids (Gaussian index n within its image) so that each tile's range
// [offsets[t], offsets[t + 1]) lists its Gaussians by increasing depth, ties by index.
template <typename T, typename ParallelFor>
void intersect_fill(const IntersectArgs<T>& a, const int64_t* offsets, int32_t* flat_ids, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = tx * a.tiles_y();
  pf(a.I, images_grain(a), [&](int64_t begin, int64_t end) {
    std::vector<int64_t> order, cursor(tiles);
    std::vector<int64_t> rects;
    for (int64_t i = begin; i < end; ++i) {
      order.clear();
      rects.assign(a.N * 4, 0);
      for (int64_t n = 0; n < a.N; ++n)
        if (tile_rect(a, i, n, rects.data() + n * 4)) order.push_back(n);
      const T* dep = a.depths + i * a.N;
      // Indices are pushed in increasing order, so a stable sort by depth breaks ties by index.
      std::stable_sort(order.begin(), order.end(), [dep](int64_t l, int64_t r) { return dep[l] < dep[r]; });
      std::copy(offsets + i * tiles, offsets + (i + 1) * tiles, cursor.begin());
      for (int64_t n : order) {
        const int64_t* r = rects.data() + n * 4;
        for (int64_t y = r[2]; y < r[3]; ++y)
          for (int64_t x = r[0]; x < r[1]; ++x) flat_ids[cursor[y * tx + x]++] = int32_t(n);
      }
    }
  });
}

}  // namespace cpu
}  // namespace geal_splat
