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
  // (image, tile) items per parallel chunk, from the average work of an item (list length x pixels):
  // small renders run inline, since a parallel region costs more than they do.
  int64_t items_grain() const {
    const int64_t items = std::max<int64_t>(I * tiles(), 1);
    const int64_t work = (M / items + 1) * tile_size * tile_size * (D + 4);
    return std::max<int64_t>(1, (int64_t(1) << 18) / work);
  }
  // Output rows (images or colour rows) per chunk of the gradient reduction.
  int64_t rows_grain(int64_t rows) const {
    const int64_t work = (M / std::max<int64_t>(rows, 1) + 1) * (D + 6);
    return std::max<int64_t>(1, (int64_t(1) << 16) / work);
  }
};

// One tile's Gaussians gathered into contiguous arrays (structure of arrays) in blend order,
// with each Gaussian's pixel box inside the tile (from the same conservative extent as the binning).
template <typename T>
struct TileList {
  std::vector<T> mx, my, qa, qb, qc, op, thr, col;
  std::vector<int32_t> id;
  std::vector<int32_t> box;  // [size, 4]: x0, x1, y0, y1 tile-local inclusive; x0 > x1 when empty
  int64_t size = 0;

  void gather(const RasterArgs<T>& a, int64_t image, int64_t begin, int64_t end, int64_t tx0, int64_t ty0,
              int64_t tw, int64_t th) {
    size = end - begin;
    mx.resize(size); my.resize(size); qa.resize(size); qb.resize(size); qc.resize(size);
    op.resize(size); thr.resize(size); id.resize(size); box.resize(size * 4);
    col.resize(size * a.D);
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
      const double L = sigma_threshold(op[k]);
      thr[k] = T(L);
      double rx, ry;
      int64_t x0, x1, y0, y1;
      int32_t* b = box.data() + k * 4;
      if (conic_extent(qa[k], qb[k], qc[k], L, rx, ry) && pixel_range(mx[k], rx, tx0, tx0 + tw - 1, x0, x1) &&
          pixel_range(my[k], ry, ty0, ty0 + th - 1, y0, y1)) {
        b[0] = int32_t(x0 - tx0); b[1] = int32_t(x1 - tx0); b[2] = int32_t(y0 - ty0); b[3] = int32_t(y1 - ty0);
      } else {
        b[0] = 1; b[1] = 0; b[2] = 1; b[3] = 0;
      }
      const T* src = a.colors + (crow * a.N + n) * a.D;
      std::copy(src, src + a.D, col.data() + k * a.D);
    }
  }
};

// One contribution of Gaussian k (tile list position) to tile pixel p, recorded by the backward's
// forward replay in blend order: trans is T_i (before this Gaussian), gauss = exp(-sigma).
template <typename T>
struct Contribution {
  int32_t k;
  int32_t p;
  T gauss;
  T trans;
};

// Shared tile traversal: Gaussians front to back, each over the pixels of its box only; per-pixel
// transmittance and a "done" flag implement the stop rule exactly as a per-pixel loop would.
// on_hit(k, p, alpha, gauss, trans) is called for every blended (Gaussian, pixel) pair in order.
// The per-Gaussian constants are held in locals: the uint8_t stores to done[] may alias anything,
// so the compiler would otherwise reload them from the tile list for every pixel. The arithmetic
// is shared by forward and backward, so they agree bit for bit.
template <typename T, typename OnHit>
inline void traverse_tile(const TileList<T>& g, int64_t x0, int64_t y0, int64_t tw, int64_t th, T* trans,
                          uint8_t* done, OnHit&& on_hit) {
  const int64_t npix = tw * th;
  std::fill(trans, trans + npix, T(1));
  std::fill(done, done + npix, uint8_t(0));
  int64_t ndone = 0;
  const T* __restrict gmx = g.mx.data();
  const T* __restrict gmy = g.my.data();
  const T* __restrict gqa = g.qa.data();
  const T* __restrict gqb = g.qb.data();
  const T* __restrict gqc = g.qc.data();
  const T* __restrict gop = g.op.data();
  const T* __restrict gthr = g.thr.data();
  const int32_t* __restrict gbox = g.box.data();
  for (int64_t k = 0; k < g.size && ndone < npix; ++k) {
    const int32_t* b = gbox + k * 4;
    const int64_t bx0 = b[0], bx1 = b[1], by0 = b[2], by1 = b[3];
    const T mx = gmx[k], my = gmy[k], qa = gqa[k], qb = gqb[k], qc = gqc[k], op = gop[k], thr = gthr[k];
    for (int64_t ly = by0; ly <= by1; ++ly) {
      const T py = T(y0 + ly) + T(0.5);
      const T dy = my - py;
      const int64_t row = ly * tw;
      for (int64_t lx = bx0; lx <= bx1; ++lx) {
        const int64_t p = row + lx;
        if (done[p]) continue;
        const T dx = mx - (T(x0 + lx) + T(0.5));
        const T sigma = T(0.5) * (qa * dx * dx + qc * dy * dy) + qb * dx * dy;
        if (sigma > thr) continue;  // cheap reject: alpha < 1/255 for sure
        const T gauss = std::exp(-sigma);
        const T alpha = std::min(T(kAlphaMax), op * gauss);
        if (alpha < T(kAlphaMin)) continue;
        const T tr = trans[p];
        const T next = tr * (T(1) - alpha);
        if (next < T(kTransmittanceMin)) {
          done[p] = 1;
          ++ndone;
          continue;
        }
        on_hit(k, p, alpha, gauss, tr);
        trans[p] = next;
      }
    }
  }
}

// Offsets of a tile's pixels in the [I, H, W] image grid, so the blend loops need no division.
inline void tile_pixel_offsets(int64_t image, int64_t height, int64_t width, int64_t x0, int64_t y0, int64_t tw,
                               int64_t th, int64_t* pix) {
  for (int64_t ly = 0; ly < th; ++ly)
    for (int64_t lx = 0; lx < tw; ++lx) pix[ly * tw + lx] = (image * height + y0 + ly) * width + x0 + lx;
}

// out[d] += w * c[d] for d < D (no aliasing, so it vectorises without run-time checks).
template <typename T>
inline void axpy(T* __restrict out, const T* __restrict c, T w, int64_t D) {
#pragma omp simd
  for (int64_t d = 0; d < D; ++d) out[d] += w * c[d];
}

// Returns g . c and adds w * g to vc (no aliasing, so it vectorises without run-time checks).
template <typename T>
inline T dot_and_axpy(const T* __restrict g, const T* __restrict c, T* __restrict vc, T w, int64_t D) {
  T gc = 0;
#pragma omp simd reduction(+ : gc)
  for (int64_t d = 0; d < D; ++d) {
    gc += g[d] * c[d];
    vc[d] += g[d] * w;
  }
  return gc;
}

// Forward outputs: out_colors [I,H,W,D], out_alphas [I,H,W], and when K > 0 topk_ids [I,H,W,K]
// (int32 Gaussian index, -1 where empty) and topk_weights [I,H,W,K] (alpha_i T_i, decreasing,
// ties keep the front-most, 0 where empty).
template <typename T, typename ParallelFor>
void rasterize_forward(const RasterArgs<T>& a, int64_t K, T* out_colors, T* out_alphas, int32_t* topk_ids,
                       T* topk_weights, ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = a.tiles(), ts = a.tile_size, D = a.D;
  pf(a.I * tiles, a.items_grain(), [&](int64_t begin, int64_t end) {
    TileList<T> g;
    std::vector<T> trans(ts * ts);
    std::vector<uint8_t> done(ts * ts);
    std::vector<int32_t> kcount(ts * ts);
    std::vector<int64_t> pixoff(ts * ts);
    // Tile-local [pixels, D] accumulator: contiguous and cache resident, unlike the image rows.
    std::vector<T> acc(ts * ts * D);
    for (int64_t item = begin; item < end; ++item) {
      const int64_t image = item / tiles, t = item % tiles;
      const int64_t x0 = (t % tx) * ts, y0 = (t / tx) * ts;
      const int64_t tw = std::min(ts, a.width - x0), th = std::min(ts, a.height - y0);
      const int64_t npix = tw * th;
      g.gather(a, image, a.tile_offsets[item], a.range_end(item), x0, y0, tw, th);
      tile_pixel_offsets(image, a.height, a.width, x0, y0, tw, th, pixoff.data());
      std::fill(acc.begin(), acc.begin() + npix * D, T(0));
      if (K > 0) {
        for (int64_t p = 0; p < npix; ++p) {
          const int64_t pix = pixoff[p];
          std::fill(topk_ids + pix * K, topk_ids + (pix + 1) * K, int32_t(-1));
          std::fill(topk_weights + pix * K, topk_weights + (pix + 1) * K, T(0));
        }
        std::fill(kcount.begin(), kcount.end(), 0);
      }
      T* accp = acc.data();
      const T* colp = g.col.data();
      traverse_tile(g, x0, y0, tw, th, trans.data(), done.data(), [&](int64_t k, int64_t p, T alpha, T, T tr) {
        const T w = alpha * tr;
        axpy(accp + p * D, colp + k * D, w, D);
        if (K > 0) {
          const int64_t pix = pixoff[p];
          T* kw = topk_weights + pix * K;
          int32_t* kid = topk_ids + pix * K;
          int32_t& cnt = kcount[p];
          if (cnt < K || w > kw[K - 1]) {
            // Insert after every kept weight >= w: equal weights keep the front-most first.
            int64_t pos = cnt < K ? cnt++ : K - 1;
            while (pos > 0 && kw[pos - 1] < w) {
              kw[pos] = kw[pos - 1];
              kid[pos] = kid[pos - 1];
              --pos;
            }
            kw[pos] = w;
            kid[pos] = g.id[k];
          }
        }
      });
      const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
      for (int64_t p = 0; p < npix; ++p) {
        const int64_t pix = pixoff[p];
        T* out = out_colors + pix * D;
        const T* src = accp + p * D;
        if (bg) {
          for (int64_t d = 0; d < D; ++d) out[d] = src[d] + trans[p] * bg[d];
        } else {
          std::copy(src, src + D, out);
        }
        out_alphas[pix] = T(1) - trans[p];
      }
    }
  });
}

// Per-intersection gradient buffers written by the backward's tile pass (row e = entry e of
// flat_ids; every row is written exactly once, so they need no zeroing), reduced afterwards into
// per-Gaussian gradients in a fixed order.
template <typename T>
struct EntryGrads {
  T* v_means2d;    // [M, 2]
  T* v_conics;     // [M, 3]
  T* v_colors;     // [M, D]
  T* v_opacities;  // [M]
  T* v_bg_tiles;   // [I * tiles, D] background gradient per tile (nullptr when no backgrounds)
  // When set (only valid with one colour row per image, Jc == I): the tile pass adds the colour
  // gradients straight into this zeroed [I, N, D] output instead of v_colors, running each image's
  // tiles in order on one thread. Each Gaussian has at most one entry per tile, so the sum per
  // Gaussian is formed in the same (tile) order as the reduction would form it: same bits, without
  // the [M, D] buffer (the largest allocation of a wide feature backward) and its second pass.
  T* direct_colors = nullptr;
};

// Backward tile pass. The forward is replayed exactly (same traversal, clamp, skip and stop rules,
// same float operations), recording every contribution with its T_i, so T_i is the forward's T_i
// bit for bit: nothing is recovered by dividing T by (1 - alpha). The contributions are then
// walked back to front with per-pixel suffix sums in double.
// v_out [I,H,W,D], v_alpha [I,H,W].
template <typename T, typename ParallelFor>
void rasterize_backward_tiles(const RasterArgs<T>& a, const T* v_out, const T* v_alpha, const EntryGrads<T>& eg,
                              ParallelFor&& pf) {
  const int64_t tx = a.tiles_x(), tiles = a.tiles(), ts = a.tile_size, D = a.D;
  const bool direct = eg.direct_colors != nullptr;
  // Direct colour accumulation parallelises over whole images, the buffered path over tiles.
  const int64_t units = direct ? a.I : a.I * tiles, per_unit = direct ? tiles : 1;
  const int64_t grain = std::max<int64_t>(1, a.items_grain() / per_unit);
  pf(units, grain, [&](int64_t begin, int64_t end) {
    TileList<T> g;
    std::vector<T> trans(ts * ts), vcol(D);
    std::vector<uint8_t> done(ts * ts);
    std::vector<double> suffix(ts * ts), cxs(ts * ts), cys(ts * ts);
    std::vector<int64_t> pixoff(ts * ts);
    std::vector<Contribution<T>> log;
    log.reserve(4096);
    for (int64_t item = begin * per_unit; item < end * per_unit; ++item) {
      const int64_t image = item / tiles, t = item % tiles;
      const int64_t x0 = (t % tx) * ts, y0 = (t / tx) * ts;
      const int64_t tw = std::min(ts, a.width - x0), th = std::min(ts, a.height - y0);
      const int64_t e0 = a.tile_offsets[item];
      g.gather(a, image, e0, a.range_end(item), x0, y0, tw, th);
      tile_pixel_offsets(image, a.height, a.width, x0, y0, tw, th, pixoff.data());
      for (int64_t ly = 0; ly < th; ++ly)
        for (int64_t lx = 0; lx < tw; ++lx) {
          cxs[ly * tw + lx] = double(x0 + lx) + 0.5;
          cys[ly * tw + lx] = double(y0 + ly) + 0.5;
        }
      log.clear();
      traverse_tile(g, x0, y0, tw, th, trans.data(), done.data(), [&](int64_t k, int64_t p, T, T gauss, T tr) {
        log.push_back({int32_t(k), int32_t(p), gauss, tr});
      });
      const T* bg = a.backgrounds ? a.backgrounds + image * D : nullptr;
      T* vbg = eg.v_bg_tiles ? eg.v_bg_tiles + item * D : nullptr;
      if (vbg) std::fill(vbg, vbg + D, T(0));
      // suffix_p = sum_{j > i} (g . c_j) w_j + T_final (g . bg) - g_alpha T_final
      for (int64_t p = 0; p < tw * th; ++p) {
        const int64_t pix = pixoff[p];
        const T* gout = v_out + pix * D;
        double g_bg = 0;
        if (bg) {
          for (int64_t d = 0; d < D; ++d) {
            g_bg += double(gout[d]) * double(bg[d]);
            vbg[d] += gout[d] * trans[p];
          }
        }
        suffix[p] = double(trans[p]) * (g_bg - double(v_alpha[pix]));
      }
      // Walk the contributions back to front; they are grouped by Gaussian (blend order).
      int64_t pos = int64_t(log.size()) - 1;
      for (int64_t k = g.size - 1; k >= 0; --k) {
        std::fill(vcol.begin(), vcol.end(), T(0));
        double vo = 0, vmx = 0, vmy = 0, vqa = 0, vqb = 0, vqc = 0;
        const T* c = g.col.data() + k * D;
        const T opk = g.op[k];
        const double mxk = double(g.mx[k]), myk = double(g.my[k]);
        const double qak = double(g.qa[k]), qbk = double(g.qb[k]), qck = double(g.qc[k]);
        for (; pos >= 0 && log[pos].k == k; --pos) {
          const Contribution<T>& h = log[pos];
          const int64_t pix = pixoff[h.p];
          const T* gout = v_out + pix * D;
          const T raw = opk * h.gauss;
          const T alpha = std::min(T(kAlphaMax), raw);
          const T w = alpha * h.trans;
          const T gc = dot_and_axpy(gout, c, vcol.data(), w, D);
          const double v_a = double(h.trans) * double(gc) - suffix[h.p] / (1.0 - double(alpha));
          suffix[h.p] += double(gc) * double(w);
          if (!(raw <= T(kAlphaMax))) continue;  // clamped: alpha does not depend on o or sigma
          vo += v_a * double(h.gauss);
          const double v_sigma = -v_a * double(raw);
          const double dx = mxk - cxs[h.p];
          const double dy = myk - cys[h.p];
          vmx += v_sigma * (qak * dx + qbk * dy);
          vmy += v_sigma * (qbk * dx + qck * dy);
          vqa += v_sigma * 0.5 * dx * dx;
          vqb += v_sigma * dx * dy;
          vqc += v_sigma * 0.5 * dy * dy;
        }
        const int64_t e = e0 + k;
        if (direct) {
          T* __restrict dst = eg.direct_colors + (image * a.N + g.id[k]) * D;
          const T* __restrict src = vcol.data();
#pragma omp simd
          for (int64_t d = 0; d < D; ++d) dst[d] += src[d];
        } else {
          std::copy(vcol.begin(), vcol.end(), eg.v_colors + e * D);
        }
        eg.v_opacities[e] = T(vo);
        eg.v_means2d[e * 2 + 0] = T(vmx);
        eg.v_means2d[e * 2 + 1] = T(vmy);
        eg.v_conics[e * 3 + 0] = T(vqa);
        eg.v_conics[e * 3 + 1] = T(vqb);
        eg.v_conics[e * 3 + 2] = T(vqc);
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
  pf(a.I, a.rows_grain(a.I), [&](int64_t begin, int64_t end) {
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
  if (!eg.direct_colors) pf(a.Jc, a.rows_grain(a.Jc), [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j)
      for (int64_t e = image_begin(j * rc); e < image_begin((j + 1) * rc); ++e) {
        T* dst = v_colors + (j * a.N + a.flat_ids[e]) * D;
        const T* src = eg.v_colors + e * D;
#pragma omp simd
        for (int64_t d = 0; d < D; ++d) dst[d] += src[d];
      }
  });
  const int64_t ro = a.I / a.Jo;
  pf(a.Jo, a.rows_grain(a.Jo), [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j)
      for (int64_t e = image_begin(j * ro); e < image_begin((j + 1) * ro); ++e)
        v_opacities[j * a.N + a.flat_ids[e]] += eg.v_opacities[e];
  });
}

}  // namespace cpu
}  // namespace geal_splat
