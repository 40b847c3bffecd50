// Front-to-back alpha compositing of D channels (+ depth) per tile (SPEC §2): the forward pass.
// Torch-free templates on raw pointers; the caller passes the parallel loop.
//
// Work items are (image, tile) pairs. Each item writes only its own pixels, so the result does not
// depend on how the items are spread over threads.
#pragma once

#include <algorithm>
#include <cstdint>
#include <vector>

#include "cpu/aligned_allocator.h"
#include "cpu/channels.h"
#include "cpu/hit_log.h"
#include "cpu/raster_args.h"
#include "cpu/tile_list.h"
#include "cpu/tile_traversal.h"

namespace geal_splat {
namespace cpu {
inline namespace GEAL_SPLAT_ISA_NS {

// Keeps the K largest weights of a pixel in decreasing order: a new weight goes after every kept
// weight >= it, so equal weights keep the front-most first.
template <typename T>
inline void topk_insert(T* kw, int32_t* kid, int32_t& count, int64_t K, T w, int32_t id) {
  if (count >= K && !(w > kw[K - 1])) return;
  int64_t pos = count < K ? count++ : K - 1;
  while (pos > 0 && kw[pos - 1] < w) {
    kw[pos] = kw[pos - 1];
    kid[pos] = kid[pos - 1];
    --pos;
  }
  kw[pos] = w;
  kid[pos] = id;
}

// Channel counts up to this many (and a compile-time kD <= 4) accumulate by rows without top-K (see
// RowAccumulator). Per row vector that is D vector FMAs however few of its lanes hit, against a
// compaction and D / W FMAs plus a scalar tail per hit from the hit list: rows win for few channels
// (5 to 15 channels, all tail, ran about 1.6x slower than 4 on the hit list), hits for many, and the
// crossing moves with the lanes of a row. Measured on the AMD EPYC (scene (b) with D channels, old
// and new builds alternating): AVX2 rows were faster up to D = 24 (D = 17: 1.66 -> 1.37 ms) and
// slower at 32 (planar rows of 33 KB, past the L1 cache); SSE2 rows won at D = 13 and lost at 16.
// AVX-512, on the AMD EPYC of family 26 (Zen 5, 48 KB L1): rows faster from 17 to 31 channels (D = 17:
// 0.73 -> 0.61 ms, 20: 0.80 -> 0.64, 31: 0.94 -> 0.80), slower at 32 (0.68 -> 0.80), where the hit
// list has two whole vectors and no tail.
constexpr int64_t kRowModeMaxChannels = GEAL_SPLAT_ISA_LEVEL == 3 ? 31 : GEAL_SPLAT_ISA_LEVEL == 2 ? 24 : 14;

// Writes a row-mode tile (planar accumulator [D (+ depth), TS * TS], see RowAccumulator) to the
// interleaved outputs: a channel loop (compile-time for kD > 0) over each image row's contiguous
// pixels, and the background and depth tests hoisted out of it (the per-pixel loop over a run-time D
// was a sixth of the 2048-Gaussian forward's compositing time outside the blend).
template <typename T, int TS, int kD>
void write_planar_tile(const RasterArgs<T>& a, const T* planar, const TileState<T, TS>& st, int64_t image, int64_t x0,
                       int64_t y0, int64_t tw, int64_t th, const T* bg, T* out_colors, T* out_alphas) {
  const bool depth = a.has_depth();
  const int64_t nd = kD > 0 ? kD : a.D;
  const int64_t Dout = nd + (depth ? 1 : 0);
  for (int64_t ly = 0; ly < th; ++ly) {
    const int64_t pix0 = image_pixel<TS>(image, a.height, a.width, x0, y0, ly * TS);
    T* o = out_colors + pix0 * Dout;
    T* oa = out_alphas + pix0;
    const T* row = planar + ly * TS;
    if (!bg && !depth) {
      for (int64_t lx = 0; lx < tw; ++lx) {
        for (int64_t d = 0; d < nd; ++d) o[lx * nd + d] = row[d * TS * TS + lx];
        oa[lx] = T(1) - st.final_trans(ly * TS + lx);
      }
      continue;
    }
    for (int64_t lx = 0; lx < tw; ++lx) {
      const T trans = st.final_trans(ly * TS + lx), alpha = T(1) - trans;
      T* op = o + lx * Dout;
      for (int64_t d = 0; d < nd; ++d) op[d] = row[d * TS * TS + lx] + (bg ? trans * bg[d] : T(0));
      if (depth) {
        const T dsum = row[nd * TS * TS + lx];
        op[nd] = a.expected_depth ? dsum / std::max(alpha, T(kExpectedDepthMinAlpha)) : dsum;
      }
      oa[lx] = alpha;
    }
  }
}

// Writes a tile that no Gaussian touches: transmittance 1 at every pixel, so the colours are the
// background (0 without one), alpha and depth 0, and the top-K lists empty. The same values, bit for
// bit, as the blend's own write-out (0 + 1 * bg, 1 - 1, 0 / max(0, eps)), without its accumulator
// fill and copy: about half the tiles of an object's view are empty (21 of 49 in scene (b), 2201 of
// 4704 in the GEAL batch), and with 64 channels their accumulators were 73 KB of stores each.
template <typename T, int TS>
void write_empty_tile(const RasterArgs<T>& a, int64_t image, int64_t x0, int64_t y0, int64_t tw, int64_t th,
                      const T* bg, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids, T* topk_weights) {
  const int64_t D = a.D, Dout = a.out_channels();
  // With a background, the tile's first pixel gets the values (depth channel 0) and every other
  // pixel a copy of it; without one, each image row of the tile is a run of tw * Dout zeros.
  T* const first = out_colors + image_pixel<TS>(image, a.height, a.width, x0, y0, 0) * Dout;
  if (bg) {
    for (int64_t d = 0; d < D; ++d) first[d] = T(0) + T(1) * bg[d];
    if (Dout > D) first[D] = T(0);
  }
  for (int64_t ly = 0; ly < th; ++ly) {
    const int64_t pix0 = image_pixel<TS>(image, a.height, a.width, x0, y0, ly * TS);
    T* o = out_colors + pix0 * Dout;
    if (bg) {
      for (int64_t lx = ly == 0 ? 1 : 0; lx < tw; ++lx) std::copy(first, first + Dout, o + lx * Dout);
    } else {
      std::fill(o, o + tw * Dout, T(0));
    }
    std::fill(out_alphas + pix0, out_alphas + pix0 + tw, T(0));
    if (K > 0) {
      std::fill(topk_ids + pix0 * K, topk_ids + (pix0 + tw) * K, int32_t(-1));
      std::fill(topk_weights + pix0 * K, topk_weights + (pix0 + tw) * K, T(0));
    }
  }
}

// One tile size (TS) and channel count class (kD, see channels.h) of the forward.
template <typename T, int TS, int kD, typename ParallelFor>
void rasterize_forward_impl(const RasterArgs<T>& a, const GaussianExtents<T>& ext, int64_t K, T* out_colors,
                            T* out_alphas, int32_t* topk_ids, T* topk_weights, HitLogBuilder<T>* log,
                            ParallelFor&& pf) {
  const int64_t D = a.D, Dout = a.out_channels();
  const bool depth = a.has_depth();
  pf(a.I * a.tiles(), a.items_grain(), [&](int64_t begin, int64_t end) {
    TileList<T> g;
    TileState<T, TS> st;
    HitStorage<T> storage;
    storage.ensure(kHitCapacity<TS>);
    // With a log, the blend writes its hits straight into the chunk's log (entry starts relative
    // to the chunk), and the channels read them from there.
    typename HitLogBuilder<T>::Chunk* chunk = log ? log->open(begin) : nullptr;
    std::vector<int32_t> kcount(TS * TS);
    std::vector<int64_t> pix(TS * TS);
    // Tile-local accumulator [TS * TS, Dp] with 64-byte rows: the image rows of a wide render are
    // neither aligned nor contiguous, and the per-hit loads and stores would straddle cache lines.
    // Row mode (see RowAccumulator) uses the planar accumulator instead.
    const bool row_mode = K == 0 && (kD > 0 || D <= kRowModeMaxChannels);
    const int64_t nd = kD > 0 ? kD : D;
    const int64_t Dp = kD > 0 ? kD : (D + kBlock<T> - 1) / kBlock<T> * kBlock<T>;
    std::vector<T, AlignedAllocator<T>> acc(row_mode ? 0 : TS * TS * Dp), accd(row_mode ? 0 : TS * TS);
    std::vector<T, AlignedAllocator<T>> planar(row_mode ? (nd + 1) * TS * TS : 0);
    for (int64_t item = begin; item < end; ++item) {
      const auto [image, x0, y0, tw, th] = a.tile_rect(item);
      const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
      if (a.tile_is_empty(item)) {
        write_empty_tile<T, TS>(a, image, x0, y0, tw, th, bg, K, out_colors, out_alphas, topk_ids, topk_weights);
        if (chunk && !log->add(0)) chunk = nullptr;  // the item's (empty) share of the log
        continue;
      }
      g.gather(a, &ext, image, a.tile_offsets[item], a.range_end(item), x0, y0, tw, th);
      st.reset(tw, th);
      if (row_mode) {
        std::fill(planar.begin(), planar.end(), T(0));
      } else {
        std::fill(acc.begin(), acc.begin() + (th * TS) * Dp, T(0));
        std::fill(accd.begin(), accd.end(), T(0));
      }
      if (!row_mode)
        for (int64_t ly = 0; ly < th; ++ly)
          for (int64_t lx = 0; lx < tw; ++lx) {
            const int64_t p = ly * TS + lx;
            pix[p] = image_pixel<TS>(image, a.height, a.width, x0, y0, p);
            if (K > 0) {
              std::fill(topk_ids + pix[p] * K, topk_ids + (pix[p] + 1) * K, int32_t(-1));
              std::fill(topk_weights + pix[p] * K, topk_weights + (pix[p] + 1) * K, T(0));
              kcount[p] = 0;
            }
          }
      const T px0 = T(x0) + T(0.5), py0 = T(y0) + T(0.5);
      const int64_t e0 = a.tile_offsets[item];
      const int64_t item_hits0 = chunk ? chunk->size : 0;
      int64_t k = 0;
      for (; k < g.size && st.live > 0; ++k) {
        HitArrays<T> hits = storage.arrays();
        if (chunk) {
          chunk->hits->ensure(chunk->size + kHitCapacity<TS>, chunk->size);
          hits = chunk->hits->arrays().offset(chunk->size);
          log->entry_start()[e0 + k] = chunk->size;
        }
        if (row_mode) {
          const RowAccumulator<T, TS, kD> rows{chunk != nullptr, planar.data(), g.col[k], g.z[k], depth, nd};
          const int64_t nh = blend_gaussian<T, TS>(g, k, px0, py0, st, hits, rows);
          if (chunk) chunk->size += nh;
          continue;
        }
        const int64_t nh = blend_gaussian<T, TS>(g, k, px0, py0, st, hits);
        if (chunk) chunk->size += nh;
        const T opk = g.op[k], zk = g.z[k];
        const T* ck = g.col[k];
        for (int64_t h = 0; h < nh; ++h) {
          const int64_t p = hits.p[h];
          const T w = hit_alpha(opk, hits.gauss[h]) * hits.trans[h];
          if (D > 0) channels_axpy<T, kD>(acc.data() + p * Dp, ck, w, D);
          if (depth) accd[p] += w * zk;
          if (K > 0) topk_insert(topk_weights + pix[p] * K, topk_ids + pix[p] * K, kcount[p], K, w, g.id[k]);
        }
      }
      if (chunk) {
        for (; k < g.size; ++k) log->entry_start()[e0 + k] = chunk->size;  // after the tile went opaque
        if (!log->add(chunk->size - item_hits0)) chunk = nullptr;
      }
      if (row_mode) {
        write_planar_tile<T, TS, kD>(a, planar.data(), st, image, x0, y0, tw, th, bg, out_colors, out_alphas);
        continue;
      }
      for (int64_t ly = 0; ly < th; ++ly)
        for (int64_t lx = 0; lx < tw; ++lx) {
          const int64_t p = ly * TS + lx;
          const T trans = st.final_trans(p), alpha = T(1) - trans;
          T* o = out_colors + pix[p] * Dout;
          const T* src = acc.data() + p * Dp;
          if (bg) {
            for (int64_t d = 0; d < D; ++d) o[d] = src[d] + trans * bg[d];
          } else {
            std::copy(src, src + D, o);
          }
          if (depth) o[D] = a.expected_depth ? accd[p] / std::max(alpha, T(kExpectedDepthMinAlpha)) : accd[p];
          out_alphas[pix[p]] = alpha;
        }
    }
  });
}

// Forward outputs: out_colors [I,H,W,D(+1)], out_alphas [I,H,W], and when K > 0 topk_ids [I,H,W,K]
// (int32 Gaussian index, -1 where empty) and topk_weights [I,H,W,K] (alpha_i T_i, decreasing,
// ties keep the front-most, 0 where empty). With a log builder, the hits are collected for the
// backward (the caller allocates and calls log->write() afterwards unless it overflowed).
template <typename T, typename ParallelFor>
void rasterize_forward(const RasterArgs<T>& a, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids,
                       T* topk_weights, ParallelFor&& pf, HitLogBuilder<T>* log = nullptr) {
  GaussianExtents<T> ext;
  ext.compute(a, pf);
  dispatch_tile_size(a.tile_size, [&]<int TS>() {
    dispatch_channels(a.D, [&]<int kD>() {
      rasterize_forward_impl<T, TS, kD>(a, ext, K, out_colors, out_alphas, topk_ids, topk_weights, log, pf);
    });
  });
}

}  // namespace GEAL_SPLAT_ISA_NS
}  // namespace cpu
}  // namespace geal_splat
