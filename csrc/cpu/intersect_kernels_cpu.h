// The two passes of the tile intersection (binning; see intersect_cpu.h for the shared types), compiled
// once per ISA level like the compositing kernels: each kernel unit includes this after its target
// pragma, and the op driver calls the pass of the level in use through the kernel table
// (raster_kernels.h). The tile rectangles and the bracketed sigma thresholds are vectorised in
// doubles with AVX (4 lanes, x86-64-v3) and AVX-512 (8 lanes, x86-64-v4), scalar below; the depth sort
// is a radix sort on every level. Torch-free.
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
#include "cpu/intersect_cpu.h"
#include "cpu/simd_target.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

#if GEAL_SPLAT_ISA_LEVEL >= 2
// Gaussians per vector in tile_rects: the double lanes of one AVX-512 / AVX register. Square root,
// rounding and fused multiply-add come from intrinsics: GCC keeps std::sqrt scalar (math errno: a
// call for negative arguments), and vector-extension types have no rounding or fma operators.
#if GEAL_SPLAT_ISA_LEVEL == 3
constexpr int kRectLanes = 8;
#else
constexpr int kRectLanes = 4;
#endif
namespace rect_lanes {
typedef double V __attribute__((vector_size(kRectLanes * 8)));
typedef int64_t M __attribute__((vector_size(kRectLanes * 8)));  // comparison results: -1 true, 0 false
typedef int32_t I __attribute__((vector_size(kRectLanes * 4)));
#if GEAL_SPLAT_ISA_LEVEL == 3
using Native = __m512d;
// The masked forms with every lane set: the unmasked ones pass an undefined vector that trips GCC
// 12's -Wmaybe-uninitialized.
inline Native sqrt_(Native x) { return _mm512_mask_sqrt_pd(x, 0xff, x); }
constexpr int kCeil = _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC, kFloor = _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC;
inline Native ceil_(Native x) { return _mm512_mask_roundscale_pd(x, 0xff, x, kCeil); }
inline Native floor_(Native x) { return _mm512_mask_roundscale_pd(x, 0xff, x, kFloor); }
inline Native fmadd_(Native a, Native b, Native c) { return _mm512_fmadd_pd(a, b, c); }
inline Native fmsub_(Native a, Native b, Native c) { return _mm512_fmsub_pd(a, b, c); }
#else
using Native = __m256d;
inline Native sqrt_(Native x) { return _mm256_sqrt_pd(x); }
inline Native ceil_(Native x) { return _mm256_round_pd(x, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC); }
inline Native floor_(Native x) { return _mm256_round_pd(x, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC); }
inline Native fmadd_(Native a, Native b, Native c) { return _mm256_fmadd_pd(a, b, c); }
inline Native fmsub_(Native a, Native b, Native c) { return _mm256_fmsub_pd(a, b, c); }
#endif
inline Native native(V x) {
  Native n;
  std::memcpy(&n, &x, sizeof(n));
  return n;
}
inline V lanes(Native n) {
  V x;
  std::memcpy(&x, &n, sizeof(n));
  return x;
}
inline V sqrt(V x) { return lanes(sqrt_(native(x))); }
inline V ceil(V x) { return lanes(ceil_(native(x))); }
inline V floor(V x) { return lanes(floor_(native(x))); }
// a * b + c and a * b - c, rounded once (both levels have FMA, and GCC contracts the scalar
// expressions there too).
inline V fmadd(V a, V b, V c) { return lanes(fmadd_(native(a), native(b), native(c))); }
inline V fmsub(V a, V b, V c) { return lanes(fmsub_(native(a), native(b), native(c))); }
// conic_extent's determinant and half extents on lanes, in the form the binning's bits follow
// (tile_rects): det = fma(qa, qc, -qb qb), r = fma(sqrt(2 L (q / det)), 1 + 1e-6, 1e-3). Also the
// rasterizer's per-Gaussian records (tile_list.h), so both take the same extents.
struct ConicExtents {
  V det, rx, ry;
};
inline ConicExtents conic_extents(V l, V a, V b, V c) {
  const V det = fmsub(a, c, b * b);
  return {det, fmadd(sqrt(2.0 * l * (c / det)), V{} + (1.0 + 1e-6), V{} + 1e-3),
          fmadd(sqrt(2.0 * l * (a / det)), V{} + (1.0 + 1e-6), V{} + 1e-3)};
}
inline V load(const double* p) {
  V v;
  std::memcpy(&v, p, sizeof(V));
  return v;
}
inline M load(const int64_t* p) {
  M v;
  std::memcpy(&v, p, sizeof(M));
  return v;
}
inline void store(int32_t* p, I v) { std::memcpy(p, &v, sizeof(I)); }
// pixel_range on lanes for an extent known to lie in [rl, rh]: j0 = ceil(m - r - 0.5) and
// j1 = floor(m + r - 0.5) from the ends that bound them (j0 decreases and j1 increases with r),
// decided where both ends agree. With rl = rh, pixel_range's own values.
struct PixelRange {
  V j0, j1;
  M decided;
};
inline PixelRange pixel_range(V m, V rh, V rl) {
  const V j0 = ceil(m - rh - 0.5), j1 = floor(m + rl - 0.5);
  const M same = (j0 == ceil(m - rl - 0.5)) & (j1 == floor(m + rh - 0.5));
  return {j0, j1, same};
}
// ok &= the range meets [0, hi] (pixel_range's test).
inline void restrict_to(const PixelRange& p, double hi, M& ok) {
  ok &= (p.j1 >= 0.0) & (p.j0 <= hi) & ~(p.j0 > p.j1);
}
inline bool any_false(M m) {
  for (int j = 0; j < kRectLanes; ++j)
    if (!m[j]) return true;
  return false;
}
// Tiles [t0, t1) of the clipped pixel range: floor(p / tile_size), exact in double for pixel
// indices below 2^53 / tile_size (p * (1 / tile_size) is the same for a power of two).
inline void tile_range(PixelRange p, double hi, M ok, bool pow2, double tile, I& t0, I& t1) {
  const V zero = {};
  // std::max(j0, 0.0) and std::min(j1, hi), as selects.
  const V p0 = ok ? (p.j0 < 0.0 ? zero : p.j0) : zero, p1 = ok ? (hi < p.j1 ? zero + hi : p.j1) : zero;
  const V q0 = pow2 ? p0 * (1.0 / tile) : p0 / tile, q1 = pow2 ? p1 * (1.0 / tile) : p1 / tile;
  t0 = __builtin_convertvector(floor(q0), I);
  t1 = __builtin_convertvector(floor(q1), I) + (__builtin_convertvector(ok, I) & 1);
}
}  // namespace rect_lanes
#else
constexpr int kRectLanes = 1;  // no AVX: tile_rect one Gaussian at a time
#endif

// Sigma thresholds of opacities o[0, n) for tile_rects: L[k] within a relative eps[k] of
// sigma_threshold(o[k]) (exactly -1, eps 0, where o < 1/255). With AVX the log is a polynomial on
// lanes instead of a libm call per opacity (that call cost as much as the rest of the binning of a
// 2048-Gaussian view), and tile_rects falls back to sigma_threshold only for a Gaussian whose tile
// rectangle the bracket leaves undecided. log x = e ln 2 + 2 atanh(s) with x = 2^e m, m in
// [sqrt(1/2), sqrt(2)), s = (m - 1) / (m + 1), the series to s^13: truncation below
// 2 s^15 / 15 / (1 - s^2) < 5e-13 for |s| < 0.1716, rounding below 3e-13 for |e| <= 1000; the
// bracket assumes 1e-11 (x >= 2^1000: eps = inf, always the fallback). Without AVX: the exact L.
template <typename T>
void sigma_threshold_bounds(const T* o, int64_t n, double* L, double* eps) {
#if GEAL_SPLAT_ISA_LEVEL >= 2
  using namespace rect_lanes;
  constexpr int W = kRectLanes;
  constexpr double kLogError = 1e-11;
  typedef T VT __attribute__((vector_size(W * sizeof(T))));
  const auto lanes = [](const T* in, double* Lout, double* eout) {
    VT ot;
    std::memcpy(&ot, in, sizeof(ot));
    const V ov = __builtin_convertvector(ot, V);
    const M culled = ~(ov >= kAlphaMin);  // !(o >= 1/255), as sigma_threshold
    // x = o / (1/255) to within an ulp, which the bracket absorbs.
    const V x = culled ? V{} + 1.0 : ov * 255.0;
    M bits;
    std::memcpy(&bits, &x, sizeof(bits));
    const M mant = (bits & ((int64_t(1) << 52) - 1)) | (int64_t(1023) << 52);  // m in [1, 2)
    V m;
    std::memcpy(&m, &mant, sizeof(m));
    const M high = m > 1.4142135623730951;  // -1 where true
    m = high ? m * 0.5 : m;
    const V e = __builtin_convertvector(((bits >> 52) & 0x7ff) - 1023 - high, V);
    const V s = (m - 1.0) / (m + 1.0), z = s * s, z2 = z * z, z4 = z2 * z2;
    // 2 atanh(s) = s (2 + 2/3 z + ... + 2/13 z^6), in pairs (Estrin) for a shorter dependency chain.
    const V p01 = 2.0 + z * (2.0 / 3), p23 = 2.0 / 5 + z * (2.0 / 7), p45 = 2.0 / 9 + z * (2.0 / 11);
    const V poly = s * ((p01 + z2 * p23) + z4 * (p45 + z2 * (2.0 / 13)));
    const V lg = e * 0.6931471805599453 + poly;
    const V Lv = culled ? V{} - 1.0 : lg * (1.0 + 1e-4) + 1e-4;
    // |L - sigma_threshold| <= (1 + 1e-4) (kLogError + an ulp of libm's log) + 2 roundings of L,
    // relative to L >= 1e-4.
    const V err = (e <= 1000.0) ? (1.0 + 1e-4) * (kLogError + 1e-15 * lg) * 1e4 + 1e-15
                                : V{} + std::numeric_limits<double>::infinity();
    const V ev = culled ? V{} : err;
    std::memcpy(Lout, &Lv, sizeof(Lv));
    std::memcpy(eout, &ev, sizeof(ev));
  };
  int64_t k = 0;
  for (; k + W <= n; k += W) lanes(o + k, L + k, eps + k);
  if (k < n) {  // the tail, padded with 0 (culled)
    T in[W] = {};
    double lo[W], eo[W];
    std::copy(o + k, o + n, in);
    lanes(in, lo, eo);
    std::copy(lo, lo + (n - k), L + k);
    std::copy(eo, eo + (n - k), eps + k);
  }
#else
  for (int64_t k = 0; k < n; ++k) {
    L[k] = sigma_threshold(o[k]);
    eps[k] = 0;
  }
#endif
}

// Tile rectangles of one image's Gaussians [0, n), as columns x0, x1, y0, y1 (each with room for
// n rounded up to kRectLanes): Gaussian k's rectangle, or the empty one at tile 0 (all four 0)
// when it touches no tile or radii[k] <= 0; so x1[k] > x0[k] exactly when it is listed. L, eps:
// from sigma_threshold_bounds on the image's opacity row `opacities`; or eps = nullptr and L from
// sigma_threshold.
// With AVX / AVX-512: tile_rect's operations on kRectLanes Gaussians at once, with the roundings
// spelled out. Where the target has FMA, GCC fuses a product into an add in conic_extent, and which
// product of det = qa qc - qb qb it fuses depends on the surrounding code (the old scalar binning,
// as GCC 12 -O3 -march=native compiled it, fused qa qc; the rasterizer's GaussianExtents<double>
// fuses qb qb). The lanes name the form that the binning had, so its output keeps the same bits:
// det = fma(qa, qc, -qb qb), r = fma(sqrt(2 L (qc / det)), 1 + 1e-6, 1e-3). For float inputs both
// products are exact in double, so every form of det agrees. ctest checks the lanes against these
// formulas on means a few ulps from pixel-centre boundaries.
// With eps: the extents come from the approximate L, widened to r (1 -+ eta) with eta =
// eps (1/2 + eps) + 4e-15, which holds the r of the exact L (the relative error about halves
// through the square root; the rest covers the roundings of 2 L q, sqrt and the fma). Every step
// from r to the pixel range is monotone, so where both ends give the same pixel range, so does the
// exact r; otherwise (a fraction of about 2 eta r of the Gaussians per range end, none in the GEAL
// scenes) the lanes are recomputed with the exact L.
template <typename T>
void tile_rects(const T* means2d, const T* conics, const T* opacities, const double* L, const double* eps,
                const int32_t* radii, int64_t n, int64_t width, int64_t height, int64_t tile_size, int32_t* x0,
                int32_t* x1, int32_t* y0, int32_t* y1) {
#if GEAL_SPLAT_ISA_LEVEL >= 2
  using namespace rect_lanes;
  constexpr int W = kRectLanes;
  constexpr int64_t kBlock = 256;
  const double hx = double(width - 1), hy = double(height - 1), tile = double(tile_size);
  const bool pow2 = tile_shift_of(tile_size) >= 0;
  // One block of inputs as columns of doubles (a loop GCC vectorises), so that the vector loop
  // loads whole lanes; lanes past n are padding with radii 0.
  alignas(64) double mx[kBlock], my[kBlock], qa[kBlock], qb[kBlock], qc[kBlock], Lb[kBlock], eb[kBlock];
  alignas(64) int64_t vis[kBlock];
  // Pixel ranges and tiles of lanes k .. k + W of the block from thresholds l, the extents widened
  // by eta (0: exactly tile_rect); false where the bracket leaves a listed lane's range undecided.
  const auto lanes_rect = [&](int64_t k, V l, V eta, I& tx0, I& tx1, I& ty0, I& ty1) {
    const V a = load(qa + k), b = load(qb + k), c = load(qc + k);
    const auto [det, rx, ry] = conic_extents(l, a, b, c);
    const V rxl = rx * (1.0 - eta), rxh = rx * (1.0 + eta), ryl = ry * (1.0 - eta), ryh = ry * (1.0 + eta);
    constexpr double kMax = std::numeric_limits<double>::max();  // |r| <= max: std::isfinite
    const M base = load(vis + k) & (l >= 0.0) & (det > 0.0) & (a > 0.0);
    const M finite = (rxh <= kMax) & (rxl >= -kMax) & (ryh <= kMax) & (ryl >= -kMax);
    const V m_x = load(mx + k), m_y = load(my + k);
    const PixelRange px = rect_lanes::pixel_range(m_x, rxh, rxl), py = rect_lanes::pixel_range(m_y, ryh, ryl);
    M ok = base & finite;
    rect_lanes::restrict_to(px, hx, ok);
    rect_lanes::restrict_to(py, hy, ok);
    tile_range(px, hx, ok, pow2, tile, tx0, tx1);
    tile_range(py, hy, ok, pow2, tile, ty0, ty1);
    const M decided = ~base | (finite & px.decided & py.decided);
    return !any_false(decided);
  };
  for (int64_t k0 = 0; k0 < n; k0 += kBlock) {
    const int64_t b = std::min(kBlock, n - k0), bw = (b + W - 1) / W * W;
    const T* m = means2d + k0 * 2;
    const T* q = conics + k0 * 3;
    for (int64_t k = 0; k < b; ++k) {
      mx[k] = m[k * 2 + 0]; my[k] = m[k * 2 + 1];
      qa[k] = q[k * 3 + 0]; qb[k] = q[k * 3 + 1]; qc[k] = q[k * 3 + 2];
      Lb[k] = L[k0 + k];
      eb[k] = eps ? eps[k0 + k] : 0.0;
      vis[k] = radii[k0 + k] > 0 ? -1 : 0;
    }
    for (int64_t k = b; k < bw; ++k) mx[k] = my[k] = qa[k] = qb[k] = qc[k] = Lb[k] = eb[k] = vis[k] = 0;
    for (int64_t k = 0; k < bw; k += W) {
      I tx0, tx1, ty0, ty1;
      const V e = load(eb + k);
      if (!eps) {
        lanes_rect(k, load(Lb + k), V{}, tx0, tx1, ty0, ty1);
      } else if (!lanes_rect(k, load(Lb + k), e * (0.5 + e) + 4e-15, tx0, tx1, ty0, ty1)) {
        alignas(64) double exact[W];
        for (int j = 0; j < W; ++j) exact[j] = k0 + k + j < n ? sigma_threshold(opacities[k0 + k + j]) : 0.0;
        lanes_rect(k, load(exact), V{}, tx0, tx1, ty0, ty1);
      }
      store(x0 + k0 + k, tx0);
      store(x1 + k0 + k, tx1);
      store(y0 + k0 + k, ty0);
      store(y1 + k0 + k, ty1);
    }
  }
#else
  // No FMA without AVX, so no contraction either: tile_rect's bits. L is exact here.
  (void)opacities;
  (void)eps;
  const int shift = tile_shift_of(tile_size);
  for (int64_t k = 0; k < n; ++k) {
    TileRect r;
    if (radii[k] > 0 && tile_rect(means2d[k * 2 + 0], means2d[k * 2 + 1], conics[k * 3 + 0], conics[k * 3 + 1],
                                  conics[k * 3 + 2], L[k], width, height, tile_size, shift, r)) {
      x0[k] = r.x0; x1[k] = r.x1; y0[k] = r.y0; y1[k] = r.y1;
    } else {
      x0[k] = x1[k] = y0[k] = y1[k] = 0;
    }
  }
#endif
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

// Stable LSD radix sort of n items by key(item) - lo (lo: the smallest key) in digits of 8 bits,
// or 11 for large n where the passes cost more than the histograms, least significant first and
// only as many as the range of the keys needs: the depths of one scene span a small part of the
// float keys (24 bits of 32 for depths in [1, 5)). A digit that all items share is skipped (the
// pass would move nothing). Returns a or tmp, whichever holds the result.
template <typename Item, typename Key>
Item* radix_sort(Item* a, Item* tmp, int64_t n, Key key) {
  if (n < 2) return a;
  uint64_t lo = key(a[0]), hi = lo;
  for (int64_t k = 1; k < n; ++k) {
    lo = std::min<uint64_t>(lo, key(a[k]));
    hi = std::max<uint64_t>(hi, key(a[k]));
  }
  if (hi == lo) return a;  // one depth: already in index order
  const int bits = n > 65536 ? 11 : 8, passes = (64 - __builtin_clzll(hi - lo) + bits - 1) / bits;
  const int64_t buckets = int64_t(1) << bits;
  const uint64_t mask = uint64_t(buckets - 1);
  std::vector<uint32_t> hist(passes * buckets, 0);  // n < 2^32 (the driver allows < 2^31 Gaussians)
  for (int64_t k = 0; k < n; ++k) {
    const uint64_t v = key(a[k]) - lo;
    for (int p = 0; p < passes; ++p) ++hist[p * buckets + ((v >> (p * bits)) & mask)];
  }
  Item *src = a, *dst = tmp;
  for (int p = 0; p < passes; ++p) {
    uint32_t* h = hist.data() + p * buckets;
    const int shift = p * bits;
    if (h[((key(src[0]) - lo) >> shift) & mask] == uint32_t(n)) continue;
    uint32_t acc = 0;
    for (int64_t b = 0; b < buckets; ++b) {
      const uint32_t c = h[b];
      h[b] = acc;
      acc += c;
    }
    for (int64_t k = 0; k < n; ++k) dst[h[((key(src[k]) - lo) >> shift) & mask]++] = src[k];
    std::swap(src, dst);
  }
  return src;
}

// Sorter of one image's visible Gaussians into blend order: increasing depth, ties by increasing
// index (what a stable sort by depth of increasing indices gives). Items are pushed in increasing
// index order. Float: one uint64 per item, the depth key above the index, so that one integer
// compare orders (depth, index) and the radix sort runs over the key bits only.
template <typename T>
struct DepthSorter;

template <>
struct DepthSorter<float> {
  using Item = uint64_t;
  static Item make(float depth, int64_t n) { return (uint64_t(order_key(depth)) << 32) | uint64_t(n); }
  static int32_t index(Item v) { return int32_t(uint32_t(v)); }
  static bool less(Item l, Item r) { return l < r; }
  static Item* sort_large(Item* a, Item* tmp, int64_t n) {
    return radix_sort(a, tmp, n, [](Item v) { return v >> 32; });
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
    return radix_sort(a, tmp, n, [](const Item& v) { return v.key; });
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

// Pass 1: counts[i * tiles + t] = number of Gaussians touching tile t of image i; fills s for
// intersect_fill.
template <typename T, typename ParallelFor>
void intersect_count(const IntersectArgs<T>& a, int64_t* counts, IntersectScratch& s, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = tx * a.tiles_y();
  s.ids.reset(new int32_t[a.I * a.N]);
  s.rects.reset(new TileRect[a.I * a.N]);
  s.visible.assign(a.I, 0);
  // Sigma thresholds [J, N], shared by the I / J images that read a row: bracketed (no libm log,
  // but more work per image in tile_rects) for one or two images a row, else exact.
  const bool bracket = a.I / a.J <= 2;
  std::unique_ptr<double[]> thr(new double[(bracket ? 2 : 1) * a.J * a.N]);
  double* thr_eps = bracket ? thr.get() + a.J * a.N : nullptr;
  const int64_t rows = a.J * a.N;
  pf(rows, rows < kThresholdSerialRows ? rows : 16384, [&](int64_t begin, int64_t end) {
    if (bracket) {
      sigma_threshold_bounds(a.opacities + begin, end - begin, thr.get() + begin, thr_eps + begin);
    } else {
      for (int64_t k = begin; k < end; ++k) thr[k] = sigma_threshold(a.opacities[k]);
    }
  });
  using Sorter = DepthSorter<T>;
  using Item = typename Sorter::Item;
  const int64_t gx = tx + 1, grid = gx * (a.tiles_y() + 1);
  pf(a.I, images_grain(a), [&](int64_t begin, int64_t end) {
    std::unique_ptr<Item[]> items(new Item[2 * a.N]);
    // Columns x0, x1, y0, y1 of Gaussian n's tile rectangle (tile_rects).
    const int64_t cols = (a.N + kRectLanes - 1) / kRectLanes * kRectLanes;
    std::unique_ptr<int32_t[]> rc(new int32_t[4 * cols]);
    int32_t *rx0 = rc.get(), *rx1 = rx0 + cols, *ry0 = rx1 + cols, *ry1 = ry0 + cols;
    // Tile counts as a 2D difference array [tiles_y + 1, tiles_x + 1] (+1 at two corners of a
    // rectangle, -1 at the other two, then prefix sums): four updates per Gaussian and no loop over
    // its tiles, whose 1 or 2 x 1 or 2 shapes mispredict.
    std::unique_ptr<int64_t[]> diff(new int64_t[grid]);
    for (int64_t i = begin; i < end; ++i) {
      const int64_t row = (i / (a.I / a.J)) * a.N;
      tile_rects(a.means2d + i * a.N * 2, a.conics + i * a.N * 3, a.opacities + row, thr.get() + row,
                 thr_eps ? thr_eps + row : nullptr, a.radii + i * a.N, a.N, a.width, a.height, a.tile_size, rx0, rx1,
                 ry0, ry1);
      const T* dep = a.depths + i * a.N;
      std::fill(diff.get(), diff.get() + grid, int64_t(0));
      int64_t nv = 0;
      for (int64_t n = 0; n < a.N; ++n) {
        // Not listed: the empty rectangle at tile 0, whose four updates cancel; items[nv] is
        // overwritten by the next one.
        diff[ry0[n] * gx + rx0[n]] += 1;
        diff[ry0[n] * gx + rx1[n]] -= 1;
        diff[ry1[n] * gx + rx0[n]] -= 1;
        diff[ry1[n] * gx + rx1[n]] += 1;
        items[nv] = Sorter::make(dep[n], n);
        nv += rx1[n] > rx0[n];
      }
      int64_t* cnt = counts + i * tiles;
      for (int64_t y = 0; y < a.tiles_y(); ++y) {
        int64_t run = 0;  // prefix sum along the row, then down the columns
        for (int64_t x = 0; x < tx; ++x) {
          run += diff[y * gx + x];
          cnt[y * tx + x] = run + (y > 0 ? cnt[(y - 1) * tx + x] : 0);
        }
      }
      const Item* sorted = sort_blend_order<T>(items.get(), items.get() + a.N, nv);
      int32_t* ids = s.ids.get() + i * a.N;
      TileRect* rects = s.rects.get() + i * a.N;
      for (int64_t k = 0; k < nv; ++k) {
        const int32_t n = Sorter::index(sorted[k]);
        ids[k] = n;
        rects[k] = {rx0[n], rx1[n], ry0[n], ry1[n]};
      }
      s.visible[i] = nv;
    }
  });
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
    // Entries (tile, Gaussian) of a block of Gaussians in blend order, expanded before they are
    // written out: most rectangles are 1 or 2 tiles by 1 or 2, in a random mix that a loop over
    // the tiles of each mispredicts, so those write all four corners of a 2 x 2 block with the
    // end of the list advanced only past the ones inside the rectangle.
    constexpr int64_t kBlock = 512;
    std::unique_ptr<int32_t[]> et(new int32_t[4 * kBlock]), eid(new int32_t[4 * kBlock]);
    for (int64_t i = begin; i < end; ++i) {
      std::copy(offsets + i * tiles, offsets + (i + 1) * tiles, cursor.get());
      const int32_t* ids = s.ids.get() + i * a.N;
      const TileRect* rects = s.rects.get() + i * a.N;
      for (int64_t k0 = 0; k0 < s.visible[i]; k0 += kBlock) {
        const int64_t k1 = std::min(s.visible[i], k0 + kBlock);
        int64_t e = 0;
        for (int64_t k = k0; k < k1; ++k) {
          const TileRect r = rects[k];
          const int32_t id = ids[k], w = r.x1 - r.x0, h = r.y1 - r.y0, t = r.y0 * int32_t(tx) + r.x0;
          if (w > 2 || h > 2) {  // after the entries before it (each tile lists in blend order)
            for (int64_t j = 0; j < e; ++j) flat_ids[cursor[et[j]]++] = eid[j];
            e = 0;
            for (int64_t y = r.y0; y < r.y1; ++y)
              for (int64_t x = r.x0; x < r.x1; ++x) flat_ids[cursor[y * tx + x]++] = id;
            continue;
          }
          const int32_t bx = w == 2, by = h == 2;
          et[e] = t;
          eid[e] = id;
          e += 1;
          et[e] = t + 1;
          eid[e] = id;
          e += bx;
          et[e] = t + int32_t(tx);
          eid[e] = id;
          e += by;
          et[e] = t + int32_t(tx) + 1;
          eid[e] = id;
          e += bx & by;
        }
        for (int64_t j = 0; j < e; ++j) flat_ids[cursor[et[j]]++] = eid[j];
      }
    }
  });
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
