// Front-to-back alpha compositing of D channels per tile (SPEC §2), forward and backward.
// Torch-free templates on raw pointers; the caller passes the parallel loop.
//
// Work items are (image, tile) pairs. Each item writes only its own pixels (forward) or its own
// rows of the per-intersection gradient buffers (backward), so results do not depend on how the
// items are spread over threads; the per-Gaussian sums are then formed in a fixed order.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "cpu/constants.h"
#include "cpu/intersect_cpu.h"

namespace geal_splat {
namespace cpu {

// I images of height x width, N Gaussians per image, D channels (any D >= 1).
// Image i reads colour row i / (I / Jc) of colors [Jc, N, D] and opacity row i / (I / Jo) of
// opacities [Jo, N]; backgrounds [I, D] may be nullptr (zero background).
template <typename T>
struct RasterArgs {
  int64_t I = 0, N = 0, D = 0, Jc = 1, Jo = 1;
  int64_t width = 0, height = 0, tile_size = 16;
  const T* means2d = nullptr;      // [I, N, 2]
  const T* conics = nullptr;       // [I, N, 3]
  const T* colors = nullptr;       // [Jc, N, D]
  const T* opacities = nullptr;    // [Jo, N]
  const T* backgrounds = nullptr;  // [I, D] or nullptr
  const int64_t* tile_offsets = nullptr;  // [I, tiles_y, tiles_x] start of each tile's range
  const int32_t* flat_ids = nullptr;      // [M] Gaussian index n, sorted by (image, tile, depth, n)
  int64_t M = 0;
  int64_t tiles_x() const { return (width + tile_size - 1) / tile_size; }
  int64_t tiles_y() const { return (height + tile_size - 1) / tile_size; }
  int64_t tiles() const { return tiles_x() * tiles_y(); }
  int64_t range_end(int64_t item) const { return item + 1 < I * tiles() ? tile_offsets[item + 1] : M; }
};

// One tile's Gaussians gathered into contiguous arrays (structure of arrays) in blend order.
template <typename T>
struct TileList {
  std::vector<T> mx, my, qa, qb, qc, op, thr, col;
  std::vector<int32_t> id;
  int64_t size = 0;

  void gather(const RasterArgs<T>& a, int64_t image, int64_t begin, int64_t end, bool with_colors) {
    size = end - begin;
    mx.resize(size); my.resize(size); qa.resize(size); qb.resize(size); qc.resize(size);
    op.resize(size); thr.resize(size); id.resize(size);
    if (with_colors) col.resize(size * a.D);
    const int64_t crow = image / (a.I / a.Jc), orow = image / (a.I / a.Jo);
    for (int64_t k = 0; k < size; ++k) {
      const int64_t n = a.flat_ids[begin + k];
      const int64_t in = image * a.N + n;
      id[k] = int32_t(n);
      mx[k] = a.means2d[in * 2 + 0];
      my[k] = a.means2d[in * 2 + 1];
      qa[k] = a.conics[in * 3 + 0];
      qb[k] = a.conics[in * 3 + 1];
      qc[k] = a.conics[in * 3 + 2];
      op[k] = a.opacities[orow * a.N + n];
      thr[k] = T(sigma_threshold(op[k]));
      if (with_colors) {
        const T* src = a.colors + (crow * a.N + n) * a.D;
        std::copy(src, src + a.D, col.data() + k * a.D);
      }
    }
  }
};

// Evaluates Gaussian k of the list at pixel centre (px, py). Returns alpha (clamped) or 0 when
// the Gaussian is skipped there (alpha < 1/255); also returns sigma-side terms for the backward.
template <typename T>
inline T eval_alpha(const TileList<T>& g, int64_t k, T px, T py, T& dx, T& dy, T& gauss) {
  dx = g.mx[k] - px;
  dy = g.my[k] - py;
  gauss = T(0);
  const T sigma = T(0.5) * (g.qa[k] * dx * dx + g.qc[k] * dy * dy) + g.qb[k] * dx * dy;
  if (sigma > g.thr[k]) return T(0);  // cheap reject: alpha < 1/255 for sure
  gauss = std::exp(-sigma);
  const T alpha = std::min(T(kAlphaMax), g.op[k] * gauss);
  if (alpha < T(kAlphaMin)) return T(0);
  return alpha;
}

// Forward outputs: out_colors [I,H,W,D], out_alphas [I,H,W], and when K > 0 topk_ids [I,H,W,K]
// (int32 Gaussian index, -1 where empty) and topk_weights [I,H,W,K] (alpha_i T_i, decreasing,
// ties keep the front-most, 0 where empty).
template <typename T, typename ParallelFor>
void rasterize_forward(const RasterArgs<T>& a, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids,
                       T* topk_weights, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = a.tiles(), ts = a.tile_size, D = a.D;
  pf(a.I * tiles, 1, [&](int64_t begin, int64_t end) {
    TileList<T> g;
    for (int64_t item = begin; item < end; ++item) {
      const int64_t image = item / tiles, t = item % tiles;
      const int64_t x0 = (t % tx) * ts, y0 = (t / tx) * ts;
      const int64_t x1 = std::min(x0 + ts, a.width), y1 = std::min(y0 + ts, a.height);
      g.gather(a, image, a.tile_offsets[item], a.range_end(item), true);
      const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
      for (int64_t y = y0; y < y1; ++y) {
        for (int64_t x = x0; x < x1; ++x) {
          const int64_t pix = (image * a.height + y) * a.width + x;
          T* out = out_colors + pix * D;
          std::fill(out, out + D, T(0));
          int32_t* kid = K > 0 ? topk_ids + pix * K : nullptr;
          T* kw = K > 0 ? topk_weights + pix * K : nullptr;
          if (K > 0) {
            std::fill(kid, kid + K, int32_t(-1));
            std::fill(kw, kw + K, T(0));
          }
          int64_t kcount = 0;
          const T px = T(x) + T(0.5), py = T(y) + T(0.5);
          T trans = T(1);
          for (int64_t k = 0; k < g.size; ++k) {
            T dx, dy, gauss;
            const T alpha = eval_alpha(g, k, px, py, dx, dy, gauss);
            if (alpha == T(0)) continue;
            const T next = trans * (T(1) - alpha);
            if (next < T(kTransmittanceMin)) break;
            const T w = alpha * trans;
            const T* c = g.col.data() + k * D;
#pragma omp simd
            for (int64_t d = 0; d < D; ++d) out[d] += w * c[d];
            if (K > 0 && (kcount < K || w > kw[K - 1])) {
              // Insert after every kept weight >= w: equal weights keep the front-most first.
              int64_t pos = kcount < K ? kcount++ : K - 1;
              while (pos > 0 && kw[pos - 1] < w) {
                kw[pos] = kw[pos - 1];
                kid[pos] = kid[pos - 1];
                --pos;
              }
              kw[pos] = w;
              kid[pos] = g.id[k];
            }
            trans = next;
          }
          if (bg)
            for (int64_t d = 0; d < D; ++d) out[d] += trans * bg[d];
          out_alphas[pix] = T(1) - trans;
        }
      }
    }
  });
}

// Per-intersection gradient buffers written by the backward's tile pass (row e = entry e of
// flat_ids), reduced afterwards into per-Gaussian gradients in a fixed order.
template <typename T>
struct EntryGrads {
  T* v_means2d;    // [M, 2]
  T* v_conics;     // [M, 3]
  T* v_colors;     // [M, D]
  T* v_opacities;  // [M]
  T* v_bg_tiles;   // [I * tiles, D] background gradient per tile (nullptr when no backgrounds)
};

// Backward tile pass. Each pixel's front-to-back list is recomputed exactly as in the forward
// (same clamp, skip and stop rules, same float operations), so T_i is the forward's T_i bit for
// bit; nothing is recovered by dividing T by (1 - alpha). The suffix sums run in double.
// v_out [I,H,W,D], v_alpha [I,H,W]. All EntryGrads buffers must be zero on entry.
template <typename T, typename ParallelFor>
void rasterize_backward_tiles(const RasterArgs<T>& a, const T* v_out, const T* v_alpha, const EntryGrads<T>& eg,
                              ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = a.tiles(), ts = a.tile_size, D = a.D;
  pf(a.I * tiles, 1, [&](int64_t begin, int64_t end) {
    TileList<T> g;
    std::vector<int64_t> hit_k;
    std::vector<T> hit_alpha, hit_T;
    for (int64_t item = begin; item < end; ++item) {
      const int64_t image = item / tiles, t = item % tiles;
      const int64_t x0 = (t % tx) * ts, y0 = (t / tx) * ts;
      const int64_t x1 = std::min(x0 + ts, a.width), y1 = std::min(y0 + ts, a.height);
      const int64_t e0 = a.tile_offsets[item];
      g.gather(a, image, e0, a.range_end(item), true);
      hit_k.resize(g.size); hit_alpha.resize(g.size); hit_T.resize(g.size);
      const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
      T* vbg = eg.v_bg_tiles ? eg.v_bg_tiles + item * D : nullptr;
      for (int64_t y = y0; y < y1; ++y) {
        for (int64_t x = x0; x < x1; ++x) {
          const int64_t pix = (image * a.height + y) * a.width + x;
          const T px = T(x) + T(0.5), py = T(y) + T(0.5);
          // Forward replay: which Gaussians contributed, with their alpha and T.
          int64_t hits = 0;
          T trans = T(1);
          for (int64_t k = 0; k < g.size; ++k) {
            T dx, dy, gauss;
            const T alpha = eval_alpha(g, k, px, py, dx, dy, gauss);
            if (alpha == T(0)) continue;
            const T next = trans * (T(1) - alpha);
            if (next < T(kTransmittanceMin)) break;
            hit_k[hits] = k; hit_alpha[hits] = alpha; hit_T[hits] = trans;
            ++hits;
            trans = next;
          }
          const T* gout = v_out + pix * D;
          const double g_alpha = double(v_alpha[pix]);
          const double t_final = double(trans);
          double g_bg = 0;
          if (bg) {
            for (int64_t d = 0; d < D; ++d) g_bg += double(gout[d]) * double(bg[d]);
            for (int64_t d = 0; d < D; ++d) vbg[d] += gout[d] * trans;
          }
          // suffix = sum_{j > i} (g . c_j) w_j + T_final (g . bg) - g_alpha T_final
          double suffix = t_final * g_bg - g_alpha * t_final;
          for (int64_t h = hits - 1; h >= 0; --h) {
            const int64_t k = hit_k[h];
            const T alpha = hit_alpha[h], Ti = hit_T[h];
            const T w = alpha * Ti;
            const T* c = g.col.data() + k * D;
            T* vc = eg.v_colors + (e0 + k) * D;
            T gc = 0;
#pragma omp simd reduction(+ : gc)
            for (int64_t d = 0; d < D; ++d) {
              gc += gout[d] * c[d];
              vc[d] += gout[d] * w;
            }
            const double v_a = double(Ti) * double(gc) - suffix / (1.0 - double(alpha));
            suffix += double(gc) * double(w);
            T dx, dy, gauss;
            eval_alpha(g, k, px, py, dx, dy, gauss);
            const T raw = g.op[k] * gauss;
            if (!(raw <= T(kAlphaMax))) continue;  // clamped: alpha does not depend on o or sigma
            eg.v_opacities[e0 + k] += T(v_a * double(gauss));
            const T v_sigma = T(-v_a * double(raw));
            T* vm = eg.v_means2d + (e0 + k) * 2;
            vm[0] += v_sigma * (g.qa[k] * dx + g.qb[k] * dy);
            vm[1] += v_sigma * (g.qb[k] * dx + g.qc[k] * dy);
            T* vq = eg.v_conics + (e0 + k) * 3;
            vq[0] += v_sigma * T(0.5) * dx * dx;
            vq[1] += v_sigma * dx * dy;
            vq[2] += v_sigma * T(0.5) * dy * dy;
          }
        }
      }
    }
  });
}

// Reduction of the per-intersection buffers into per-Gaussian gradients. Entries are visited in
// increasing order within each output row group, so the sums are deterministic and independent of
// the thread count. Outputs must be zero on entry: v_means2d [I,N,2], v_conics [I,N,3],
// v_colors [Jc,N,D], v_opacities [Jo,N], v_backgrounds [I,D] (or nullptr).
template <typename T, typename ParallelFor>
void rasterize_backward_reduce(const RasterArgs<T>& a, const EntryGrads<T>& eg, T* v_means2d, T* v_conics,
                               T* v_colors, T* v_opacities, T* v_backgrounds, ParallelFor&& pf) {
  const int64_t tiles = a.tiles(), D = a.D;
  auto image_begin = [&](int64_t i) { return i < a.I ? a.tile_offsets[i * tiles] : a.M; };
  pf(a.I, 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      for (int64_t e = image_begin(i); e < image_begin(i + 1); ++e) {
        const int64_t in = i * a.N + a.flat_ids[e];
        v_means2d[in * 2 + 0] += eg.v_means2d[e * 2 + 0];
        v_means2d[in * 2 + 1] += eg.v_means2d[e * 2 + 1];
        for (int j = 0; j < 3; ++j) v_conics[in * 3 + j] += eg.v_conics[e * 3 + j];
      }
      if (v_backgrounds)
        for (int64_t t = 0; t < tiles; ++t)
          for (int64_t d = 0; d < D; ++d) v_backgrounds[i * D + d] += eg.v_bg_tiles[(i * tiles + t) * D + d];
    }
  });
  const int64_t rc = a.I / a.Jc;
  pf(a.Jc, 1, [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j)
      for (int64_t e = image_begin(j * rc); e < image_begin((j + 1) * rc); ++e) {
        T* dst = v_colors + (j * a.N + a.flat_ids[e]) * D;
        const T* src = eg.v_colors + e * D;
#pragma omp simd
        for (int64_t d = 0; d < D; ++d) dst[d] += src[d];
      }
  });
  const int64_t ro = a.I / a.Jo;
  pf(a.Jo, 1, [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j)
      for (int64_t e = image_begin(j * ro); e < image_begin((j + 1) * ro); ++e)
        v_opacities[j * a.N + a.flat_ids[e]] += eg.v_opacities[e];
  });
}

}  // namespace cpu
}  // namespace geal_splat
