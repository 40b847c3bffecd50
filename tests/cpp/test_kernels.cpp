// Tests of the torch-free kernel core (csrc/cpu/*.h): built by CMakeLists.txt, run by ctest, under
// AddressSanitizer + UBSan in CI (tests/cpp/run_ctest.sh).
//
// - a single Gaussian's render against the closed form;
// - the tiled render against a dense evaluation of SPEC §2's rules (every pixel x every Gaussian);
// - intersection order (tile, depth, index) and completeness; the depth sort against a stable sort;
//   vectorised tile rectangles against the scalar ones at pixel-centre boundaries, and the
//   bracketed sigma thresholds they start from;
// - top-K against a sort of the dense weights;
// - projection against hand-computed values;
// - analytic backward (rasterize + projection) against central finite differences in double;
// - identical results for 1, 2 and 3 threads (render, backward, binning of several images);
// - the backward from the forward's hit log against the replay, bit for bit (double, and float with
//   the log's vector copy, its arrays exactly as long as the log for the sanitizers);
// - empty renders (N = 0) in every channel mode, and degenerate float32 projections (finite).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <limits>
#include <numeric>
#include <random>
#include <thread>
#include <utility>
#include <vector>

#include "cpu/constants.h"
#include "cpu/fast_exp.h"
#include "cpu/intersect_cpu.h"
#include "cpu/intersect_kernels_cpu.h"
#include "cpu/projection_cpu.h"
#include "cpu/rasterize_cpu.h"

using namespace geal_splat::cpu;

static int g_failures = 0;
#define EXPECT(cond, ...)                                    \
  do {                                                       \
    if (!(cond)) {                                           \
      ++g_failures;                                          \
      std::fprintf(stderr, "FAIL %s:%d: ", __FILE__, __LINE__); \
      std::fprintf(stderr, __VA_ARGS__);                     \
      std::fprintf(stderr, "\n");                            \
    }                                                        \
  } while (0)

// Serial loop, and a loop over `threads` std::threads with uneven chunks.
struct SerialFor {
  template <typename F>
  void operator()(int64_t n, int64_t, F&& fn) const {
    if (n > 0) fn(0, n);
  }
};
struct ThreadsFor {
  int threads;
  template <typename F>
  void operator()(int64_t n, int64_t, F&& fn) const {
    std::vector<std::thread> pool;
    const int64_t chunk = (n + threads - 1) / threads;
    for (int64_t b = 0; b < n; b += chunk) pool.emplace_back([&fn, b, n, chunk] { fn(b, std::min(n, b + chunk)); });
    for (auto& t : pool) t.join();
  }
};

// A scene in projected form: I images, N Gaussians, D channels (colours shared by all images).
template <typename T>
struct Scene2DT {
  int64_t I = 1, N = 0, D = 0, W = 0, H = 0, tile = 16;
  std::vector<T> means2d, conics, colors, opac, depths, bg;
  std::vector<int32_t> radii;
};
using Scene2D = Scene2DT<double>;

// The same scene with its values rounded to U.
template <typename U>
Scene2DT<U> cast_scene(const Scene2D& s) {
  Scene2DT<U> t;
  t.I = s.I; t.N = s.N; t.D = s.D; t.W = s.W; t.H = s.H; t.tile = s.tile; t.radii = s.radii;
  auto cast = [](const std::vector<double>& v) { return std::vector<U>(v.begin(), v.end()); };
  t.means2d = cast(s.means2d); t.conics = cast(s.conics); t.colors = cast(s.colors);
  t.opac = cast(s.opac); t.depths = cast(s.depths); t.bg = cast(s.bg);
  return t;
}

struct Binned {
  std::vector<int64_t> offsets;
  std::vector<int32_t> ids;
};

template <typename T, typename PF>
Binned bin(const Scene2DT<T>& s, PF pf) {
  IntersectArgs<T> a;
  a.I = s.I; a.N = s.N; a.J = 1;
  a.means2d = s.means2d.data(); a.conics = s.conics.data(); a.opacities = s.opac.data();
  a.depths = s.depths.data(); a.radii = s.radii.data();
  a.width = s.W; a.height = s.H; a.tile_size = s.tile;
  const int64_t tiles = a.tiles_x() * a.tiles_y();
  std::vector<int64_t> counts(s.I * tiles);
  Binned b;
  b.offsets.resize(s.I * tiles);
  IntersectScratch scratch;
  intersect_count(a, counts.data(), scratch, pf);
  const int64_t M = exclusive_scan(counts.data(), b.offsets.data(), counts.size());
  b.ids.resize(M);
  intersect_fill(a, b.offsets.data(), scratch, b.ids.data(), pf);
  return b;
}

template <typename T>
RasterArgs<T> raster_args(const Scene2DT<T>& s, const Binned& b) {
  RasterArgs<T> a;
  a.I = s.I; a.N = s.N; a.D = s.D; a.Jc = 1; a.Jo = 1;
  a.width = s.W; a.height = s.H; a.tile_size = s.tile;
  a.means2d = s.means2d.data(); a.conics = s.conics.data(); a.colors = s.colors.data();
  a.opacities = s.opac.data(); a.backgrounds = s.bg.empty() ? nullptr : s.bg.data();
  a.tile_offsets = b.offsets.data(); a.flat_ids = b.ids.data(); a.M = int64_t(b.ids.size());
  return a;
}

struct Render {
  std::vector<double> colors, alphas, topk_w;
  std::vector<int32_t> topk_ids;
};

template <typename PF>
Render render(const Scene2D& s, int64_t K, PF pf) {
  const Binned b = bin(s, pf);
  const auto a = raster_args(s, b);
  Render r;
  const int64_t P = s.I * s.H * s.W;
  r.colors.assign(P * s.D, -1.0); r.alphas.assign(P, -1.0);
  r.topk_w.assign(P * K, -1.0); r.topk_ids.assign(P * K, -7);
  rasterize_forward(a, K, r.colors.data(), r.alphas.data(), K ? r.topk_ids.data() : nullptr,
                    K ? r.topk_w.data() : nullptr, pf);
  return r;
}

// Dense evaluation of SPEC §2 (image 0): every pixel against every Gaussian in (depth, index) order.
struct DensePixel {
  std::vector<double> color;
  double alpha;
  std::vector<std::pair<double, int>> weights;  // (alpha_i T_i, id) in blend order
};
DensePixel dense_pixel(const Scene2D& s, int64_t x, int64_t y) {
  std::vector<int> order;
  for (int n = 0; n < s.N; ++n)
    if (s.radii[n] > 0) order.push_back(n);
  std::stable_sort(order.begin(), order.end(), [&](int l, int r) { return s.depths[l] < s.depths[r]; });
  DensePixel p;
  p.color.assign(s.D, 0.0);
  double T = 1.0;
  const double px = x + 0.5, py = y + 0.5;
  for (int n : order) {
    const double dx = s.means2d[n * 2] - px, dy = s.means2d[n * 2 + 1] - py;
    const double sigma = 0.5 * (s.conics[n * 3] * dx * dx + s.conics[n * 3 + 2] * dy * dy) + s.conics[n * 3 + 1] * dx * dy;
    const double alpha = std::min(kAlphaMax, s.opac[n] * std::exp(-sigma));
    if (alpha < kAlphaMin) continue;
    const double next = T * (1 - alpha);
    if (next < kTransmittanceMin) break;
    for (int d = 0; d < s.D; ++d) p.color[d] += s.colors[n * s.D + d] * alpha * T;
    p.weights.push_back({alpha * T, n});
    T = next;
  }
  for (int d = 0; d < s.D; ++d) p.color[d] += T * (s.bg.empty() ? 0.0 : s.bg[d]);
  p.alpha = 1 - T;
  return p;
}

Scene2D random_scene(int64_t N, int64_t D, int64_t W, int64_t H, int64_t tile, unsigned seed, bool with_bg) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> U(0, 1);
  Scene2D s;
  s.N = N; s.D = D; s.W = W; s.H = H; s.tile = tile;
  for (int64_t n = 0; n < N; ++n) {
    s.means2d.push_back(U(rng) * (W + 10) - 5);
    s.means2d.push_back(U(rng) * (H + 10) - 5);
    const double sx = 0.5 + 4 * U(rng), sy = 0.5 + 4 * U(rng), rho = 1.6 * U(rng) - 0.8;
    const double c00 = sx * sx, c11 = sy * sy, c01 = rho * sx * sy, det = c00 * c11 - c01 * c01;
    s.conics.push_back(c11 / det); s.conics.push_back(-c01 / det); s.conics.push_back(c00 / det);
    s.opac.push_back(n % 7 == 0 ? 1.0 / 300 : 0.05 + 0.95 * U(rng));
    // A few exactly equal depths test the index tie-break.
    s.depths.push_back(n % 5 == 0 ? 2.0 : 1 + U(rng) * 3);
    s.radii.push_back(n % 11 == 3 ? 0 : 1);
    for (int64_t d = 0; d < D; ++d) s.colors.push_back(U(rng) * 2 - 0.5);
  }
  if (with_bg)
    for (int64_t d = 0; d < D; ++d) s.bg.push_back(U(rng));
  return s;
}

void test_single_gaussian_closed_form() {
  Scene2D s;
  s.N = 1; s.D = 3; s.W = 21; s.H = 17; s.tile = 8;
  s.means2d = {10.3, 7.9};
  const double var = 2.0;  // isotropic, sigma2D^2 = 2
  s.conics = {1 / var, 0.0, 1 / var};
  s.opac = {0.7};
  s.depths = {1.0};
  s.radii = {5};
  s.colors = {0.2, 0.5, 1.0};
  s.bg = {0.1, 0.0, 0.3};
  const Render r = render(s, 0, SerialFor{});
  double max_err = 0;
  for (int64_t y = 0; y < s.H; ++y)
    for (int64_t x = 0; x < s.W; ++x) {
      const double dx = 10.3 - (x + 0.5), dy = 7.9 - (y + 0.5);
      double alpha = 0.7 * std::exp(-(dx * dx + dy * dy) / (2 * var));
      if (alpha < 1.0 / 255) alpha = 0;
      for (int d = 0; d < 3; ++d)
        max_err = std::max(max_err, std::abs(r.colors[(y * s.W + x) * 3 + d] - (alpha * s.colors[d] + (1 - alpha) * s.bg[d])));
      max_err = std::max(max_err, std::abs(r.alphas[y * s.W + x] - alpha));
    }
  EXPECT(max_err < 1e-12, "single Gaussian differs from the closed form by %g", max_err);
}

void test_dense_agreement_and_topk(int64_t tile, int64_t D) {
  Scene2D s = random_scene(60, D, 37, 29, tile, 1234 + unsigned(tile) + unsigned(D), true);
  const int64_t K = 4;
  const Render r = render(s, K, SerialFor{});
  // Without top-K a small D accumulates whole rows (RowAccumulator) instead of hit lists: the same
  // render to rounding.
  const Render r0 = render(s, 0, SerialFor{});
  double max_err = 0;
  for (size_t i = 0; i < r.colors.size(); ++i) max_err = std::max(max_err, std::abs(r0.colors[i] - r.colors[i]));
  EXPECT(max_err < 1e-12 && r0.alphas == r.alphas, "render without top-K differs by %g", max_err);
  max_err = 0;
  int topk_bad = 0, nonempty = 0;
  for (int64_t y = 0; y < s.H; ++y)
    for (int64_t x = 0; x < s.W; ++x) {
      const DensePixel p = dense_pixel(s, x, y);
      const int64_t pix = y * s.W + x;
      for (int64_t d = 0; d < D; ++d) max_err = std::max(max_err, std::abs(r.colors[pix * D + d] - p.color[d]));
      max_err = std::max(max_err, std::abs(r.alphas[pix] - p.alpha));
      if (p.alpha > 0) ++nonempty;
      auto w = p.weights;  // stable: ties keep blend (front-to-back) order
      std::stable_sort(w.begin(), w.end(), [](auto& l, auto& r2) { return l.first > r2.first; });
      for (int64_t k = 0; k < K; ++k) {
        const int want_id = k < int64_t(w.size()) ? w[k].second : -1;
        const double want_w = k < int64_t(w.size()) ? w[k].first : 0.0;
        if (r.topk_ids[pix * K + k] != want_id || std::abs(r.topk_w[pix * K + k] - want_w) > 1e-12) ++topk_bad;
      }
    }
  EXPECT(nonempty > s.W * s.H / 4, "random scene renders too few pixels (%d)", nonempty);
  EXPECT(max_err < 1e-12, "tile %lld D %lld: tiled render differs from dense by %g", (long long)tile, (long long)D, max_err);
  EXPECT(topk_bad == 0, "tile %lld: %d top-K entries differ from the dense sort", (long long)tile, topk_bad);
}

void test_intersection_order() {
  Scene2D s = random_scene(80, 1, 45, 33, 8, 99, false);
  const Binned b = bin(s, SerialFor{});
  const int64_t tx = (s.W + 7) / 8, ty = (s.H + 7) / 8;
  int bad_order = 0, missing = 0;
  for (int64_t t = 0; t < tx * ty; ++t) {
    const int64_t e0 = b.offsets[t], e1 = t + 1 < tx * ty ? b.offsets[t + 1] : int64_t(b.ids.size());
    for (int64_t e = e0 + 1; e < e1; ++e) {
      const int l = b.ids[e - 1], r = b.ids[e];
      if (!(s.depths[l] < s.depths[r] || (s.depths[l] == s.depths[r] && l < r))) ++bad_order;
    }
    // Completeness: every Gaussian with alpha >= 1/255 at some pixel of the tile is listed.
    for (int n = 0; n < s.N; ++n) {
      if (s.radii[n] == 0) continue;
      bool touches = false;
      for (int64_t y = (t / tx) * 8; y < std::min((t / tx) * 8 + 8, s.H); ++y)
        for (int64_t x = (t % tx) * 8; x < std::min((t % tx) * 8 + 8, s.W); ++x) {
          const double dx = s.means2d[n * 2] - (x + 0.5), dy = s.means2d[n * 2 + 1] - (y + 0.5);
          const double sg = 0.5 * (s.conics[n * 3] * dx * dx + s.conics[n * 3 + 2] * dy * dy) + s.conics[n * 3 + 1] * dx * dy;
          if (std::min(kAlphaMax, s.opac[n] * std::exp(-sg)) >= kAlphaMin) touches = true;
        }
      if (touches && std::find(b.ids.begin() + e0, b.ids.begin() + e1, n) == b.ids.begin() + e1) ++missing;
      if (s.opac[n] < kAlphaMin && std::find(b.ids.begin() + e0, b.ids.begin() + e1, n) != b.ids.begin() + e1) ++missing;
    }
  }
  EXPECT(!b.ids.empty(), "no intersections");
  EXPECT(bad_order == 0, "%d adjacent entries out of (depth, index) order", bad_order);
  EXPECT(missing == 0, "%d (tile, Gaussian) pairs missing or wrongly present", missing);
}

// sort_blend_order (radix sort above 64 items, insertion sort below) against a stable comparison
// sort: ties by index, negative depths, -0.0 == +0.0, exponents far apart.
template <typename T>
void test_blend_order_sort() {
  using S = DepthSorter<T>;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> U(0, 1);
  int bad = 0;
  for (int64_t n : {0, 1, 2, 5, 64, 65, 300, 3000})
    for (int mode = 0; mode < 4; ++mode) {
      std::vector<T> dep(n);
      for (auto& d : dep) {
        const double u = U(rng);
        d = mode == 0 ? T(0.01 + 10 * u)
            : mode == 1 ? T(std::floor(5 * u) - 2)  // many ties, negatives
            : mode == 2 ? (u < 0.5 ? T(-0.0) : (u < 0.75 ? T(0.0) : T(u - 0.875)))
                        : T(std::ldexp(u - 0.5, int(rng() % 120) - 60));
      }
      std::vector<typename S::Item> items(2 * n + 1);
      for (int64_t k = 0; k < n; ++k) items[k] = S::make(dep[k], k);
      const auto* sorted = sort_blend_order<T>(items.data(), items.data() + n, n);
      std::vector<int64_t> want(n);
      std::iota(want.begin(), want.end(), int64_t(0));
      std::stable_sort(want.begin(), want.end(), [&](int64_t l, int64_t r) { return dep[l] < dep[r]; });
      for (int64_t k = 0; k < n; ++k) bad += S::index(sorted[k]) != want[k];
    }
  EXPECT(bad == 0, "sort_blend_order<%s>: %d entries differ from a stable sort by depth",
         sizeof(T) == 4 ? "float" : "double", bad);
}

// sigma_threshold_bounds brackets sigma_threshold: |L - exact| <= eps L (with room to spare), and
// exactly -1 below 1/255; random opacities over the float and double ranges.
template <typename T>
void test_sigma_threshold_bounds() {
  std::mt19937_64 rng(5);
  const int64_t n = 200001;
  std::vector<T> o(n);
  for (int64_t k = 0; k < n; ++k) {
    const double f = std::uniform_real_distribution<double>(1, 2)(rng);
    const int emax = sizeof(T) == 4 ? 127 : 1023;
    o[k] = k % 3 == 0 ? T(std::uniform_real_distribution<double>(0, 1.2)(rng))
                      : T(std::ldexp(f, int(rng() % (emax + 12)) - 12));
  }
  std::vector<double> L(n), eps(n);
  sigma_threshold_bounds(o.data(), n, L.data(), eps.data());
  int bad = 0;
  for (int64_t k = 0; k < n; ++k) {
    const double ex = sigma_threshold(o[k]);
    if (ex < 0) bad += L[k] != -1.0 || eps[k] != 0.0;
    else bad += !(L[k] == ex || std::abs(L[k] - ex) <= 0.5 * eps[k] * L[k]);
  }
  EXPECT(bad == 0, "sigma_threshold_bounds<%s>: %d of %lld outside their bounds",
         sizeof(T) == 4 ? "float" : "double", bad, (long long)n);
}

// tile_rect with conic_extent's roundings spelled out as tile_rects documents them (fused where the
// target has FMA; the compiler's own contraction of conic_extent varies with the surrounding code,
// e.g. under the sanitizers).
bool reference_tile_rect(double mx, double my, double qa, double qb, double qc, double L, int64_t W, int64_t H,
                         int64_t tile, TileRect& r) {
#if defined(__FMA__)
  const double det = std::fma(qa, qc, -(qb * qb));
  const auto extent = [&](double q) { return std::fma(std::sqrt(2.0 * L * (q / det)), 1.0 + 1e-6, 1e-3); };
#else
  const double det = qa * qc - qb * qb;
  const auto extent = [&](double q) { return std::sqrt(2.0 * L * (q / det)) * (1.0 + 1e-6) + 1e-3; };
#endif
  if (!(L >= 0) || !(det > 0) || !(qa > 0)) return false;
  const double rx = extent(qc), ry = extent(qa);
  if (!std::isfinite(rx) || !std::isfinite(ry)) return false;
  int64_t px0, px1, py0, py1;
  if (!pixel_range(mx, rx, 0, W - 1, px0, px1) || !pixel_range(my, ry, 0, H - 1, py0, py1)) return false;
  r = {int32_t(px0 / tile), int32_t(px1 / tile + 1), int32_t(py0 / tile), int32_t(py1 / tile + 1)};
  return true;
}

// tile_rects (vectorised with AVX / AVX-512) against reference_tile_rect with the exact thresholds,
// on means a few ulps from where m -+ r - 0.5 crosses a pixel centre, so that a one-ulp difference
// in the extent shows; tile size 1 (pixel ranges), 16 and 12 (not a power of two). With the
// bounds of sigma_threshold_bounds, with them widened by 1e-3 so that most of the Gaussians take
// the exact fallback, and with the exact thresholds (no bracket).
template <typename T>
void test_tile_rects_boundaries(int64_t tile) {
  std::mt19937 rng(11 + unsigned(tile));
  std::uniform_real_distribution<double> U(0, 1);
  const int64_t n = 100003, W = 37, H = 29;
  std::vector<T> m2d, con, op;
  std::vector<double> thr;
  std::vector<int32_t> radii;
  for (int64_t k = 0; k < n; ++k) {
    const double sc = rng() % 4 == 0 ? 40 : 4;
    const double sx = 0.2 + sc * U(rng), sy = 0.2 + sc * U(rng), rho = 1.98 * U(rng) - 0.99;
    const double c00 = sx * sx, c11 = sy * sy, c01 = rho * sx * sy, det = c00 * c11 - c01 * c01;
    con.push_back(T(c11 / det)); con.push_back(T(-c01 / det)); con.push_back(T(c00 / det));
    if (k % 97 == 5) con[k * 3] = T(-1);  // not positive definite
    const T o = T(k % 13 == 0 ? 0.0035 + 0.001 * U(rng) : U(rng));  // some below 1/255
    op.push_back(o);
    thr.push_back(sigma_threshold(o));
    double rx = 0, ry = 0;
    conic_extent(con[k * 3], con[k * 3 + 1], con[k * 3 + 2], thr[k], rx, ry);
    for (int d = 0; d < 2; ++d) {
      const double r = d ? ry : rx;
      const int64_t j = int64_t(rng() % ((d ? H : W) + 4)) - 2;
      double v = rng() % 2 ? j + 0.5 + r : j + 0.5 - r;
      for (int u = int(rng() % 7) - 3; u != 0; u += u > 0 ? -1 : 1) v = std::nextafter(v, u > 0 ? 1e300 : -1e300);
      m2d.push_back(T(v));
    }
    radii.push_back(k % 17 == 0 ? 0 : 1);
  }
  std::vector<double> L(n), eps(n), wide(n);
  sigma_threshold_bounds(op.data(), n, L.data(), eps.data());
  for (int64_t k = 0; k < n; ++k) wide[k] = eps[k] + 1e-3;
  const int64_t cols = n + 16;
  std::vector<int32_t> x0(cols), x1(cols), y0(cols), y1(cols);
  int bad = 0, listed = 0;
  for (const double* e : {static_cast<const double*>(eps.data()), static_cast<const double*>(wide.data()),
                          static_cast<const double*>(nullptr)}) {
    tile_rects(m2d.data(), con.data(), op.data(), e ? L.data() : thr.data(), e, radii.data(), n, W, H, tile,
               x0.data(), x1.data(), y0.data(), y1.data());
    listed = 0;
    for (int64_t k = 0; k < n; ++k) {
      TileRect r{0, 0, 0, 0};
      const bool ok = radii[k] > 0 && reference_tile_rect(m2d[k * 2], m2d[k * 2 + 1], con[k * 3], con[k * 3 + 1],
                                                          con[k * 3 + 2], thr[k], W, H, tile, r);
      if (!ok) r = {0, 0, 0, 0};
      listed += ok;
      bad += (x1[k] > x0[k]) != ok || r.x0 != x0[k] || r.x1 != x1[k] || r.y0 != y0[k] || r.y1 != y1[k];
    }
  }
  EXPECT(listed > n / 2 && listed < n, "tile_rects test lists %d of %lld", listed, (long long)n);
  EXPECT(bad == 0, "tile_rects<%s> tile %lld: %d of 3 x %lld rectangles differ from the reference",
         sizeof(T) == 4 ? "float" : "double", (long long)tile, bad, (long long)n);
}

// Binning of several images (opacity rows shared by one and by several images: bracketed and exact
// thresholds) is the same for 1, 2 and 3 threads, float and double.
template <typename T>
void test_intersection_threads() {
  std::mt19937 rng(17);
  std::uniform_real_distribution<double> U(0, 1);
  const int64_t I = 6, N = 400, W = 61, H = 43;
  std::vector<T> m2d, con, op, dep;
  std::vector<int32_t> radii;
  for (int64_t k = 0; k < I * N; ++k) {
    m2d.push_back(T(U(rng) * (W + 10) - 5)); m2d.push_back(T(U(rng) * (H + 10) - 5));
    const double sx = 0.5 + 5 * U(rng), sy = 0.5 + 5 * U(rng), rho = 1.6 * U(rng) - 0.8;
    const double c00 = sx * sx, c11 = sy * sy, c01 = rho * sx * sy, det = c00 * c11 - c01 * c01;
    con.push_back(T(c11 / det)); con.push_back(T(-c01 / det)); con.push_back(T(c00 / det));
    dep.push_back(T(k % 7 == 0 ? 3.0 : 1 + 4 * U(rng)));
    radii.push_back(k % 9 == 4 ? 0 : 1);
    op.push_back(T(U(rng)));
  }
  int bad = 0;
  for (int64_t J : {I, int64_t(1)}) {
    IntersectArgs<T> a;
    a.I = I; a.N = N; a.J = J;
    a.means2d = m2d.data(); a.conics = con.data(); a.opacities = op.data(); a.depths = dep.data();
    a.radii = radii.data(); a.width = W; a.height = H; a.tile_size = 8;
    const auto run = [&](auto pf) {
      const int64_t tiles = a.tiles_x() * a.tiles_y();
      std::vector<int64_t> counts(I * tiles), offsets(I * tiles);
      IntersectScratch scratch;
      intersect_count(a, counts.data(), scratch, pf);
      std::vector<int32_t> ids(exclusive_scan(counts.data(), offsets.data(), counts.size()));
      intersect_fill(a, offsets.data(), scratch, ids.data(), pf);
      return std::make_pair(offsets, ids);
    };
    const auto r1 = run(SerialFor{}), r2 = run(ThreadsFor{2}), r3 = run(ThreadsFor{3});
    bad += r1 != r2 || r1 != r3 || r1.second.empty();
  }
  EXPECT(bad == 0, "intersection<%s> differs between thread counts", sizeof(T) == 4 ? "float" : "double");
}

// 3D scene for projection + backward tests: S = 1, C cameras.
struct Scene3D {
  int64_t C = 2, N = 0, D = 3, W = 24, H = 20;
  std::vector<double> means, quats, scales, viewmats, Ks, opac, colors;
};

Scene3D random_scene3d(unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> U(0, 1);
  Scene3D s;
  s.N = 6;
  for (int n = 0; n < s.N; ++n) {
    for (int k = 0; k < 3; ++k) s.means.push_back(U(rng) * 0.8 - 0.4);
    for (int k = 0; k < 4; ++k) s.quats.push_back(U(rng) * 2 - 1);
    for (int k = 0; k < 3; ++k) s.scales.push_back(0.05 + 0.1 * U(rng));
    s.opac.push_back(0.3 + 0.6 * U(rng));
    for (int d = 0; d < s.D; ++d) s.colors.push_back(U(rng));
  }
  for (int c = 0; c < s.C; ++c) {
    const double ang = 0.3 * c;  // rotate about y, camera 2.5 units away
    const double R[9] = {std::cos(ang), 0, std::sin(ang), 0, 1, 0, -std::sin(ang), 0, std::cos(ang)};
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) s.viewmats.push_back(R[i * 3 + j]);
      s.viewmats.push_back(i == 2 ? 2.5 : 0.0);
    }
    for (int j = 0; j < 3; ++j) s.viewmats.push_back(0.0);
    s.viewmats.push_back(1.0);
    const double K[9] = {30, 0, 12, 0, 30, 10, 0, 0, 1};
    for (double k : K) s.Ks.push_back(k);
  }
  return s;
}

ProjectionArgs<double> proj_args(const Scene3D& s) {
  ProjectionArgs<double> a;
  a.S = 1; a.C = s.C; a.N = s.N;
  a.means = s.means.data(); a.quats = s.quats.data(); a.scales = s.scales.data();
  a.viewmats = s.viewmats.data(); a.Ks = s.Ks.data();
  a.width = s.W; a.height = s.H;
  return a;
}

// Full forward; returns loss = sum(render * wc) + sum(alpha * wa) and fills gradients when asked.
double loss_and_grads(const Scene3D& s, const std::vector<double>& wc, const std::vector<double>& wa,
                      std::vector<double>* g_means, std::vector<double>* g_quats, std::vector<double>* g_scales,
                      std::vector<double>* g_opac, std::vector<double>* g_colors) {
  const auto pa = proj_args(s);
  const int64_t CN = s.C * s.N;
  Scene2D t;
  t.I = s.C; t.N = s.N; t.D = s.D; t.W = s.W; t.H = s.H; t.tile = 8;
  t.means2d.resize(CN * 2); t.conics.resize(CN * 3); t.depths.resize(CN); t.radii.resize(CN);
  std::vector<int32_t> radii_xy(CN * 2);  // per axis; the intersection takes the larger
  projection_forward(pa, t.means2d.data(), t.conics.data(), t.depths.data(), radii_xy.data(), SerialFor{});
  for (int64_t k = 0; k < CN; ++k) t.radii[k] = std::max(radii_xy[k * 2], radii_xy[k * 2 + 1]);
  t.colors = s.colors; t.opac = s.opac;
  const Binned b = bin(t, SerialFor{});
  auto ra = raster_args(t, b);
  const int64_t P = s.C * s.H * s.W;
  std::vector<double> out(P * s.D), alpha(P);
  rasterize_forward(ra, 0, out.data(), alpha.data(), nullptr, static_cast<double*>(nullptr), SerialFor{});
  double loss = 0;
  for (int64_t i = 0; i < P * s.D; ++i) loss += out[i] * wc[i];
  for (int64_t i = 0; i < P; ++i) loss += alpha[i] * wa[i];
  if (!g_means) return loss;
  std::vector<double> v_m2(CN * 2, 0.0), v_con(CN * 3, 0.0), v_dep(CN, 0.0);
  g_colors->assign(s.N * s.D, 0.0);
  g_opac->assign(s.N, 0.0);
  RasterGrads<double> grads;
  grads.v_means2d = v_m2.data(); grads.v_conics = v_con.data();
  grads.v_colors = g_colors->data(); grads.v_opacities = g_opac->data();
  rasterize_backward(ra, wc.data(), wa.data(), grads, 1, SerialFor{});
  g_means->assign(s.N * 3, 0.0); g_quats->assign(s.N * 4, 0.0); g_scales->assign(s.N * 3, 0.0);
  projection_backward(pa, v_m2.data(), v_con.data(), v_dep.data(), g_means->data(), g_quats->data(),
                      g_scales->data(), static_cast<double*>(nullptr), SerialFor{});
  return loss;
}

void test_backward_finite_differences() {
  Scene3D s = random_scene3d(7);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> U(-1, 1);
  const int64_t P = s.C * s.H * s.W;
  std::vector<double> wc(P * s.D), wa(P);
  for (auto& w : wc) w = U(rng);
  for (auto& w : wa) w = U(rng);
  std::vector<double> gm, gq, gs, go, gc;
  const double L0 = loss_and_grads(s, wc, wa, &gm, &gq, &gs, &go, &gc);
  EXPECT(std::abs(L0) > 1e-3, "loss is ~0: the test scene renders nothing");
  const double h = 1e-6;
  auto check = [&](std::vector<double>& param, const std::vector<double>& grad, const char* name) {
    double worst = 0, scale = 1e-3;
    for (size_t k = 0; k < param.size(); ++k) {
      const double keep = param[k];
      param[k] = keep + h;
      const double lp = loss_and_grads(s, wc, wa, nullptr, nullptr, nullptr, nullptr, nullptr);
      param[k] = keep - h;
      const double lm = loss_and_grads(s, wc, wa, nullptr, nullptr, nullptr, nullptr, nullptr);
      param[k] = keep;
      const double fd = (lp - lm) / (2 * h);
      worst = std::max(worst, std::abs(fd - grad[k]));
      scale = std::max(scale, std::abs(fd));
    }
    EXPECT(worst <= 1e-5 * scale + 1e-7, "%s: analytic vs finite-difference gradient differ by %g (scale %g)", name,
           worst, scale);
    EXPECT(scale > 1e-2, "%s: gradient is ~0 (scale %g), the test is vacuous", name, scale);
  };
  check(s.means, gm, "means");
  check(s.quats, gq, "quats");
  check(s.scales, gs, "scales");
  check(s.opac, go, "opacities");
  check(s.colors, gc, "colors");
}

void test_projection_values() {
  Scene3D s = random_scene3d(11);
  s.C = 1;
  s.viewmats.resize(16);
  s.Ks.resize(9);
  s.means[0] = 0.1; s.means[1] = -0.2; s.means[2] = 0.5;  // camera point (0.1, -0.2, 3.0)
  const auto a = proj_args(s);
  std::vector<double> m2(s.N * 2), con(s.N * 3), dep(s.N);
  std::vector<int32_t> rad(s.N * 2);  // [N, 2] per-axis radii
  projection_forward(a, m2.data(), con.data(), dep.data(), rad.data(), SerialFor{});
  EXPECT(std::abs(dep[0] - 3.0) < 1e-12, "depth %g != 3", dep[0]);
  EXPECT(std::abs(m2[0] - (30 * 0.1 / 3.0 + 12)) < 1e-12 && std::abs(m2[1] - (30 * -0.2 / 3.0 + 10)) < 1e-12,
         "means2d (%g, %g) wrong", m2[0], m2[1]);
  EXPECT(rad[0] > 0 && con[0] > 0 && con[2] > 0, "valid Gaussian culled");
  // Behind the camera: culled, zero outputs.
  s.means[2] = -3.0;
  projection_forward(proj_args(s), m2.data(), con.data(), dep.data(), rad.data(), SerialFor{});
  EXPECT(rad[0] == 0 && m2[0] == 0 && con[0] == 0 && dep[0] < 0, "Gaussian behind the camera not culled");
}

void test_thread_independence(int64_t D) {
  Scene2D s = random_scene(300, D, 70, 50, 16, 5, true);
  s.I = 1;
  const Render r1 = render(s, 3, SerialFor{});
  const Render r2 = render(s, 3, ThreadsFor{2});
  const Render r3 = render(s, 3, ThreadsFor{3});
  EXPECT(r1.colors == r2.colors && r1.colors == r3.colors && r1.alphas == r3.alphas && r1.topk_ids == r3.topk_ids,
         "forward differs between thread counts");
  // Backward with threads.
  const Binned b = bin(s, SerialFor{});
  const auto a = raster_args(s, b);
  const int64_t P = s.H * s.W;
  std::vector<double> g(P * s.D), ga(P);
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> U(-1, 1);
  for (auto& x : g) x = U(rng);
  for (auto& x : ga) x = U(rng);
  // threads = 1 sums in place (direct), threads > 1 with one image goes through the
  // per-intersection buffers: both must give the same bits.
  // With want_abs the absolute means2d sums (absgrad) follow, [N, 2], after the other outputs.
  const int64_t n_plain = s.N * 2 + s.N * 3 + s.N * s.D + s.N + s.D;
  auto run = [&](auto pf, int64_t threads, bool want_bg, const HitLogView<double>* log = nullptr,
                 bool want_abs = false) {
    std::vector<double> out(n_plain + (want_abs ? s.N * 2 : 0), 0.0);
    double* p = out.data();
    RasterGrads<double> grads;
    grads.v_means2d = p; grads.v_conics = p + s.N * 2; grads.v_colors = p + s.N * 5;
    grads.v_opacities = p + s.N * (5 + s.D); grads.v_backgrounds = want_bg ? p + s.N * (6 + s.D) : nullptr;
    grads.v_means2d_abs = want_abs ? p + n_plain : nullptr;
    rasterize_backward(a, g.data(), ga.data(), grads, threads, pf, log);
    return out;
  };
  for (bool want_bg : {true, false}) {
    const auto b1 = run(SerialFor{}, 1, want_bg);
    const auto b2 = run(ThreadsFor{2}, 2, want_bg);
    const auto b3 = run(ThreadsFor{3}, 3, want_bg);
    EXPECT(b1 == b2 && b1 == b3, "backward differs between thread counts / direct and buffered sums");
    // absgrad: the same bits across thread counts, the other gradients unchanged (to rounding:
    // the loop with the sums may contract differently), and |grad| <= absgrad per component.
    const auto a1 = run(SerialFor{}, 1, want_bg, nullptr, true);
    EXPECT(a1 == run(ThreadsFor{2}, 2, want_bg, nullptr, true) && a1 == run(ThreadsFor{3}, 3, want_bg, nullptr, true),
           "absgrad backward differs between thread counts / direct and buffered sums");
    bool close = true, bounded = true, some = false;
    for (int64_t k = 0; k < n_plain; ++k) close &= std::abs(a1[k] - b1[k]) <= 1e-12 * (1 + std::abs(b1[k]));
    for (int64_t k = 0; k < s.N * 2; ++k) {
      bounded &= a1[n_plain + k] >= std::abs(b1[k]) * (1 - 1e-12);
      some |= a1[n_plain + k] > 0;
    }
    EXPECT(close, "asking for absgrad changed the other gradients");
    EXPECT(bounded && some, "absgrad is not >= |means2d gradient| (or all zero)");
  }
  // The forward's hit log (collected by 1 or 3 threads, i.e. one chunk or several) gives the
  // replay's gradients bit for bit; a log over its budget is dropped.
  {
    std::vector<double> fc(P * s.D), fa(P);
    auto forward_log = [&](auto pf, int64_t max_hits, std::vector<int64_t>& starts, std::vector<int16_t>& pixel,
                           std::vector<double>& values) {
      starts.assign(a.M + 1, -1);
      HitLogBuilder<double> builder(a, starts.data(), max_hits);
      rasterize_forward(a, 0, fc.data(), fa.data(), nullptr, static_cast<double*>(nullptr), pf, &builder);
      if (builder.overflowed()) return false;
      pixel.assign(builder.total(), -1);
      values.assign(2 * builder.total(), -1.0);
      builder.write(pixel.data(), values.data(), values.data() + builder.total(), pf);
      return true;
    };
    std::vector<int64_t> st1, st3;
    std::vector<int16_t> px1, px3;
    std::vector<double> v1, v3;
    EXPECT(forward_log(SerialFor{}, int64_t(1) << 30, st1, px1, v1), "hit log overflowed");
    EXPECT(forward_log(ThreadsFor{3}, int64_t(1) << 30, st3, px3, v3), "hit log overflowed");
    EXPECT(st1 == st3 && px1 == px3 && v1 == v3, "hit log differs between thread counts");
    EXPECT(!px1.empty(), "hit log is empty");
    const HitLogView<double> log{st1.data(), px1.data(), v1.data(), v1.data() + px1.size()};
    EXPECT(hit_log_starts_are_valid(a, log, a.M + 1, int64_t(px1.size())), "hit log fails its own check");
    EXPECT(!hit_log_starts_are_valid(a, log, a.M, int64_t(px1.size())), "a short hit_starts passes the check");
    for (bool want_bg : {true, false}) {
      const auto replay = run(SerialFor{}, 1, want_bg);
      EXPECT(run(SerialFor{}, 1, want_bg, &log) == replay, "backward from the hit log differs from the replay");
      EXPECT(run(ThreadsFor{2}, 2, want_bg, &log) == replay, "buffered backward from the hit log differs");
    }
    // A pixel outside its tile (not this forward's log) is reported, and never used as an index.
    {
      std::vector<int16_t> bad = px1;
      bad[0] = 1000;
      bad[bad.size() / 2] = -5;
      const HitLogView<double> bad_log{st1.data(), bad.data(), v1.data(), v1.data() + px1.size()};
      std::vector<double> gm(s.N * 2), gq(s.N * 3), gcol(s.N * s.D), gop(s.N);
      RasterGrads<double> grads{gm.data(), gq.data(), gcol.data(), gop.data(), nullptr, nullptr};
      EXPECT(!rasterize_backward(a, g.data(), ga.data(), grads, 1, SerialFor{}, &bad_log),
             "a log pixel outside its tile was not reported");
      EXPECT(rasterize_backward(a, g.data(), ga.data(), grads, 1, SerialFor{}, &log), "the own log was reported bad");
    }
    EXPECT(!forward_log(SerialFor{}, int64_t(px1.size()) - 1, st1, px1, v1), "a log over budget was kept");
  }
  const auto b1 = run(SerialFor{}, 1, true);
  double norm = 0;
  for (double x : b1) norm += std::abs(x);
  EXPECT(norm > 1e-3, "backward is all zero");
}

// The float hit log read back by the backward's vector copy (copy_logged_hits): a Gaussian's hits
// in whole vectors and a masked last one, which may load past the Gaussian's own hits but never past
// the log (HitLogView::size). The log's arrays here are exactly as long as the log, so the sanitizers
// see any read past it. Small footprints (sigma 0.3-1.2 px) end most Gaussians' hits in a partial
// vector. The gradients from the log equal the replay's bit for bit, on one thread (direct sums)
// and on two (buffered).
void test_hit_log_float_vector_copy(int64_t D, int64_t tile) {
  Scene2D sd = random_scene(600, D, 45, 37, tile, 40 + unsigned(D + tile), true);
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> U(0, 1);
  for (int64_t n = 0; n < sd.N; ++n) {
    const double sx = 0.3 + 0.9 * U(rng), sy = 0.3 + 0.9 * U(rng), rho = 1.2 * U(rng) - 0.6;
    const double c00 = sx * sx, c11 = sy * sy, c01 = rho * sx * sy, det = c00 * c11 - c01 * c01;
    sd.conics[n * 3] = c11 / det; sd.conics[n * 3 + 1] = -c01 / det; sd.conics[n * 3 + 2] = c00 / det;
  }
  const Scene2DT<float> s = cast_scene<float>(sd);
  const Binned b = bin(s, SerialFor{});
  const auto a = raster_args(s, b);
  const int64_t P = s.H * s.W;
  std::vector<float> fc(P * s.D), fa(P);
  std::vector<int64_t> starts(a.M + 1, -1);
  HitLogBuilder<float> builder(a, starts.data(), int64_t(1) << 30);
  rasterize_forward(a, 0, fc.data(), fa.data(), nullptr, static_cast<float*>(nullptr), SerialFor{}, &builder);
  EXPECT(!builder.overflowed(), "float hit log overflowed");
  const int64_t H = builder.total();
  std::vector<int16_t> pixel(H);
  std::vector<float> gauss(H), trans(H);
  builder.write(pixel.data(), gauss.data(), trans.data(), SerialFor{});
  int64_t whole = 0, partial = 0;
  for (int64_t e = 0; e < a.M; ++e) {
    const int64_t n = starts[e + 1] - starts[e];
    if (n == 0) continue;
    (n % kLogCopyLanes == 0 ? whole : partial) += 1;  // the copy's vectors, not the geometry loop's
  }
  EXPECT(whole > 0 && partial > 0, "D=%lld tile=%lld: %lld whole and %lld partial hit groups, the test needs both",
         (long long)D, (long long)tile, (long long)whole, (long long)partial);
  std::vector<float> g(P * s.D), ga(P);
  for (auto& x : g) x = float(U(rng) * 2 - 1);
  for (auto& x : ga) x = float(U(rng) * 2 - 1);
  auto run = [&](auto pf, int64_t threads, const HitLogView<float>* log) {
    std::vector<float> out(s.N * (6 + s.D) + s.D, 0.0f);
    float* p = out.data();
    RasterGrads<float> grads;
    grads.v_means2d = p; grads.v_conics = p + s.N * 2; grads.v_colors = p + s.N * 5;
    grads.v_opacities = p + s.N * (5 + s.D); grads.v_backgrounds = p + s.N * (6 + s.D);
    EXPECT(rasterize_backward(a, g.data(), ga.data(), grads, threads, pf, log), "float backward refused its input");
    return out;
  };
  const HitLogView<float> log{starts.data(), pixel.data(), gauss.data(), trans.data(), H};
  const auto replay = run(SerialFor{}, 1, nullptr);
  EXPECT(run(SerialFor{}, 1, &log) == replay, "D=%lld tile=%lld: float backward from the hit log differs from the replay",
         (long long)D, (long long)tile);
  EXPECT(run(ThreadsFor{2}, 2, &log) == replay, "D=%lld tile=%lld: buffered float backward from the hit log differs",
         (long long)D, (long long)tile);
  double norm = 0;
  for (float x : replay) norm += std::abs(x);
  EXPECT(norm > 1e-3, "float backward is all zero");
}

// N = 0 with a depth channel (issue 13, item 5): the depth channel exists although the depths
// pointer is null (an empty tensor's data pointer), so every pixel must be written with the
// render's D + 1 stride: the background in the D channels, 0 in the depth channel, alpha 0. The
// buffers start as 1e30, which is what the render used to return.
void test_empty_render_every_mode() {
  for (int64_t D : {0, 1, 3, 5})
    for (int depth_mode = 0; depth_mode < 3; ++depth_mode) {  // no depth, "D", "ED"
      if (D == 0 && depth_mode == 0) continue;
      for (int64_t K : {0, 2}) {
        RasterArgs<double> a;
        a.I = 2; a.N = 0; a.D = D; a.width = 21; a.height = 13; a.tile_size = 8;
        std::vector<double> bg;
        for (int64_t k = 0; k < a.I * D; ++k) bg.push_back(0.1 + 0.2 * double(k));
        std::vector<int64_t> offsets(a.I * a.tiles(), 0);
        a.backgrounds = D > 0 ? bg.data() : nullptr;
        a.depth_channel = depth_mode > 0;
        a.expected_depth = depth_mode == 2;
        a.depths = nullptr;  // as an empty [I, 0] tensor may give
        a.tile_offsets = offsets.data(); a.flat_ids = nullptr; a.M = 0;
        const int64_t P = a.I * a.height * a.width, Dout = a.out_channels();
        EXPECT(Dout == D + (depth_mode > 0), "out_channels %lld for D = %lld", (long long)Dout, (long long)D);
        std::vector<double> out(P * Dout, 1e30), alpha(P, 1e30), tw(P * K, 1e30);
        std::vector<int32_t> tid(P * K, 7);
        rasterize_forward(a, K, out.data(), alpha.data(), K ? tid.data() : nullptr, K ? tw.data() : nullptr,
                          SerialFor{});
        int bad = 0;
        for (int64_t p = 0; p < P; ++p) {
          const int64_t image = p / (a.height * a.width);
          for (int64_t d = 0; d < D; ++d) bad += out[p * Dout + d] != bg[image * D + d];
          if (depth_mode > 0) bad += out[p * Dout + D] != 0.0;
          bad += alpha[p] != 0.0;
          for (int64_t k = 0; k < K; ++k) bad += tid[p * K + k] != -1 || tw[p * K + k] != 0.0;
        }
        EXPECT(bad == 0, "empty render (D = %lld, depth mode %d, K = %lld): %d values are not the background",
               (long long)D, depth_mode, (long long)K, bad);
        // Backward: the background's gradient is the sum of the colour cotangents (T = 1 everywhere).
        std::vector<double> v_out(P * Dout), v_alpha(P, 0.5), v_bg(a.I * D, 0.0);
        for (int64_t k = 0; k < P * Dout; ++k) v_out[k] = double(k % 5) - 1.5;
        RasterGrads<double> g;
        g.v_backgrounds = D > 0 ? v_bg.data() : nullptr;
        EXPECT(rasterize_backward(a, v_out.data(), v_alpha.data(), g, 1, SerialFor{}), "empty backward failed");
        double worst = 0;
        for (int64_t i = 0; i < a.I; ++i)
          for (int64_t d = 0; d < D; ++d) {
            double want = 0;
            for (int64_t p = i * a.height * a.width; p < (i + 1) * a.height * a.width; ++p) want += v_out[p * Dout + d];
            worst = std::max(worst, std::abs(v_bg[i * D + d] - want));
          }
        EXPECT(worst < 1e-9, "empty backward: background gradient off by %g (D = %lld, depth mode %d)", worst,
               (long long)D, depth_mode);
      }
    }
}

// Float32 projections whose footprint is degenerate or overflows (issue 13, item 6): eps2d = 0 or
// 1e-12 with scales 1e-8 (det ~ 1e-27, 1 / det^2 overflows), eps2d = 1e30 and a focal length x 1e12
// (det overflows). The forward must give finite outputs (the overflowing ones culled), and the
// backward of the cotangents a render gives them (zero for the 2D terms, a depth term) finite
// gradients: the conic gradient used to be 0 * Inf = NaN.
void test_projection_degenerate_float() {
  struct Case {
    float eps2d, scale, focal;
    bool culled;
  };
  const Case cases[] = {{0.0f, 1e-8f, 30.0f, false}, {1e-12f, 1e-8f, 30.0f, false}, {1e30f, 0.05f, 30.0f, true},
                        {0.3f, 0.05f, 30.0f * 1e12f, true}};
  for (const Case& cs : cases) {
    const int64_t N = 7;
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> U(-1, 1);
    std::vector<float> means, quats, scales;
    for (int64_t n = 0; n < N; ++n) {
      for (int k = 0; k < 3; ++k) means.push_back(0.3f * U(rng));
      for (int k = 0; k < 4; ++k) quats.push_back(U(rng));
      for (int k = 0; k < 3; ++k) scales.push_back(cs.scale * (1.0f + 0.5f * U(rng)));
    }
    std::vector<float> view = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 2.5f, 0, 0, 0, 1};
    std::vector<float> K = {cs.focal, 0, 12, 0, cs.focal, 10, 0, 0, 1};
    ProjectionArgs<float> a;
    a.S = 1; a.C = 1; a.N = N;
    a.means = means.data(); a.quats = quats.data(); a.scales = scales.data();
    a.viewmats = view.data(); a.Ks = K.data(); a.width = 24; a.height = 20; a.eps2d = cs.eps2d;
    std::vector<float> m2(N * 2), con(N * 3), dep(N);
    std::vector<int32_t> rad(N * 2);  // [N, 2] per-axis radii
    projection_forward(a, m2.data(), con.data(), dep.data(), rad.data(), SerialFor{});
    int nonfinite = 0, culled = 0;
    for (float x : m2) nonfinite += !std::isfinite(x);
    for (float x : con) nonfinite += !std::isfinite(x);
    for (int64_t n = 0; n < N; ++n) culled += rad[n * 2] == 0;
    EXPECT(nonfinite == 0, "eps2d %g scale %g focal %g: %d non-finite projection outputs", cs.eps2d, cs.scale, cs.focal,
           nonfinite);
    EXPECT(cs.culled ? culled == N : culled == 0, "eps2d %g scale %g focal %g: %d of %lld culled", cs.eps2d, cs.scale,
           cs.focal, culled, (long long)N);
    std::vector<float> v_m2(N * 2, 0.0f), v_con(N * 3, 0.0f), v_dep(N);
    for (auto& v : v_dep) v = U(rng);
    std::vector<float> gm(N * 3, -1.0f), gq(N * 4, -1.0f), gs(N * 3, -1.0f);
    projection_backward(a, v_m2.data(), v_con.data(), v_dep.data(), gm.data(), gq.data(), gs.data(),
                        static_cast<float*>(nullptr), SerialFor{});
    int bad = 0;
    for (float x : gm) bad += !std::isfinite(x);
    for (float x : gq) bad += x != 0.0f;  // nothing reaches the shape but the 2D terms, which are zero
    for (float x : gs) bad += x != 0.0f;
    EXPECT(bad == 0, "eps2d %g scale %g focal %g: %d non-finite or non-zero gradients", cs.eps2d, cs.scale, cs.focal,
           bad);
  }
}

// fast_exp against std::exp: within 2 ulp over the blend's range and well beyond, and defined
// (finite, positive) for inputs far outside it and for NaN.
template <typename T, int W>
void test_fast_exp_accuracy() {
  using L = Lanes<T, W>;
  double worst = 0;
  for (int64_t i = 0; i <= 400000; ++i) {
    const T x0 = T(-80.0 + 100.0 * double(i) / 400000.0);
    T xs[W];
    for (int j = 0; j < W; ++j) xs[j] = std::nextafter(x0, T(j % 2 ? 1 : -1));
    const auto y = fast_exp<T, W>(L::load(xs));
    for (int j = 0; j < W; ++j) {
      const double ref = std::exp(double(xs[j]));
      const double ulp = double(std::nextafter(T(ref), T(1e300)) - T(ref));
      worst = std::max(worst, std::abs(double(y[j]) - ref) / ulp);
    }
  }
  EXPECT(worst <= 2.0, "fast_exp<%s> is %.2f ulp from std::exp", sizeof(T) == 4 ? "float" : "double", worst);
  T odd[W];
  for (int j = 0; j < W; ++j) odd[j] = j % 3 == 0 ? T(-1e30) : (j % 3 == 1 ? T(1e30) : std::numeric_limits<T>::quiet_NaN());
  const auto y = fast_exp<T, W>(L::load(odd));
  for (int j = 0; j < W; ++j) EXPECT(std::isfinite(double(y[j])) && y[j] > T(0), "fast_exp of an extreme input is not finite");
}

int main() {
  test_fast_exp_accuracy<float, 16>();
  test_fast_exp_accuracy<double, 8>();
  test_single_gaussian_closed_form();
  for (int64_t tile : {8, 16, 32})
    for (int64_t D : {1, 3, 64, 129}) test_dense_agreement_and_topk(tile, D);
  test_intersection_order();
  test_blend_order_sort<float>();
  test_blend_order_sort<double>();
  test_intersection_threads<float>();
  test_intersection_threads<double>();
  test_sigma_threshold_bounds<float>();
  test_sigma_threshold_bounds<double>();
  for (int64_t tile : {1, 16, 12}) {
    test_tile_rects_boundaries<float>(tile);
    test_tile_rects_boundaries<double>(tile);
  }
  test_projection_values();
  test_empty_render_every_mode();
  test_projection_degenerate_float();
  test_backward_finite_differences();
  test_thread_independence(5);  // run-time channel count: hit lists
  test_thread_independence(3);  // compile-time D: row accumulation in the forward, fused backward
  for (int64_t tile : {8, 16})
    for (int64_t D : {3, 5, 64}) test_hit_log_float_vector_copy(D, tile);
  if (g_failures) {
    std::fprintf(stderr, "%d failure(s)\n", g_failures);
    return 1;
  }
  std::printf("all kernel tests passed\n");
  return 0;
}
