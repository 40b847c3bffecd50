// The blend-order traversal of one tile, shared by the forward and the backward passes so that the
// backward's replay sees the forward's transmittances bit for bit.
//
// Gaussians are visited front to back; each is evaluated on the rows of its pixel box in SIMD lane
// vectors of one register (16 / 8 / 4 floats with AVX-512 / AVX2 / SSE2, and 8 with AVX-512 for boxes
// under 8 columns; a compile-time width, so a row segment is a few vector instructions: sigma, exp,
// alpha, the skip and stop tests and the transmittance update are branch-free). The pixels it blends
// are compacted into a hit list, which the caller consumes (forward: weights times channels;
// backward: a log to walk back to front).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <type_traits>
#include <vector>

#include "cpu/constants.h"
#include "cpu/fast_exp.h"
#include "cpu/hit_arrays.h"
#include "cpu/lanes.h"
#include "cpu/tile_list.h"

#if defined(__GNUC__) || defined(__clang__)
#define GEAL_SPLAT_NOINLINE __attribute__((noinline))
#else
#define GEAL_SPLAT_NOINLINE
#endif

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// Transmittance of the pixels of a TS x TS tile (row stride TS). The sign is the stop flag: a pixel
// that has stopped holds -T, so its final transmittance is |trans| and a live pixel has trans > 0.
// Lanes outside the image (partial border tiles) start stopped and are never blended.
template <typename T, int TS>
struct TileState {
  alignas(64) T trans[TS * TS];
  int64_t live = 0;  // pixels of the tile that have not stopped

  void reset(int64_t tw, int64_t th) {
    for (int64_t ly = 0; ly < TS; ++ly)
      for (int64_t lx = 0; lx < TS; ++lx) trans[ly * TS + lx] = (lx < tw && ly < th) ? T(1) : T(-1);
    live = tw * th;
  }
  T final_trans(int64_t p) const { return std::abs(trans[p]); }
};

// alpha of a hit from its exp(-sigma): the one clamp (SPEC §2) every consumer of a hit list applies
// (blend_gaussian applies the same rule lane-wise), so forward and backward weights agree bit for bit.
template <typename T>
inline T hit_alpha(T opacity, T gauss) {
  return std::min(T(kAlphaMax), opacity * gauss);
}

// log2(TS): tile-local pixel p = ly * TS + lx has lx = p & (TS - 1) and ly = p >> kTileShift<TS>.
template <int TS>
constexpr int kTileShift = TS == 8 ? 3 : TS == 16 ? 4 : 5;
static_assert((1 << kTileShift<8>) == 8 && (1 << kTileShift<16>) == 16 && (1 << kTileShift<32>) == 32);

// Lanes of one blend row vector: one register of the target, or the whole tile row when that is
// narrower.
template <typename T, int TS>
constexpr int kBlendLanes = TS < int(kSimdBytes / sizeof(T)) ? TS : int(kSimdBytes / sizeof(T));

// Rows of the blend per loop step: two with AVX-512 and AVX2, one with SSE2. With AVX-512's 32
// registers both rows' exps sit side by side; with AVX2's 16 the two-row loop spills 17 loop
// invariants to the stack against 7 for one row (benchmarks/check_stack_traffic.py), and is still
// 4% faster on a small render (benchmarks/compare_builds.py): one row's sigma -> exp -> alpha -> T
// chain is far longer than its instruction count, and two independent rows overlap.
constexpr int kBlendRowsPerStep = GEAL_SPLAT_ISA_LEVEL >= 2 ? 2 : 1;

// Room a hit buffer needs for one blend_gaussian call: TS * TS hits plus the compaction's slack.
template <int TS>
constexpr int64_t kHitCapacity = TS * TS + 64;

// What blend_gaussian does with a row's weights besides compacting its hits: nothing (the backward's
// replay, and a forward that consumes hit lists). Its own sink type per use (see RowAccumulator
// below): `compact` says whether the hits are still compacted, and row(ly, x, w) gets the
// weights w = alpha T of row ly's lanes x .. x + W - 1 (0 where no hit).
struct NoRowSink {
  bool compact = true;
  template <typename V>
  void row(int64_t, int64_t, V) const {}
};

// Adds a row's weighted channels (and depth) to a planar tile accumulator ([D + depth, TS * TS]), a
// few vector FMAs per row instead of one update per hit from the hit list: the forward's row mode
// (without top-K and with few channels, rasterize_forward_cpu.h), and with D = 0 and depth the
// backward replay's expected-depth sums. kD > 0 fixes D at compile time; kD = 0 reads it from `D`.
template <typename T, int TS, int kD>
struct RowAccumulator {
  bool compact;       // hits still wanted (the hit log)
  T* acc;             // [D (+ 1 with depth), TS * TS]
  const T* c;         // the Gaussian's colour row
  T z;                // its depth
  bool depth;
  int64_t D = kD;     // the channel count (only read when kD == 0)
  template <typename V>
  void row(int64_t ly, int64_t x, V w) const {
    using L = Lanes<T, int(sizeof(V) / sizeof(T))>;  // the blend's lanes for this box
    T* base = acc + ly * TS + x;
    const int64_t nd = kD > 0 ? kD : D;
    for (int64_t d = 0; d < nd; ++d) L::store(base + d * TS * TS, L::load(base + d * TS * TS) + w * c[d]);
    if (depth) L::store(base + nd * TS * TS, L::load(base + nd * TS * TS) + w * z);
  }
};

// Blends Gaussian k of the tile list into the tile state; writes its hits (at most TS * TS; the
// buffer needs kHitCapacity<TS>) to `hits` unless rows.compact is false, and returns their number.
// (px0, py0) is the centre of the tile's first pixel. A row of the Gaussian's box is evaluated in
// W-lane vectors covering the box's columns (aligned ones, or one at the box's left edge when it
// fits); lanes outside the box are masked. Hits come grouped by lane vector, then by row (each pixel
// at most once). Kept out of line, one body per lane width and row sink, so that forward and
// backward run the same transmittance arithmetic (ctest checks the bits).
template <typename T, int TS, int W, typename RowSink>
GEAL_SPLAT_NOINLINE int64_t blend_gaussian_lanes(const TileList<T>& g, int64_t k, T px0, T py0, TileState<T, TS>& s,
                                                 const HitArrays<T>& hits, const RowSink& row_sink) {
#if GEAL_SPLAT_ISA_LEVEL == 1
  // SSE2: the hit buffer's pointers, the sink and its flag as local copies, which the row loop keeps
  // in registers (read through the parameters they were reloaded from the stack on every row: 23 ->
  // 19 stack accesses in the RowAccumulator loops, 18 -> 13 in the others, check_stack_traffic.py).
  // On AVX2 and AVX-512 the copies made the loops spill more (10 -> 11, 8 -> 14): not there.
  const HitArrays<T> hit_buf = hits;
  RowSink rows = row_sink;
  const bool compact = rows.compact;
#else
  const HitArrays<T>& hit_buf = hits;
  const RowSink& rows = row_sink;
  const bool& compact = rows.compact;
#endif
  using L = Lanes<T, W>;
  using V = typename L::V;
  using M = typename L::M;
  const int64_t r0 = g.by0[k], r1 = g.by1[k];
  const int64_t c0 = g.bx0[k], c1 = g.bx1[k];
  if (r0 > r1 || c0 > c1) return 0;
  const T mx = g.mx[k], my = g.my[k], qa = g.qa[k], qb = g.qb[k], qc = g.qc[k], op = g.op[k], thr = g.thr[k];
  const V alpha_max = L::broadcast(T(kAlphaMax));
  const M all_lanes = L::int_iota() >= 0, no_lanes = L::int_iota() < 0;
  int64_t nh = 0, stopped = 0;
  // Only the lane vectors that overlap the box's columns. A box no wider than one vector gets one,
  // starting at its first column (moved left where it would run past the tile row), instead of the
  // one or two aligned vectors it overlaps: small footprints straddle a vector boundary about half
  // the time, and the row work is per vector. The lanes compute the same values wherever they sit.
  const bool narrow = c1 - c0 < W;
  const int64_t x_first = narrow ? std::min<int64_t>(c0, TS - W) : c0 / W * W;
  const int64_t x_step = narrow ? TS : W;  // narrow: x_first + TS > c1, one step
  for (int64_t x = x_first; x <= c1; x += x_step) {
    const V lane = L::iota() + T(x);
    const M lane_index = L::int_iota() + typename L::I(x);
    const V dx = mx - (px0 + lane);
    const V dxx = qa * dx * dx;
    const M in_box = (lane >= T(c0)) & (lane <= T(c1));
    // Applies the blend to one row, given its lane values; returns nothing, updates nh / stopped.
    auto apply = [&](int64_t ly, T* row, V t, M candidate, V gauss) {
      const V raw = op * gauss;
      const V alpha = raw < alpha_max ? raw : alpha_max;  // std::min(kAlphaMax, raw), NaN-safe alike
      const M live = candidate & (alpha >= T(kAlphaMin));
      const V next = t * (T(1) - alpha);
      const M stop = live & (next < T(kTransmittanceMin));
      const M hit = live & ~stop;
      L::store(row, select_lanes<T, W>(stop, -t, select_lanes<T, W>(hit, next, t)));
      stopped += count_true<T, W>(stop);
      if constexpr (!std::is_same_v<RowSink, NoRowSink>)
        rows.row(ly, x, L::bits_to_value(L::value_to_bits(alpha * t) & hit));  // 0 where no hit
      if (compact)
        nh += compress_lanes<T, W>(hit, lane_index + typename L::I(ly * TS), hit_buf.p + nh, gauss, hit_buf.gauss + nh, t,
                                   hit_buf.trans + nh);
    };
    if constexpr (kBlendRowsPerStep == 1) {
      for (int64_t ly = r0; ly <= r1; ++ly) {
        const T dya = my - (py0 + T(ly));
        const V sa = T(0.5) * (dxx + qc * dya * dya) + qb * dx * dya;
        T* rowa = s.trans + ly * TS + x;
        const V ta = L::load(rowa);
        const M ca = in_box & (ta > T(0)) & (sa <= thr);
        if (!any_true<T, W>(ca)) continue;
        apply(ly, rowa, ta, ca, fast_exp<T, W>(-sa));
      }
      continue;
    }
    // Two rows per step: their exps are independent, and side by side the core overlaps them (one
    // row's dependency chain is far longer than its instruction count).
    for (int64_t ly = r0; ly <= r1; ly += 2) {
      const bool two = ly + 1 <= r1;
      const int64_t lb = two ? ly + 1 : ly;
      const T dya = my - (py0 + T(ly)), dyb = my - (py0 + T(lb));
      const V sa = T(0.5) * (dxx + qc * dya * dya) + qb * dx * dya;
      const V sb = T(0.5) * (dxx + qc * dyb * dyb) + qb * dx * dyb;
      T* rowa = s.trans + ly * TS + x;
      T* rowb = s.trans + lb * TS + x;
      const V ta = L::load(rowa), tb = L::load(rowb);
      // Rows outside the ellipse (box corners) or already opaque skip the exp.
      const M ca = in_box & (ta > T(0)) & (sa <= thr);
      const M cb = in_box & (tb > T(0)) & (sb <= thr) & (two ? all_lanes : no_lanes);
      if (!any_true<T, W>(ca | cb)) continue;
      const V ga = fast_exp<T, W>(-sa), gb = fast_exp<T, W>(-sb);
      apply(ly, rowa, ta, ca, ga);
      if (two) apply(lb, rowb, tb, cb, gb);
    }
  }
  s.live -= stopped;
  return nh;
}

// Lanes of the blend for a box narrower than this many columns: half a register with AVX-512
// (float), the full register elsewhere. Measured on the AMD EPYC of family 26 (Zen 5; scene (b) and
// 20,000 Gaussians, benchmarks/compare_builds.py): at 20,000 Gaussians on 112^2 most boxes are 3 to 6
// pixels wide, and one 16-lane row over them cost about twice an 8-lane row, so the AVX-512 blend ran
// slower than the AVX2 one (forward 2.6 ms against 2.0). 8 lanes for boxes under 8 columns: forward
// 2.59 -> 1.82 ms there, (b) 0.43 -> 0.37 ms. 8 lanes for every box lost on wide ones ((b) 0.42 ms,
// two vectors per row), and a further 4-lane width for boxes under 4 columns gained nothing, on
// AVX-512 or (8 -> 4) on AVX2.
template <typename T, int TS>
constexpr int kNarrowBlendLanes = (GEAL_SPLAT_ISA_LEVEL == 3 && sizeof(T) == 4 && kBlendLanes<T, TS> == 16) ? 8
                                                                                                        : kBlendLanes<T, TS>;

// Blends Gaussian k of the tile list into the tile state (see blend_gaussian_lanes), in the lane
// width its box needs. Both widths compute every pixel with the same operations and produce the same
// hits in the same order, so the forward and the backward's replay agree bit for bit whichever runs.
template <typename T, int TS, typename RowSink = NoRowSink>
inline int64_t blend_gaussian(const TileList<T>& g, int64_t k, T px0, T py0, TileState<T, TS>& s,
                              const HitArrays<T>& hits, const RowSink& row_sink = RowSink{}) {
  constexpr int W = kBlendLanes<T, TS>, WN = kNarrowBlendLanes<T, TS>;
  if constexpr (WN < W) {
    if (g.bx1[k] - g.bx0[k] < WN) return blend_gaussian_lanes<T, TS, WN>(g, k, px0, py0, s, hits, row_sink);
  }
  return blend_gaussian_lanes<T, TS, W>(g, k, px0, py0, s, hits, row_sink);
}

// The tile's pixel (p = ly * TS + lx) as an offset into the [I, H, W] image grid.
template <int TS>
inline int64_t image_pixel(int64_t image, int64_t height, int64_t width, int64_t x0, int64_t y0, int64_t p) {
  return (image * height + y0 + p / TS) * width + x0 + p % TS;
}

// Runs f.template operator()<TS>() for the run-time tile size (8, 16 or 32; checked by the drivers).
template <typename F>
inline void dispatch_tile_size(int64_t tile_size, F&& f) {
  switch (tile_size) {
    case 8: f.template operator()<8>(); break;
    case 32: f.template operator()<32>(); break;
    default: f.template operator()<16>(); break;
  }
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
