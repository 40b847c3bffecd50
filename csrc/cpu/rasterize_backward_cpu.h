// Backward of the compositing (rasterize_forward_cpu.h). Torch-free templates on raw pointers.
//
// Each tile gets every hit with its T_i either from the forward's hit log (hit_log.h) or by
// replaying the forward exactly (the same out-of-line blend_gaussian, so the same skips, stops and
// transmittances bit for bit: nothing is recovered by dividing T by 1 - alpha), then walks the hits
// back to front with per-pixel suffix sums in double.
//
// Where the per-Gaussian sums go, in a fixed order either way (so the result does not depend on the
// thread count, and both ways give the same bits):
//  - direct: a parallel unit is a group of whole images that shares no colour or opacity row with
//    another group; its tiles run in order on one thread and add into the outputs in place;
//  - buffered (too few groups to share out over the threads): every (image, tile) item writes its
//    own rows of per-intersection buffers, summed per Gaussian in entry order afterwards. A Gaussian
//    has at most one entry per tile, so both ways add the per-tile terms in tile order.
// The absolute means2d gradient (gsplat's absgrad, RasterGrads::v_means2d_abs) is summed next to
// the means2d gradient, per hit |term| instead of term, and goes the same ways in the same order.
// Only a backward that asks for it runs the geometry loop that computes it (hit_geometry_grad's
// kAbs); the other instantiation is the loop without it.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <memory>
#include <numeric>
#include <vector>

#include "cpu/aligned_allocator.h"
#include "cpu/channels.h"
#include "cpu/hit_log.h"
#include "cpu/lanes.h"
#include "cpu/raster_args.h"
#include "cpu/tile_list.h"
#include "cpu/tile_traversal.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// The gradient of one Gaussian of one tile.
template <typename T>
struct TileGaussianGrad {
  double vmx, vmy, vqa, vqb, vqc, vo, vz;
  const T* vcol;  // [D]
  double vamx = 0, vamy = 0;  // sums of |per-pixel terms| of vmx, vmy (when absgrad is asked)
};

// The output rows one (image, tile) item adds into, found once per item: the colour and opacity
// rows are integer divisions of the image index, four idivs per Gaussian when the sink found them
// for every Gaussian of the tile.
struct SinkRows {
  int64_t image, color_row, opacity_row;
};

// Adds tile terms straight into the outputs (the caller runs each output row's tiles in order).
// kD > 0: the compile-time channel count of the colour gradient, whose few adds then read v.vcol
// element by element (the D <= 4 term's totals are scalars; a wider load of them failed
// store-to-load forwarding on every Gaussian, perf: 6% of the RGB backward tile).
template <typename T>
struct DirectSink {
  const RasterArgs<T>& a;
  const RasterGrads<T>& out;
  SinkRows rows(int64_t image) const { return {image, a.color_row(image), a.opacity_row(image)}; }
  template <int kD>
  void gaussian(const SinkRows& r, int64_t /*entry*/, int64_t n, const TileGaussianGrad<T>& v) const {
    const int64_t in = r.image * a.N + n;
    out.v_means2d[in * 2 + 0] += T(v.vmx);
    out.v_means2d[in * 2 + 1] += T(v.vmy);
    if (out.v_means2d_abs) {
      out.v_means2d_abs[in * 2 + 0] += T(v.vamx);
      out.v_means2d_abs[in * 2 + 1] += T(v.vamy);
    }
    out.v_conics[in * 3 + 0] += T(v.vqa);
    out.v_conics[in * 3 + 1] += T(v.vqb);
    out.v_conics[in * 3 + 2] += T(v.vqc);
    out.v_opacities[r.opacity_row * a.N + n] += T(v.vo);
    if (a.has_depth()) out.v_depths[in] += T(v.vz);
    if (a.D > 0) {
      T* __restrict dst = out.v_colors + (r.color_row * a.N + n) * a.D;
      const T* __restrict src = v.vcol;
      if constexpr (kD > 0) {
        for (int d = 0; d < kD; ++d) dst[d] += src[d];
      } else {
#pragma omp simd
        for (int64_t d = 0; d < a.D; ++d) dst[d] += src[d];
      }
    }
  }
  void background(int64_t image, int64_t /*item*/, const T* vbg) const {
    if (!out.v_backgrounds) return;
    for (int64_t d = 0; d < a.D; ++d) out.v_backgrounds[image * a.D + d] += vbg[d];
  }
};

// Per-intersection buffers (row e = entry e of flat_ids; every row is written exactly once).
template <typename T>
struct EntryBuffers {
  std::unique_ptr<T[]> means2d, conics, colors, opacities, depths, bg_tiles, means2d_abs;
  // Buffers of absent inputs (and of absgrad when not asked) stay null (the sinks test for that).
  EntryBuffers(const RasterArgs<T>& a, bool backgrounds, bool absgrad)
      : means2d(new T[a.M * 2]), conics(new T[a.M * 3]), colors(a.D > 0 ? new T[a.M * a.D] : nullptr),
        opacities(new T[a.M]), depths(a.has_depth() ? new T[a.M] : nullptr),
        bg_tiles(backgrounds && a.D > 0 ? new T[a.I * a.tiles() * a.D] : nullptr),
        means2d_abs(absgrad ? new T[a.M * 2] : nullptr) {}
};

template <typename T>
struct BufferSink {
  const RasterArgs<T>& a;
  const EntryBuffers<T>& buf;
  SinkRows rows(int64_t image) const { return {image, 0, 0}; }  // rows are found in the reduction
  template <int kD>
  void gaussian(const SinkRows& /*rows*/, int64_t e, int64_t /*n*/, const TileGaussianGrad<T>& v) const {
    buf.means2d[e * 2 + 0] = T(v.vmx);
    buf.means2d[e * 2 + 1] = T(v.vmy);
    if (buf.means2d_abs) {
      buf.means2d_abs[e * 2 + 0] = T(v.vamx);
      buf.means2d_abs[e * 2 + 1] = T(v.vamy);
    }
    buf.conics[e * 3 + 0] = T(v.vqa);
    buf.conics[e * 3 + 1] = T(v.vqb);
    buf.conics[e * 3 + 2] = T(v.vqc);
    buf.opacities[e] = T(v.vo);
    if (a.has_depth()) buf.depths[e] = T(v.vz);
    if constexpr (kD > 0) {
      for (int d = 0; d < kD; ++d) buf.colors[e * kD + d] = v.vcol[d];
    } else if (a.D > 0) {
      std::copy(v.vcol, v.vcol + a.D, buf.colors.get() + e * a.D);
    }
  }
  void background(int64_t /*image*/, int64_t item, const T* vbg) const {
    if (buf.bg_tiles) std::copy(vbg, vbg + a.D, buf.bg_tiles.get() + item * a.D);
  }
};

// The backward's per-hit geometry runs in vectors of kGeomLanes<T> hits (lanes.h). Each Gaussian's
// hits in the log are padded to a multiple of kGeomLanes with no-op hits: zero weight at this pixel
// slot past the tile, whose suffix stays 0, so they contribute exactly 0.
template <int TS>
constexpr int kPadPixel = TS * TS;

// Scratch of one thread, reused across its tiles.
template <typename T, int TS>
struct BackwardScratch {
  TileList<T> g;
  TileState<T, TS> st;
  HitStorage<T> log;
  std::vector<int64_t> kstart;  // [list size + 1] first log entry of each Gaussian (a multiple of kGeomLanes<T>)
  std::vector<int32_t> knum;    // [list size] its real hits (the rest up to the next start is padding)
  std::vector<T> vcol, gc;
  std::vector<int64_t> pix;
  std::vector<double> suffix;  // one more slot, kPadPixel<TS>, that stays 0
  // The expected depth's sum per pixel, w_i z_i added in T in blend order as the forward adds them
  // (it was a double sum: 3% of the GEAL batch's backward in a scalar loop after each blend); the
  // replay's row sink (a RowAccumulator of no channels) updates whole row vectors of it.
  std::vector<T, AlignedAllocator<T>> accd;
  // gdep and planar (small D: the tile's colour cotangents, [D, TS * TS + 1]) have the padding slot
  // too, 0; pix's padding slot is pixel 0 of the image (a valid row; a no-op hit has zero weight).
  // Out-of-image pixels are never read.
  // ftrans has the padding slot too (the log copy's no-op lanes write there; it is never read).
  std::vector<T> gdep, va, vbg, ftrans, planar;
  // Wide channels over more than one register block: each hit's lane-wise partial dot product
  // ([hits, register lanes]) carried from one block of channels to the next.
  std::vector<T, AlignedAllocator<T>> partial;
  bool bad_log = false;  // a hit log pixel did not fit its tile
  explicit BackwardScratch(int64_t D)
      : vcol(std::max<int64_t>(D, 1)), gc(TS * TS + kGeomLanes<T>), pix(TS * TS + 1, 0), suffix(TS * TS + 1), accd(TS * TS),
        gdep(TS * TS + 1), va(TS * TS), vbg(std::max<int64_t>(D, 1)), ftrans(TS * TS + 1),
        planar(D <= 4 ? D * (TS * TS + 1) : 0) {}
};

// The geometric part of one Gaussian's tile gradient, summed over its hits.
struct GeometryGrad {
  double vmx, vmy, vqa, vqb, vqc, vo;
  double vamx = 0, vamy = 0;  // with kAbs: the sums of |per-hit terms| of vmx, vmy
};

// Walks one Gaussian's hits (padded to a multiple of kGeomLanes; see kPadPixel) in vectors: the
// weights in T, recomputed exactly as the forward computed them, and dL/dw_i per hit from
// channel_term(h, w) (kGeomLanes values of T for hits h.. of weights w); then, in double vectors of
// kGeomDoubleLanes (the whole group, or its halves with SSE2), alpha's gradient from the pixel's
// suffix sum (the terms of the Gaussians behind it), the suffix update, and sigma's chain to the
// mean, conic and opacity. Every hit of one Gaussian is a different pixel, so a vector's gather and
// scatter of suffix never collide (the padding lanes share one slot, but write back its 0).
// kAbs also sums |each hit's term| of the mean's gradient (gsplat's absgrad; padding hits add 0).
// nh: the real hits (the rest up to `padded` is padding).
template <typename T, int TS, bool kAbs = false, typename ChannelTerm>
inline GeometryGrad hit_geometry_grad(const HitArrays<T>& hits, int64_t nh, int64_t padded, T opk, T mx, T my, T qa, T qb,
                                      T qc, int64_t x0, int64_t y0, double* suffix, ChannelTerm&& channel_term) {
  constexpr int G = kGeomLanes<T>, GD = kGeomDoubleLanes<T>;
  using LT = Lanes<T, G>;
  using LD = Lanes<double, GD>;
  using VT = typename LT::V;
  using VD = typename LD::V;
  using Index = typename HitArrays<T>::Index;
  // The mean relative to the tile's first pixel centre, and the conic's halves folded into the
  // final sums: fewer loop invariants, which spilled to the stack on the 16 registers of AVX2.
  const double mxk = double(mx) - (double(x0) + 0.5), myk = double(my) - (double(y0) + 0.5);
  const double qak = double(qa), qbk = double(qb), qck = double(qc);
  const VD zero = LD::broadcast(0.0);
  const VT alpha_max = LT::broadcast(T(kAlphaMax));
  VD vo = zero, vmx = zero, vmy = zero, vqa = zero, vqb = zero, vqc = zero;
  [[maybe_unused]] VD vamx = zero, vamy = zero;
  for (int64_t h = 0; h < padded; h += G) {
    const VT gt = LT::load(hits.gauss + h), tt = LT::load(hits.trans + h);
    const VT raw = opk * gt;
    const VT alpha = raw < alpha_max ? raw : alpha_max;  // hit_alpha, lane-wise
    const VT w = alpha * tt;
    const VT gct = channel_term(h, w);
    const typename LT::M pi = LT::load_int(hits.p + h);
    const VT pxt = LT::small_int_to_value(pi & Index(TS - 1)), pyt = LT::small_int_to_value(pi >> kTileShift<TS>);
    auto chunk = [&]<int c>() {
      const VD rawd = widen<T, c>(raw), td = widen<T, c>(tt), gd = widen<T, c>(gt), wd = widen<T, c>(w);
      const VD ad = widen<T, c>(alpha), gcd = widen<T, c>(gct);
      const Index* idx = hits.p + h + c * GD;
      const VD suf = gather<double, GD>(suffix, idx);
      const VD v_a = td * gcd - suf / (1.0 - ad);
      scatter<GD>(suffix, idx, suf + gcd * wd);
      // A clamped alpha does not depend on o or sigma (raw <= 0.99 in T, compared exactly in double).
      const auto live = rawd <= double(T(kAlphaMax));
      const VD v_sigma = live ? -v_a * rawd : zero;
      vo += live ? v_a * gd : zero;
      const VD dx = mxk - widen<T, c>(pxt);
      const VD dy = myk - widen<T, c>(pyt);
      if constexpr (kAbs) {
        const VD gx = v_sigma * (qak * dx + qbk * dy), gy = v_sigma * (qbk * dx + qck * dy);
        vmx += gx;
        vmy += gy;
        vamx += gx < zero ? -gx : gx;
        vamy += gy < zero ? -gy : gy;
      } else {
        vmx += v_sigma * (qak * dx + qbk * dy);
        vmy += v_sigma * (qbk * dx + qck * dy);
      }
      vqa += v_sigma * dx * dx;  // times 0.5 below
      vqb += v_sigma * dx * dy;
      vqc += v_sigma * dy * dy;  // times 0.5 below
    };
    chunk.template operator()<0>();
    // A second half of padding only (a small footprint's last vector: 1 to GD hits) adds nothing
    // but signed zeros; skipping it halves the double work of most Gaussians of a 2-3 px footprint.
    if constexpr (G / GD == 2)
      if (h + GD < nh) chunk.template operator()<1>();
  }
  GeometryGrad out{horizontal_sum<double, GD>(vmx), horizontal_sum<double, GD>(vmy),
                   0.5 * horizontal_sum<double, GD>(vqa), horizontal_sum<double, GD>(vqb),
                   0.5 * horizontal_sum<double, GD>(vqc), horizontal_sum<double, GD>(vo)};
  if constexpr (kAbs) {
    out.vamx = horizontal_sum<double, GD>(vamx);
    out.vamy = horizontal_sum<double, GD>(vamy);
  }
  return out;
}

// The geometry loop with the absolute sums, out of line: inlined next to the plain loop it cost
// that loop registers (3 more stack accesses in the wide-channel loop on AVX2), so the plain
// backward keeps the code it had before absgrad existed.
template <typename T, int TS, typename ChannelTerm>
[[gnu::noinline]] GeometryGrad hit_geometry_grad_abs(const HitArrays<T>& hits, int64_t nh, int64_t padded, T opk, T mx,
                                                     T my, T qa, T qb, T qc, int64_t x0, int64_t y0, double* suffix,
                                                     ChannelTerm& channel_term) {
  return hit_geometry_grad<T, TS, true>(hits, nh, padded, opk, mx, my, qa, qb, qc, x0, y0, suffix, channel_term);
}

// dL/dw_i = g_p . c_i (+ g_depth_p z_i) for a compile-time channel count kD (RGB, depth, ...), in
// vectors over hits: the cotangents come from the tile's planar copy (one row of TS * TS + 1
// values per channel, the last the padding slot's 0), gathered by pixel. Accumulates the colour
// gradient sum_p w_i g_p and the depth gradient lane-wise; total() reduces them.
template <typename T, int kD>
struct SmallChannelTerm {
  using LT = Lanes<T, kGeomLanes<T>>;
  using V = typename LT::V;
  const typename HitArrays<T>::Index* p;  // the Gaussian's hit pixels
  const T* planar;                        // [kD, stride] cotangents, or unused when kD == 0
  const T* gdep;                          // [stride] depth cotangents, or nullptr
  int64_t stride;
  const T* c;  // the Gaussian's colour row
  T z;
  V vc[kD > 0 ? kD : 1], vz;

  SmallChannelTerm(const typename HitArrays<T>::Index* p_, const T* planar_, const T* gdep_, int64_t stride_,
                   const T* c_, T z_)
      : p(p_), planar(planar_), gdep(gdep_), stride(stride_), c(c_), z(z_) {
    for (auto& x : vc) x = LT::broadcast(T(0));
    vz = LT::broadcast(T(0));
  }
  V operator()(int64_t h, V w) {
    V acc = LT::broadcast(T(0));
    for (int d = 0; d < kD; ++d) {
      const V gv = gather<T, kGeomLanes<T>>(planar + d * stride, p + h);
      acc += gv * c[d];
      vc[d] += w * gv;
    }
    if (gdep) {
      const V gz = gather<T, kGeomLanes<T>>(gdep, p + h);
      acc += gz * z;
      vz += w * gz;
    }
    return acc;
  }
  void total(T* vcol, T& vz_out) const {
    for (int d = 0; d < kD; ++d) vcol[d] = horizontal_sum<T, kGeomLanes<T>>(vc[d]);
    vz_out = horizontal_sum<T, kGeomLanes<T>>(vz);
  }
};

// dL/dw_i for wide (run-time) channel counts with a depth channel: the channels' part gc[h] from
// wide_channel_terms plus g_depth_p z_i, and the depth gradient sum_p w_i g_depth_p lane-wise, as
// SmallChannelTerm does it for D <= 4. (A scalar loop over the hits before the geometry carried
// its one sum from hit to hit, an FMA's latency per hit: perf put 17% of the GEAL batch's
// backward tile on `avx2` there.) Padding hits read gdep's padding slot, 0, with zero weight.
template <typename T>
struct WideDepthTerm {
  using LT = Lanes<T, kGeomLanes<T>>;
  using V = typename LT::V;
  const typename HitArrays<T>::Index* p;  // the Gaussian's hit pixels
  const T* gc;                            // [padded] the channels' part of dL/dw per hit
  const T* gdep;                          // [TS * TS + 1] depth cotangents
  T z;
  V vz = LT::broadcast(T(0));
  V operator()(int64_t h, V w) {
    const V gz = gather<T, kGeomLanes<T>>(gdep, p + h);
    vz += w * gz;
    return LT::load(gc + h) + gz * z;
  }
};

// Channel vectors per register block of the wide pass (wide_channel_terms): its accumulators, one
// cotangent vector and the partial dot product stay in registers. 8 of AVX-512's 32; 4 with the 16
// of AVX2 and SSE2, where 8 accumulators spilled (check_stack_traffic.py: 21 stack accesses in the
// AVX2 loops, 52 in SSE2's).
constexpr int kWideBlockVectors = GEAL_SPLAT_ISA_LEVEL == 3 ? 8 : 4;

// Channels [d0, d0 + NB * VL) of the wide pass for one Gaussian's hits: per hit, the lane-wise dot
// product of the pixel's cotangents with the colour (continuing `part` from the previous block when
// `carry`), and the colour gradient sum_h w_h g_p in NB register accumulators stored to vcol at the
// end. The same operations in the same order as the per-hit loop it replaced (channels_dot_axpy),
// so the same bits; the colour gradient no longer goes through memory on every hit. (Summing the
// last block's dot products eight hits at a time from `partial`, with hadd, instead of one
// horizontal sum per hit was 2-5% slower on the GEAL batch's backward: 2026-12-25, Zen 5 EPYC.)
template <typename T, int NB, typename Index>
inline void wide_channel_block(const Index* hp, const T* gauss, const T* trans, int64_t nh, T opk, const T* v_out,
                               const int64_t* pix, int64_t Dout, int64_t d0, const T* __restrict ck,
                               T* __restrict vcol, T* __restrict partial, bool carry, bool last, T* __restrict gc_out) {
  constexpr int VL = int(kSimdBytes / sizeof(T));
  using L = Lanes<T, VL>;
  using V = typename L::V;
  V acc[NB];
  for (int j = 0; j < NB; ++j) acc[j] = L::broadcast(T(0));
  for (int64_t h = 0; h < nh; ++h) {
    const T w = hit_alpha(opk, gauss[h]) * trans[h];
    const T* gp = v_out + pix[hp[h]] * Dout + d0;
    V part = carry ? L::load(partial + h * VL) : L::broadcast(T(0));
    for (int j = 0; j < NB; ++j) {
      const V gv = L::load(gp + j * VL);
      part += gv * L::load(ck + d0 + j * VL);
      acc[j] += w * gv;
    }
    if (last) {
      gc_out[h] = horizontal_sum<T, VL>(part);
    } else {
      L::store(partial + h * VL, part);
    }
  }
  for (int j = 0; j < NB; ++j) L::store(vcol + d0 + j * VL, acc[j]);
}

// dL/dw_h (without depth) for every hit of one Gaussian with a run-time channel count D, and the
// colour gradient into vcol (zeroed by the caller): the channel vectors in register blocks of up to
// kWideBlockVectors, hits inside, then the channels past the last whole vector per hit, as
// channels_dot_axpy orders them.
template <typename T, typename Index>
inline void wide_channel_terms(const Index* hp, const T* gauss, const T* trans, int64_t nh, T opk, const T* v_out,
                               const int64_t* pix, int64_t Dout, int64_t D, const T* ck, T* vcol,
                               std::vector<T, AlignedAllocator<T>>& partial, T* gc_out) {
  constexpr int VL = int(kSimdBytes / sizeof(T));
  const int64_t vectors = D / VL;
  if (vectors > kWideBlockVectors && int64_t(partial.size()) < nh * VL) partial.resize(nh * VL);
  for (int64_t v0 = 0; v0 < vectors; v0 += kWideBlockVectors) {
    const int64_t nb = std::min<int64_t>(kWideBlockVectors, vectors - v0);
    const bool carry = v0 > 0, last = v0 + nb == vectors;
    auto block = [&]<int NB>() {
      wide_channel_block<T, NB>(hp, gauss, trans, nh, opk, v_out, pix, Dout, v0 * VL, ck, vcol, partial.data(), carry,
                                last, gc_out);
    };
    switch (nb) {
      case 1: block.template operator()<1>(); break;
      case 2: block.template operator()<2>(); break;
      case 3: block.template operator()<3>(); break;
      case 4: block.template operator()<4>(); break;
#if GEAL_SPLAT_ISA_LEVEL == 3
      case 5: block.template operator()<5>(); break;
      case 6: block.template operator()<6>(); break;
      case 7: block.template operator()<7>(); break;
      case 8: block.template operator()<8>(); break;
#endif
      default: break;  // nb <= kWideBlockVectors
    }
  }
  if (vectors == 0)
    for (int64_t h = 0; h < nh; ++h) gc_out[h] = T(0);
  // The channels past the last whole vector, in one pass over the hits: a pass per channel re-read
  // every hit's weight and pixel once per channel, and D = 5 to 7 (all tail) ran slower than 64
  // channels. Each sum adds its terms in the same order as before (gc_out[h] by channel, vcol[d] by
  // hit); without FMA the bits are the same, with it GCC contracted the old vectorised per-channel
  // loop differently (geometry gradients within float rounding of the old ones).
  const int64_t d_tail = vectors * VL;
  if (d_tail < D)
    for (int64_t h = 0; h < nh; ++h) {
      const T w = hit_alpha(opk, gauss[h]) * trans[h];
      const T* gp = v_out + pix[hp[h]] * Dout;
      T gc = gc_out[h];
      for (int64_t d = d_tail; d < D; ++d) {
        const T g = gp[d];
        gc += g * ck[d];
        vcol[d] += w * g;
      }
      gc_out[h] = gc;
    }
}

// Hits per vector of the float log copy below (copy_logged_hits): a Gaussian's hits come in whole
// vectors of this many and at most one partial one.
constexpr int kLogCopyLanes = 8;

// The vector part of reading one Gaussian's hits [h0, h0 + nh) from the forward's log into the
// tile scratch (float: int16 pixels widened to the scratch's int32, kLogCopyLanes hits at a time): the hits,
// and each pixel's transmittance behind the hit, of which the last one written is the pixel's final
// T (one pixel per hit of a Gaussian, so the lanes' stores never collide). The same operations as
// the scalar loop after it, which takes what this leaves: everything from the first group holding a
// pixel outside the tile (a log that is not this forward's), and the last partial group when the
// log's size is not known or its vector would run past the log's end. A partial group is one
// vector whose lanes past nh read the next group's entries and are replaced by no-op hits (pixel
// kPadPixel, zero weight, as close_group pads; their transmittance goes to ftrans' padding slot).
// Per hit, the scalar loop cost a third of the RGB backward's tile time outside the geometry loop;
// with small footprints (about 5 hits per Gaussian and tile with 20,000 Gaussians at 112^2) most
// groups were partial and took it.
template <typename T, int TS>
inline int64_t copy_logged_hits(const HitLogView<T>& log, int64_t h0, int64_t nh, T opk, int64_t tw, int64_t th,
                                const HitArrays<T>& hits, T* ftrans) {
  if constexpr (sizeof(T) != 4) {
    return 0;
  } else {
    constexpr int W = kLogCopyLanes;
    static_assert(W == 8, "the lane index below lists 8 lanes");
    typedef int16_t P16 __attribute__((vector_size(2 * W)));
    typedef int32_t P32 __attribute__((vector_size(4 * W)));
    typedef T F __attribute__((vector_size(4 * W)));
    const int32_t tw32 = int32_t(tw), th32 = int32_t(th);
    int64_t h = 0;
#if GEAL_SPLAT_ISA_LEVEL == 1
    // SSE2: the same operations on two 4-lane halves in intrinsics. GCC lowers the 32-byte vector
    // types above (no register holds them) lane by lane through the stack: 150 stack accesses in
    // the SSE2 backward tile's inner loops, most of them here (check_stack_traffic.py).
    (void)sizeof(P16);
    (void)sizeof(P32);
    (void)sizeof(F);
    const __m128i lane_lo = _mm_setr_epi32(0, 1, 2, 3), lane_hi = _mm_setr_epi32(4, 5, 6, 7);
    const __m128i pad = _mm_set1_epi32(kPadPixel<TS>), col_mask = _mm_set1_epi32(TS - 1);
    const __m128i twv = _mm_set1_epi32(tw32), thv = _mm_set1_epi32(th32), minus_one = _mm_set1_epi32(-1);
    const __m128 opv = _mm_set1_ps(opk), alpha_max = _mm_set1_ps(T(kAlphaMax)), one = _mm_set1_ps(T(1));
    // ~own | ((p >= 0) & ((p & (TS - 1)) < tw) & ((p >> shift) < th)), as the vector code below.
    const auto fits = [&](__m128i p, __m128i own) {
      const __m128i in_tile = _mm_and_si128(
          _mm_cmpgt_epi32(p, minus_one),
          _mm_and_si128(_mm_cmplt_epi32(_mm_and_si128(p, col_mask), twv),
                        _mm_cmplt_epi32(_mm_srai_epi32(p, kTileShift<TS>), thv)));
      return _mm_or_si128(_mm_andnot_si128(own, minus_one), in_tile);
    };
    // ftrans[pp[i]] = behind[i], lanes in increasing order.
    const auto scatter4 = [&](const int32_t* pp, __m128 behind) {
      _mm_store_ss(ftrans + pp[0], behind);
      _mm_store_ss(ftrans + pp[1], _mm_shuffle_ps(behind, behind, 0x55));
      _mm_store_ss(ftrans + pp[2], _mm_movehl_ps(behind, behind));
      _mm_store_ss(ftrans + pp[3], _mm_shuffle_ps(behind, behind, 0xff));
    };
    for (; h < nh; h += W) {
      const bool partial = h + W > nh;
      if (partial && h0 + h + W > log.size) break;
      const __m128i owned = _mm_set1_epi32(partial ? int32_t(nh - h) : W);
      const __m128i own_lo = _mm_cmplt_epi32(lane_lo, owned), own_hi = _mm_cmplt_epi32(lane_hi, owned);
      const __m128i p16 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(log.pixel + h0 + h));
      // int16 -> int32 with sign: each pixel in a lane's high half, shifted down arithmetically.
      const __m128i wide_lo = _mm_srai_epi32(_mm_unpacklo_epi16(p16, p16), 16);
      const __m128i wide_hi = _mm_srai_epi32(_mm_unpackhi_epi16(p16, p16), 16);
      const __m128i p_lo = _mm_or_si128(_mm_and_si128(own_lo, wide_lo), _mm_andnot_si128(own_lo, pad));
      const __m128i p_hi = _mm_or_si128(_mm_and_si128(own_hi, wide_hi), _mm_andnot_si128(own_hi, pad));
      const __m128i ok = _mm_and_si128(fits(p_lo, own_lo), fits(p_hi, own_hi));
      if (_mm_movemask_ps(_mm_castsi128_ps(ok)) != 0xf) break;
      __m128 g_lo = _mm_loadu_ps(log.gauss + h0 + h), g_hi = _mm_loadu_ps(log.gauss + h0 + h + 4);
      __m128 t_lo = _mm_loadu_ps(log.trans + h0 + h), t_hi = _mm_loadu_ps(log.trans + h0 + h + 4);
      if (partial) {
        g_lo = _mm_and_ps(g_lo, _mm_castsi128_ps(own_lo));
        g_hi = _mm_and_ps(g_hi, _mm_castsi128_ps(own_hi));
        t_lo = _mm_and_ps(t_lo, _mm_castsi128_ps(own_lo));
        t_hi = _mm_and_ps(t_hi, _mm_castsi128_ps(own_hi));
      }
      int32_t* pp = hits.p + h;
      _mm_storeu_si128(reinterpret_cast<__m128i*>(pp), p_lo);
      _mm_storeu_si128(reinterpret_cast<__m128i*>(pp + 4), p_hi);
      _mm_storeu_ps(hits.gauss + h, g_lo);
      _mm_storeu_ps(hits.gauss + h + 4, g_hi);
      _mm_storeu_ps(hits.trans + h, t_lo);
      _mm_storeu_ps(hits.trans + h + 4, t_hi);
      // minps(raw, max) is raw < max ? raw : max, NaN included: hit_alpha's clamp.
      const __m128 a_lo = _mm_min_ps(_mm_mul_ps(opv, g_lo), alpha_max), a_hi = _mm_min_ps(_mm_mul_ps(opv, g_hi), alpha_max);
      scatter4(pp, _mm_mul_ps(t_lo, _mm_sub_ps(one, a_lo)));
      scatter4(pp + 4, _mm_mul_ps(t_hi, _mm_sub_ps(one, a_hi)));
    }
    return std::min(h, nh);
#else
    const P32 lane = {0, 1, 2, 3, 4, 5, 6, 7};
    for (; h < nh; h += W) {
      const bool partial = h + W > nh;
      if (partial && h0 + h + W > log.size) break;
      // All lanes, or those of this Gaussian (lanes past nh belong to the next group or none).
      const P32 own = partial ? lane < int32_t(nh - h) : lane >= 0;
      P16 p16;
      std::memcpy(&p16, log.pixel + h0 + h, sizeof(p16));
      const P32 p = own ? __builtin_convertvector(p16, P32) : P32{} + kPadPixel<TS>;
      const P32 ok = ~own | ((p >= 0) & ((p & (TS - 1)) < tw32) & ((p >> kTileShift<TS>) < th32));
      // Every lane fits: one movemask (the lane-by-lane AND was 3% of scene (b)'s backward instructions).
      if (mask_bits<float, W>(ok) != (1u << W) - 1) break;
      F gauss, trans;
      std::memcpy(&gauss, log.gauss + h0 + h, sizeof(gauss));
      std::memcpy(&trans, log.trans + h0 + h, sizeof(trans));
      if (partial) {
        gauss = own ? gauss : F{};
        trans = own ? trans : F{};
      }
      std::memcpy(hits.p + h, &p, sizeof(p));
      std::memcpy(hits.gauss + h, &gauss, sizeof(gauss));
      std::memcpy(hits.trans + h, &trans, sizeof(trans));
      const F raw = opk * gauss;
      const F alpha = raw < T(kAlphaMax) ? raw : F{} + T(kAlphaMax);  // hit_alpha, lane-wise
      const F behind = trans * (T(1) - alpha);
      for (int i = 0; i < W; ++i) ftrans[p[i]] = behind[i];
    }
    return std::min(h, nh);
#endif
  }
}

// The backward of one (image, tile) item; hands every Gaussian's gradient to the sink (with the
// absolute means2d sums when `absgrad`).
template <typename T, int TS, int kD, typename Sink>
void backward_tile(const RasterArgs<T>& a, const GaussianExtents<T>* ext, const HitLogView<T>* log, int64_t item,
                   const T* v_out, const T* v_alpha, BackwardScratch<T, TS>& s, const Sink& sink, bool absgrad) {
  const int64_t D = a.D, Dout = a.out_channels();
  const bool depth = a.has_depth();
  const auto [image, x0, y0, tw, th] = a.tile_rect(item);
  const int64_t e0 = a.tile_offsets[item];
  if (a.tile_is_empty(item)) {
    // No Gaussian touches the tile: every pixel keeps T = 1 and the only gradient is the
    // background's, g_p * T summed as below (T = 1: the same sums). Without a background the tile reads nothing (its
    // per-pixel set-up, and with wide channels its cotangent rows, were the cost of about half the
    // tiles of an object's view).
    std::fill(s.vbg.begin(), s.vbg.end(), T(0));
    if (a.backgrounds)
      for (int64_t ly = 0; ly < th; ++ly) {
        const T* g_row = v_out + image_pixel<TS>(image, a.height, a.width, x0, y0, ly * TS) * Dout;
        for (int64_t lx = 0; lx < tw; ++lx)
          for (int64_t d = 0; d < D; ++d) s.vbg[d] += g_row[lx * Dout + d];
      }
    sink.background(image, item, s.vbg.data());
    return;
  }
  TileList<T>& g = s.g;
  // The tile's cotangent rows come from memory (a wide render is far larger than the caches): ask
  // for every cache line of them first, and gather the tile's Gaussians while they arrive.
  for (int64_t ly = 0; ly < th; ++ly) {
    const int64_t row0 = image_pixel<TS>(image, a.height, a.width, x0, y0, ly * TS);
    const T* first = v_out + row0 * Dout;
    for (int64_t off = 0; off < tw * Dout; off += int64_t(64 / sizeof(T))) __builtin_prefetch(first + off);
    __builtin_prefetch(first + tw * Dout - 1);
  }
  g.gather(a, ext, image, e0, a.range_end(item), x0, y0, tw, th);
  // The tile's pixels row by row (a row's pixels are consecutive in the image): their alpha
  // cotangents, and where something reads them their image index (a background, or wide channels),
  // depth cotangent and expected-depth sum, and with D <= 4 the colour cotangents in planar rows.
  const bool bg_or_wide = a.backgrounds || kD == 0, expected_depth = depth && a.expected_depth;
  for (int64_t ly = 0; ly < th; ++ly) {
    const int64_t row0 = image_pixel<TS>(image, a.height, a.width, x0, y0, ly * TS);
    const T* __restrict g_row = v_out + row0 * Dout;
    const int64_t p0 = ly * TS;
    std::copy(v_alpha + row0, v_alpha + row0 + tw, s.va.data() + p0);
    if (bg_or_wide)
      for (int64_t lx = 0; lx < tw; ++lx) s.pix[p0 + lx] = row0 + lx;
    if (expected_depth) std::fill(s.accd.data() + p0, s.accd.data() + p0 + TS, T(0));  // the sink's whole rows
    if (depth)
      for (int64_t lx = 0; lx < tw; ++lx) s.gdep[p0 + lx] = g_row[lx * Dout + D];
    if constexpr (kD > 0) {
      // The pixels' kD channels, interleaved with stride Dout = kD (+ 1 with depth): a compile-time
      // stride, which the compiler turns into whole-vector loads and shuffles (with the run-time
      // stride, a scalar load per value).
      T* __restrict dst = s.planar.data() + p0;
      auto deinterleave = [&]<int kStride>() {
        for (int64_t lx = 0; lx < tw; ++lx)
          for (int d = 0; d < kD; ++d) dst[d * (TS * TS + 1) + lx] = g_row[lx * kStride + d];
      };
      if (depth) {
        deinterleave.template operator()<kD + 1>();
      } else {
        deinterleave.template operator()<kD>();
      }
    }
  }

  // The hits of each Gaussian, grouped by Gaussian in blend order, each group padded to whole
  // geometry vectors; with them the expected depth's sum and each pixel's final transmittance.
  s.kstart.assign(g.size + 1, 0);
  s.knum.assign(g.size, 0);
  int64_t used = 0;
  auto close_group = [&](int64_t k, const HitArrays<T>& hits, int64_t nh) {
    const int64_t padded = (nh + kGeomLanes<T> - 1) / kGeomLanes<T> * kGeomLanes<T>;  // <= kHitCapacity<TS>
    for (int64_t h = nh; h < padded; ++h) {
      hits.p[h] = kPadPixel<TS>;
      hits.gauss[h] = T(0);
      hits.trans[h] = T(0);
    }
    s.kstart[k] = used;
    s.knum[k] = int32_t(nh);
    used += padded;
  };
  if (log) {
    // From the forward's log; the final transmittance is the last hit's T_i (1 - alpha_i), the
    // very product the blend stored (a pixel that stopped kept the T of its last hit).
    // A pixel outside the tile's part of the image (a log that is not this forward's) is flagged
    // and turned into a no-op hit instead of being used as an index.
    std::fill(s.ftrans.begin(), s.ftrans.end(), T(1));
    for (int64_t k = 0; k < g.size; ++k) {
      const int64_t h0 = log->entry_start[e0 + k], nh = log->entry_start[e0 + k + 1] - h0;
      if (nh > TS * TS) {  // at most one hit per pixel
        s.bad_log = true;
        close_group(k, s.log.arrays().offset(used), 0);
        continue;
      }
      s.log.ensure(used + kHitCapacity<TS>, used);
      const HitArrays<T> hits = s.log.arrays().offset(used);
      const T opk = g.op[k];
      int64_t h = copy_logged_hits<T, TS>(*log, h0, nh, opk, tw, th, hits, s.ftrans.data());
      for (; h < nh; ++h) {  // the tail, and every hit from the first one that does not fit the tile
        const int32_t p = log->pixel[h0 + h];
        T gauss = log->gauss[h0 + h], trans = log->trans[h0 + h];
        if (p >= 0 && (p & (TS - 1)) < tw && (p >> kTileShift<TS>) < th) {
          hits.p[h] = typename HitArrays<T>::Index(p);
          s.ftrans[p] = trans * (T(1) - hit_alpha(opk, gauss));
        } else {
          s.bad_log = true;
          hits.p[h] = kPadPixel<TS>;
          gauss = trans = T(0);
        }
        hits.gauss[h] = gauss;
        hits.trans[h] = trans;
      }
      if (expected_depth) {
        // The same adds in the same order per pixel as the replay's row sink below (w is 0 in its
        // lanes without a hit), so both ways give the same bits (test_ops.py, 64 channels + ED).
        const T zk = g.z[k];
        for (int64_t h = 0; h < nh; ++h) {
          const T w = hit_alpha(opk, hits.gauss[h]) * hits.trans[h];
          s.accd[hits.p[h]] += w * zk;
        }
      }
      close_group(k, hits, nh);
    }
    s.kstart[g.size] = used;
  } else {
    // Replay the forward (the same blend_gaussian, so the same T_i bit for bit).
    s.st.reset(tw, th);
    const T px0 = T(x0) + T(0.5), py0 = T(y0) + T(0.5);
    int64_t k = 0;
    for (; k < g.size && s.st.live > 0; ++k) {
      s.log.ensure(used + kHitCapacity<TS>, used);
      const HitArrays<T> hits = s.log.arrays().offset(used);
      if (expected_depth) {  // the depth sums by row vectors: no channels, depth z_k
        const RowAccumulator<T, TS, 0> rows{true, s.accd.data(), nullptr, g.z[k], true, 0};
        close_group(k, hits, blend_gaussian<T, TS>(g, k, px0, py0, s.st, hits, rows));
      } else {
        close_group(k, hits, blend_gaussian<T, TS>(g, k, px0, py0, s.st, hits));
      }
    }
    for (; k <= g.size; ++k) s.kstart[k] = used;  // Gaussians after the tile went opaque: no hits
    for (int64_t p = 0; p < TS * TS; ++p) s.ftrans[p] = s.st.final_trans(p);
  }

  // Per pixel: the expected-depth division's gradient, then
  // suffix_p = T_final (g . bg - g_alpha), the part of dL/dalpha_i common to every Gaussian i.
  const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
  std::fill(s.vbg.begin(), s.vbg.end(), T(0));
  if (!bg && !expected_depth) {
    // The common case as a loop of whole vectors: suffix_p = T_final (0 - g_alpha).
    for (int64_t ly = 0; ly < th; ++ly) {
      const T* __restrict tr = s.ftrans.data() + ly * TS;
      const T* __restrict va = s.va.data() + ly * TS;
      double* __restrict su = s.suffix.data() + ly * TS;
      for (int64_t lx = 0; lx < tw; ++lx) su[lx] = double(tr[lx]) * (0.0 - double(va[lx]));
    }
  } else {
    for (int64_t ly = 0; ly < th; ++ly)
    for (int64_t lx = 0; lx < tw; ++lx) {
      const int64_t p = ly * TS + lx;
      const T trans = s.ftrans[p];
      if (expected_depth) {
        // out = depth_sum / max(alpha, eps) with alpha = 1 - T: d/d depth_sum and d/d alpha.
        const T alpha = T(1) - trans, denom = std::max(alpha, T(kExpectedDepthMinAlpha));
        const T g_ed = s.gdep[p];
        s.gdep[p] = g_ed / denom;
        if (alpha >= T(kExpectedDepthMinAlpha)) s.va[p] += -g_ed * s.accd[p] / (denom * denom);
      }
      double g_bg = 0;
      if (bg) {
        const T* gout = v_out + s.pix[p] * Dout;
        for (int64_t d = 0; d < D; ++d) {
          g_bg += double(gout[d]) * double(bg[d]);
          s.vbg[d] += gout[d] * trans;
        }
      }
      s.suffix[p] = double(trans) * (g_bg - double(s.va[p]));
    }
  }
  sink.background(image, item, s.vbg.data());
  const SinkRows rows = sink.rows(image);

  // Back to front over the Gaussians.
  for (int64_t k = g.size - 1; k >= 0; --k) {
    const int64_t h0 = s.kstart[k], padded = s.kstart[k + 1] - h0, nh = s.knum[k];
    // D <= 4: the colour gradient's few totals in a local array the compiler keeps in registers.
    T small_vcol[kD > 0 ? kD : 1] = {};
    TileGaussianGrad<T> v{0, 0, 0, 0, 0, 0, 0, kD > 0 ? small_vcol : s.vcol.data()};
    if constexpr (kD == 0) std::fill(s.vcol.begin(), s.vcol.end(), T(0));
    if (nh == 0) {
      sink.template gaussian<kD>(rows, e0 + k, g.id[k], v);
      continue;
    }
    const T opk = g.op[k], zk = g.z[k];
    const T* ck = g.col[k];
    const HitArrays<T> hits = s.log.arrays().offset(h0);
    T vz = 0;
    GeometryGrad geo;
    // The geometry loop with or without the absolute sums (one branch per Gaussian and tile).
    auto geometry = [&](auto&& term) {
      if (absgrad)
        return hit_geometry_grad_abs<T, TS>(hits, nh, padded, opk, g.mx[k], g.my[k], g.qa[k], g.qb[k], g.qc[k], x0, y0,
                                            s.suffix.data(), term);
      return hit_geometry_grad<T, TS, false>(hits, nh, padded, opk, g.mx[k], g.my[k], g.qa[k], g.qb[k], g.qc[k], x0, y0,
                                             s.suffix.data(), term);
    };
    if constexpr (kD > 0) {
      // Channels and geometry in one pass of vectors over the hits.
      SmallChannelTerm<T, kD> term(hits.p, s.planar.data(), depth ? s.gdep.data() : nullptr, TS * TS + 1, ck, zk);
      geo = geometry(term);
      term.total(small_vcol, vz);
    } else {
      // Wide (run-time) channel counts: per hit, the channels in vectors (dL/dw_i = g . c_i and the
      // colour gradient sum_p w_i g_p), then the geometry.
      wide_channel_terms<T>(hits.p, hits.gauss, hits.trans, nh, opk, v_out, s.pix.data(), Dout, D, ck, s.vcol.data(),
                            s.partial, s.gc.data());
      for (int64_t h = nh; h < padded; ++h) s.gc[h] = T(0);
      const T* gc = s.gc.data();
      if (depth) {
        WideDepthTerm<T> term{hits.p, gc, s.gdep.data(), zk};
        geo = geometry(term);
        vz = horizontal_sum<T, kGeomLanes<T>>(term.vz);
      } else {
        geo = geometry([gc](int64_t h, auto) { return Lanes<T, kGeomLanes<T>>::load(gc + h); });
      }
    }
    v.vmx = geo.vmx; v.vmy = geo.vmy; v.vqa = geo.vqa; v.vqb = geo.vqb; v.vqc = geo.vqc; v.vo = geo.vo;
    v.vamx = geo.vamx; v.vamy = geo.vamy;
    v.vz = double(vz);
    sink.template gaussian<kD>(rows, e0 + k, g.id[k], v);
  }
}

// Sums the per-intersection buffers into the outputs, entries in increasing order per output row.
template <typename T, typename ParallelFor>
void reduce_entry_buffers(const RasterArgs<T>& a, const EntryBuffers<T>& buf, const RasterGrads<T>& out,
                          ParallelFor&& pf) {
  const int64_t tiles = a.tiles(), D = a.D;
  auto image_begin = [&](int64_t i) { return i < a.I ? a.tile_offsets[i * tiles] : a.M; };
  // Inline (one chunk) when the whole reduction is a fraction of a millisecond: the buffered way
  // runs for renders above kSerialWork, whose reductions can still be tiny, and a region waits a
  // scheduler slice for its second thread under contention. Each output row is one item's alone.
  constexpr int64_t kSerialReduceWork = int64_t(1) << 18;
  auto grain = [&](int64_t rows, int64_t width) {
    if ((a.M + rows) * width < kSerialReduceWork) return std::max<int64_t>(rows, 1);
    const int64_t work = (a.M / std::max<int64_t>(rows, 1) + 1) * width;
    return std::max<int64_t>(1, (int64_t(1) << 16) / work);
  };
  pf(a.I, grain(a.I, 8), [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      for (int64_t e = image_begin(i); e < image_begin(i + 1); ++e) {
        const int64_t in = i * a.N + a.flat_ids[e];
        out.v_means2d[in * 2 + 0] += buf.means2d[e * 2 + 0];
        out.v_means2d[in * 2 + 1] += buf.means2d[e * 2 + 1];
        if (out.v_means2d_abs) {
          out.v_means2d_abs[in * 2 + 0] += buf.means2d_abs[e * 2 + 0];
          out.v_means2d_abs[in * 2 + 1] += buf.means2d_abs[e * 2 + 1];
        }
        for (int j = 0; j < 3; ++j) out.v_conics[in * 3 + j] += buf.conics[e * 3 + j];
        if (a.has_depth()) out.v_depths[in] += buf.depths[e];
      }
      if (out.v_backgrounds)
        for (int64_t t = 0; t < tiles; ++t)
          for (int64_t d = 0; d < D; ++d) out.v_backgrounds[i * D + d] += buf.bg_tiles[(i * tiles + t) * D + d];
    }
  });
  const int64_t rc = a.I / a.Jc;
  if (D > 0)
    pf(a.Jc, grain(a.Jc, D), [&](int64_t begin, int64_t end) {
      for (int64_t j = begin; j < end; ++j)
        for (int64_t e = image_begin(j * rc); e < image_begin((j + 1) * rc); ++e) {
          T* __restrict dst = out.v_colors + (j * a.N + a.flat_ids[e]) * D;
          const T* __restrict src = buf.colors.get() + e * D;
#pragma omp simd
          for (int64_t d = 0; d < D; ++d) dst[d] += src[d];
        }
    });
  const int64_t ro = a.I / a.Jo;
  pf(a.Jo, grain(a.Jo, 1), [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j)
      for (int64_t e = image_begin(j * ro); e < image_begin((j + 1) * ro); ++e)
        out.v_opacities[j * a.N + a.flat_ids[e]] += buf.opacities[e];
  });
}

// Images per direct unit: the smallest group of whole images that owns its colour and opacity rows
// (a multiple of both I / Jc and I / Jo; their lcm divides I since both do).
template <typename T>
inline int64_t images_per_unit(const RasterArgs<T>& a) {
  return std::lcm(a.I / a.Jc, a.I / a.Jo);
}

// v_out [I,H,W,D(+1)], v_alpha [I,H,W]; `threads` is the parallel loop's thread count (it only
// chooses between the direct and the buffered way, which give the same bits). With the forward's
// hit log (its starts checked by hit_log_starts_are_valid) the tiles read their hits from it;
// without, they replay the blend. Both give the same bits. Returns false when a log's pixel did not
// fit its tile (the log is not this forward's; the gradients are then meaningless).
template <typename T, typename ParallelFor>
bool rasterize_backward(const RasterArgs<T>& a, const T* v_out, const T* v_alpha, const RasterGrads<T>& out,
                        int64_t threads, ParallelFor&& pf, const HitLogView<T>* log = nullptr) {
  if (a.I == 0) return true;
  GaussianExtents<T> ext;
  if (!log) ext.compute(a, pf);
  const GaussianExtents<T>* extents = log ? nullptr : &ext;
  const int64_t tiles = a.tiles(), per_unit = images_per_unit(a), units = a.I / per_unit;
  // A backward whose work runs inline anyway (items_grain() covers every item: see kSerialWork)
  // takes the direct way too, as on one thread: the buffered way's entry buffers and reduction
  // would only add work to a render too small for a parallel region.
  const bool direct = threads <= 1 || units >= 4 * threads || a.items_grain() >= a.I * tiles;
  std::atomic<bool> bad_log{false};
  const bool absgrad = out.v_means2d_abs != nullptr;
  dispatch_tile_size(a.tile_size, [&]<int TS>() {
    dispatch_channels(a.D, [&]<int kD>() {
      if (direct) {
        const DirectSink<T> sink{a, out};
        const int64_t grain = std::max<int64_t>(1, a.items_grain() / (per_unit * tiles));
        pf(units, grain, [&](int64_t begin, int64_t end) {
          BackwardScratch<T, TS> s(a.D);
          for (int64_t item = begin * per_unit * tiles; item < end * per_unit * tiles; ++item)
            backward_tile<T, TS, kD>(a, extents, log, item, v_out, v_alpha, s, sink, absgrad);
          if (s.bad_log) bad_log = true;
        });
      } else {
        EntryBuffers<T> buf(a, out.v_backgrounds != nullptr, absgrad);
        const BufferSink<T> sink{a, buf};
        pf(a.I * tiles, a.items_grain(), [&](int64_t begin, int64_t end) {
          BackwardScratch<T, TS> s(a.D);
          for (int64_t item = begin; item < end; ++item)
            backward_tile<T, TS, kD>(a, extents, log, item, v_out, v_alpha, s, sink, absgrad);
          if (s.bad_log) bad_log = true;
        });
        reduce_entry_buffers(a, buf, out, pf);
      }
    });
  });
  return !bad_log.load();
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
