// One tile's Gaussians gathered into contiguous arrays (structure of arrays) in blend order, with
// the pixel box of each inside the tile. Shared by the forward and the backward tile passes, and
// compiled per ISA level (in the level's namespace, after the kernel unit's target pragma): the
// gather and the extents are a sixth of a small-footprint forward.
#pragma once

#include <algorithm>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#include "cpu/intersect_cpu.h"
#include "cpu/intersect_kernels_cpu.h"
#include "cpu/raster_args.h"
#include "cpu/simd_target.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// What the blend reads of one (image, Gaussian) pair, in one record: the 2D mean, conic, opacity and
// depth, the sigma threshold beyond which alpha < 1/255 for sure, and the image pixels whose centres
// lie within that region (the binning's conservative extent): [px0, px1] x [py0, py1], inclusive,
// clamped to [-1, width] x [-1, height] (pixel_span), px0 > px1 when empty, culled (opacity < 1/255)
// or the conic is not positive definite. The tile gather visits Gaussians in depth order, random in
// memory: from one 64-byte record it reads one cache line per entry, where the separate input
// arrays cost one each (and the extents' log, square roots and roundings would cost more per tile
// entry than blending a small Gaussian).
template <typename T>
struct alignas(64) GaussianRecord {
  T mx, my, qa, qb, qc, op, z, thr;
  int32_t px0, px1, py0, py1;
};
static_assert(sizeof(GaussianRecord<float>) == 64);

// The records of every (image, Gaussian) pair of one call, computed once: a Gaussian sits in
// several tiles.
template <typename T>
struct GaussianExtents {
  std::unique_ptr<GaussianRecord<T>[]> rec;  // [I * N]

  template <typename ParallelFor>
  void compute(const RasterArgs<T>& a, ParallelFor&& pf) {
    const int64_t total = a.I * a.N;
    rec.reset(new GaussianRecord<T>[std::max<int64_t>(total, 1)]);  // default-initialised: no zeroing
    // Inline below kIntersectSerialPairs (image, Gaussian) pairs (a log and a square root each).
    const int64_t grain =
        total < kIntersectSerialPairs ? std::max<int64_t>(a.I, 1) : std::max<int64_t>(1, 8192 / std::max<int64_t>(a.N, 1));
    pf(a.I, grain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) image_records(a, i);
    });
  }

 private:
  // The records of image i. The copies and the sigma threshold go one Gaussian at a time; with AVX
  // the extents (two divisions, two square roots and four roundings in double each, serial in the
  // scalar loop) run on kRectLanes lanes of the binning's rect_lanes, with the binning's own
  // conic_extents (so the same extents as the tile rectangles).
  void image_records(const RasterArgs<T>& a, int64_t i) {
    const T* op = a.opacities + a.opacity_row(i) * a.N;
    const T* dep = a.has_depth() ? a.depths + i * a.N : nullptr;
    GaussianRecord<T>* out = rec.get() + i * a.N;
    const T* m2 = a.means2d + i * a.N * 2;
    const T* q = a.conics + i * a.N * 3;
#if GEAL_SPLAT_ISA_LEVEL >= 2
    // Each record is written once, whole (the records are fresh memory: a second pass over them
    // cost as much as the extents).
    using namespace rect_lanes;
    constexpr int W = kRectLanes;
    alignas(64) double mx[W], my[W], qa[W], qb[W], qc[W], L[W], eps[W];
    for (int64_t n0 = 0; n0 < a.N; n0 += W) {
      const int w = int(std::min<int64_t>(W, a.N - n0));
      for (int j = 0; j < W; ++j) {
        const int64_t n = n0 + std::min(j, w - 1);  // the tail repeats the last Gaussian
        mx[j] = m2[n * 2 + 0]; my[j] = m2[n * 2 + 1];
        qa[j] = q[n * 3 + 0]; qb[j] = q[n * 3 + 1]; qc[j] = q[n * 3 + 2];
      }
      // The binning's polynomial log instead of a libm call per Gaussian (a third of the records'
      // time with 20,000 Gaussians). It is within 1e-11 (relative) of sigma_threshold, whose 1e-4
      // margin lies outside alpha >= 1/255: a pixel the two disagree on is never blended, so the
      // skip test (sa <= thr) and the box decide nothing differently. Lanes past w are not written.
      sigma_threshold_bounds(op + n0, w, L, eps);
      const V l = load(L), qav = load(qa), qcv = load(qc), qbv = load(qb);
      const auto [det, rx, ry] = conic_extents(l, qav, qbv, qcv);
      constexpr double kMax = std::numeric_limits<double>::max();
      const M ok = (l >= 0.0) & (det > 0.0) & (qav > 0.0) & (rx <= kMax) & (ry <= kMax);
      const V mxv = load(mx), myv = load(my);
      const V jx0 = rect_lanes::ceil(mxv - rx - 0.5), jx1 = rect_lanes::floor(mxv + rx - 0.5);
      const V jy0 = rect_lanes::ceil(myv - ry - 0.5), jy1 = rect_lanes::floor(myv + ry - 0.5);
      const M live = ok & (jx0 <= jx1) & (jy0 <= jy1);  // NaN compares false: empty
      const V zero = {}, lo = zero - 1.0, wx = zero + double(a.width), hy = zero + double(a.height);
      auto clamp = [&](V v, V hi) { return v >= lo ? (v <= hi ? v : hi) : lo; };  // NaN -> lo
      const I px0 = __builtin_convertvector(clamp(jx0, wx), I), px1 = __builtin_convertvector(clamp(jx1, wx), I);
      const I py0 = __builtin_convertvector(clamp(jy0, hy), I), py1 = __builtin_convertvector(clamp(jy1, hy), I);
      for (int j = 0; j < w; ++j) {
        const int64_t n = n0 + j;
        const bool hit = live[j] != 0;
        out[n] = GaussianRecord<T>{T(mx[j]), T(my[j]), T(qa[j]), T(qb[j]), T(qc[j]), op[n], dep ? dep[n] : T(0), T(L[j]),
                                   hit ? px0[j] : 1, hit ? px1[j] : 0, hit ? py0[j] : 1, hit ? py1[j] : 0};
      }
    }
#else
    for (int64_t n = 0; n < a.N; ++n) {
      GaussianRecord<T>& r = out[n];
      r.mx = m2[n * 2 + 0];
      r.my = m2[n * 2 + 1];
      r.qa = q[n * 3 + 0];
      r.qb = q[n * 3 + 1];
      r.qc = q[n * 3 + 2];
      r.op = op[n];
      r.z = dep ? dep[n] : T(0);
      const double L = sigma_threshold(r.op);
      r.thr = T(L);
      r.px0 = r.py0 = 1;
      r.px1 = r.py1 = 0;
      double rx, ry;
      if (conic_extent(r.qa, r.qb, r.qc, L, rx, ry)) {
        pixel_span(r.mx, rx, a.width, r.px0, r.px1);
        pixel_span(r.my, ry, a.height, r.py0, r.py1);
      }
    }
#endif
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

  // Entries [begin, end) of flat_ids, all in `image`, from the call's records. Without them (a
  // backward reading the forward's hit log needs no blend), from the input arrays, and thr and the
  // boxes are left unset.
  void gather(const RasterArgs<T>& a, const GaussianExtents<T>* ext, int64_t image, int64_t begin, int64_t end,
              int64_t tx0, int64_t ty0, int64_t tw, int64_t th) {
    size = end - begin;
    for (auto* v : {&mx, &my, &qa, &qb, &qc, &op, &thr, &z}) v->resize(size);
    for (auto* v : {&id, &bx0, &bx1, &by0, &by1}) v->resize(size);
    col.resize(size);
    const T* colors = a.D > 0 ? a.colors + a.color_row(image) * a.N * a.D : nullptr;
    const int32_t* ids = a.flat_ids + begin;
    if (!ext) {
      const T* opac = a.opacities + a.opacity_row(image) * a.N;
      const T* dep = a.has_depth() ? a.depths + image * a.N : nullptr;
      for (int64_t k = 0; k < size; ++k) {
        const int64_t n = ids[k];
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
      }
      return;
    }
    const GaussianRecord<T>* rec = ext->rec.get() + image * a.N;
    const int32_t x_lo = int32_t(tx0), x_hi = int32_t(tx0 + tw - 1), y_lo = int32_t(ty0), y_hi = int32_t(ty0 + th - 1);
    constexpr int64_t kAhead = 8;  // records requested this many entries ahead: each is a likely cache miss
    for (int64_t k = 0; k < size; ++k) {
      if (k + kAhead < size) __builtin_prefetch(rec + ids[k + kAhead]);
      const int64_t n = ids[k];
      const GaussianRecord<T>& r = rec[n];
      id[k] = int32_t(n);
      mx[k] = r.mx;
      my[k] = r.my;
      qa[k] = r.qa;
      qb[k] = r.qb;
      qc[k] = r.qc;
      op[k] = r.op;
      z[k] = r.z;
      thr[k] = r.thr;
      col[k] = colors ? colors + n * a.D : nullptr;
      // pixel_range's clip of the extent to the tile, in integers.
      const int32_t x0 = std::max(r.px0, x_lo), x1 = std::min(r.px1, x_hi);
      const int32_t y0 = std::max(r.py0, y_lo), y1 = std::min(r.py1, y_hi);
      const bool hit = x0 <= x1 && y0 <= y1;
      bx0[k] = hit ? x0 - x_lo : 1;
      bx1[k] = hit ? x1 - x_lo : 0;
      by0[k] = hit ? y0 - y_lo : 1;
      by1[k] = hit ? y1 - y_lo : 0;
    }
  }
};

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
