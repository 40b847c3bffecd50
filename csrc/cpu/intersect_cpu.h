// Tile intersection (binning): which Gaussians can touch which tile, sorted by
// (image, tile, depth, index). Torch-free; the caller allocates between the two passes because the
// number of intersections is data dependent.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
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

// Tile rectangle [x0, x1) x [y0, y1) of one Gaussian, in tiles.
struct TileRect {
  int32_t x0, x1, y0, y1;
};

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

inline int tile_shift_of(int64_t tile_size) {
  if (tile_size <= 0 || (tile_size & (tile_size - 1)) != 0) return -1;
  int s = 0;
  while ((int64_t(1) << s) < tile_size) ++s;
  return s;
}

// Unsigned integer keys in the order of finite floats / doubles: negatives have all bits flipped,
// the rest the sign bit. +0.0 is added first so that -0.0 and +0.0, equal for operator<, get the
// same key (and so fall back to the index order, as the comparison sort did).
inline uint32_t order_key(float v) {
  uint32_t u;
  const float w = v + 0.0f;
  std::memcpy(&u, &w, sizeof(u));
  return u ^ ((u >> 31) ? 0xffffffffu : 0x80000000u);
}
inline uint64_t order_key(double v) {
  uint64_t u;
  const double w = v + 0.0;
  std::memcpy(&u, &w, sizeof(u));
  return u ^ ((u >> 63) ? ~uint64_t(0) : (uint64_t(1) << 63));
}

// Stable LSD radix sort of n items by the 8-bit digits 0 .. Digits - 1 of digit(item, d), least
// significant first; returns a or tmp, whichever holds the result. A digit that all items share is
// skipped (the pass would move nothing): depths of one scene mostly share the exponent byte.
template <int Digits, typename Item, typename Digit>
Item* radix_sort(Item* a, Item* tmp, int64_t n, Digit digit) {
  uint32_t hist[Digits][256] = {};  // n < 2^32 (the driver allows at most 2^31 - 1 Gaussians)
  for (int64_t k = 0; k < n; ++k)
    for (int d = 0; d < Digits; ++d) ++hist[d][digit(a[k], d)];
  Item *src = a, *dst = tmp;
  for (int d = 0; d < Digits; ++d) {
    uint32_t* h = hist[d];
    if (n == 0 || h[digit(src[0], d)] == uint32_t(n)) continue;
    uint32_t acc = 0;
    for (int b = 0; b < 256; ++b) {
      const uint32_t c = h[b];
      h[b] = acc;
      acc += c;
    }
    for (int64_t k = 0; k < n; ++k) dst[h[digit(src[k], d)]++] = src[k];
    std::swap(src, dst);
  }
  return src;
}

// Sorter of one image's visible Gaussians into blend order: increasing depth, ties by increasing
// index (what a stable sort by depth of increasing indices gives). Items are pushed in increasing
// index order. Float: one uint64 per item, the depth key above the index, so that one integer
// compare orders (depth, index) and the radix sort runs over the four key bytes only.
template <typename T>
struct DepthSorter;

template <>
struct DepthSorter<float> {
  using Item = uint64_t;
  static Item make(float depth, int64_t n) { return (uint64_t(order_key(depth)) << 32) | uint64_t(n); }
  static int32_t index(Item v) { return int32_t(uint32_t(v)); }
  static bool less(Item l, Item r) { return l < r; }
  static Item* sort_large(Item* a, Item* tmp, int64_t n) {
    return radix_sort<4>(a, tmp, n, [](Item v, int d) { return uint32_t(v >> (32 + 8 * d)) & 255u; });
  }
};

template <>
struct DepthSorter<double> {
  struct Item {
    uint64_t key;
    int64_t n;
  };
  static Item make(double depth, int64_t n) { return {order_key(depth), n}; }
  static int32_t index(const Item& v) { return int32_t(v.n); }
  static bool less(const Item& l, const Item& r) { return l.key < r.key || (l.key == r.key && l.n < r.n); }
  static Item* sort_large(Item* a, Item* tmp, int64_t n) {
    return radix_sort<8>(a, tmp, n, [](const Item& v, int d) { return uint32_t(v.key >> (8 * d)) & 255u; });
  }
};

// Sorts a[0, n) into blend order (tmp: scratch of n items); returns a or tmp, whichever holds the
// result. Below kInsertionMax items an insertion sort is faster than the histogram passes.
template <typename T>
typename DepthSorter<T>::Item* sort_blend_order(typename DepthSorter<T>::Item* a, typename DepthSorter<T>::Item* tmp,
                                                int64_t n) {
  using S = DepthSorter<T>;
  constexpr int64_t kInsertionMax = 64;
  if (n > kInsertionMax) return S::sort_large(a, tmp, n);
  for (int64_t k = 1; k < n; ++k) {
    const auto v = a[k];
    int64_t j = k;
    for (; j > 0 && S::less(v, a[j - 1]); --j) a[j] = a[j - 1];
    a[j] = v;
  }
  return a;
}

// What intersect_count leaves for intersect_fill, so that the fill pass neither recomputes the
// extents (a log and two square roots per Gaussian) nor sorts: each image's visible Gaussians in
// blend order with their tile rectangles.
struct IntersectScratch {
  std::unique_ptr<int32_t[]> ids;     // [I, N]: entries [i N, i N + visible[i]) are image i's, in blend order
  std::unique_ptr<TileRect[]> rects;  // [I, N]: tile rectangle of ids[k]
  std::vector<int64_t> visible;       // [I]
};

// Images per parallel chunk: small scenes run inline (a parallel region costs more than they do).
template <typename T>
inline int64_t images_grain(const IntersectArgs<T>& a) {
  return std::max<int64_t>(1, 16384 / std::max<int64_t>(a.N, 1));
}

// Pass 1: counts[i * tiles + t] = number of Gaussians touching tile t of image i; fills s for
// intersect_fill.
template <typename T, typename ParallelFor>
void intersect_count(const IntersectArgs<T>& a, int64_t* counts, IntersectScratch& s, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = tx * a.tiles_y();
  const int shift = tile_shift_of(a.tile_size);
  s.ids.reset(new int32_t[a.I * a.N]);
  s.rects.reset(new TileRect[a.I * a.N]);
  s.visible.assign(a.I, 0);
  // Sigma thresholds [J, N]: one log per opacity, shared by the I / J images that read its row.
  std::unique_ptr<double[]> thr(new double[a.J * a.N]);
  pf(a.J * a.N, 16384, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) thr[k] = sigma_threshold(a.opacities[k]);
  });
  using Sorter = DepthSorter<T>;
  using Item = typename Sorter::Item;
  pf(a.I, images_grain(a), [&](int64_t begin, int64_t end) {
    std::unique_ptr<Item[]> items(new Item[2 * a.N]);
    std::unique_ptr<TileRect[]> by_index(new TileRect[a.N]);  // rectangle of Gaussian n
    for (int64_t i = begin; i < end; ++i) {
      int64_t* cnt = counts + i * tiles;
      std::fill(cnt, cnt + tiles, int64_t(0));
      const double* L = thr.get() + (i / (a.I / a.J)) * a.N;
      const T* m = a.means2d + i * a.N * 2;
      const T* q = a.conics + i * a.N * 3;
      const T* dep = a.depths + i * a.N;
      const int32_t* rad = a.radii + i * a.N;
      int64_t nv = 0;
      for (int64_t n = 0; n < a.N; ++n) {
        TileRect& r = by_index[n];
        if (rad[n] <= 0 ||
            !tile_rect(m[n * 2 + 0], m[n * 2 + 1], q[n * 3 + 0], q[n * 3 + 1], q[n * 3 + 2], L[n], a.width, a.height,
                       a.tile_size, shift, r))
          continue;
        items[nv++] = Sorter::make(dep[n], n);
        for (int64_t y = r.y0; y < r.y1; ++y)
          for (int64_t x = r.x0; x < r.x1; ++x) cnt[y * tx + x] += 1;
      }
      const Item* sorted = sort_blend_order<T>(items.get(), items.get() + a.N, nv);
      int32_t* ids = s.ids.get() + i * a.N;
      TileRect* rects = s.rects.get() + i * a.N;
      for (int64_t k = 0; k < nv; ++k) {
        const int32_t n = Sorter::index(sorted[k]);
        ids[k] = n;
        rects[k] = by_index[n];
      }
      s.visible[i] = nv;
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
// [offsets[t], offsets[t + 1]) lists its Gaussians by increasing depth, ties by index. s: from
// intersect_count with the same a.
template <typename T, typename ParallelFor>
void intersect_fill(const IntersectArgs<T>& a, const int64_t* offsets, const IntersectScratch& s, int32_t* flat_ids,
                    ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = tx * a.tiles_y();
  pf(a.I, images_grain(a), [&](int64_t begin, int64_t end) {
    std::unique_ptr<int64_t[]> cursor(new int64_t[tiles]);
    for (int64_t i = begin; i < end; ++i) {
      std::copy(offsets + i * tiles, offsets + (i + 1) * tiles, cursor.get());
      const int32_t* ids = s.ids.get() + i * a.N;
      const TileRect* rects = s.rects.get() + i * a.N;
      for (int64_t k = 0; k < s.visible[i]; ++k) {
        const TileRect r = rects[k];
        for (int64_t y = r.y0; y < r.y1; ++y)
          for (int64_t x = r.x0; x < r.x1; ++x) flat_ids[cursor[y * tx + x]++] = ids[k];
      }
    }
  });
}

}  // namespace cpu
}  // namespace geal_splat
